"""DRHC with keep-out rows for a whole fleet, and the KD-tree that finds each vehicle's neighbours.

With avoidance every vehicle listens to every other one it may meet (its
:class:`~flotilla.control.constraints.Avoider` picks, at each update, those within the
sensing radius). For a large fleet that is N² messages per update; :class:`AvoidingFleet`
instead runs the same per-vehicle local problems in one process: it builds one
:class:`scipy.spatial.cKDTree` over the fleet's predicted positions per update, hands
each vehicle an inbox with only the neighbours within its sensing radius, and calls
its :class:`~flotilla.control.drhc.DRHCController`. The result is the same as one
controller per vehicle on the ideal network (each local problem sees the same
messages); the tests check it. The batched box solver of
:mod:`flotilla.control.batched` takes box constraints only, so a fleet with keep-out
rows is solved *per vehicle*: :attr:`AvoidingFleet.counts` says how many local
problems had rows (a general-inequality QP) and how many did not (the box QP).
"""

from __future__ import annotations

import time
from collections.abc import Generator, Mapping, Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from flotilla.control.avoid_batch import RowBatchSolver
from flotilla.control.avoid_rows import fleet_vehicle_rows
from flotilla.control.base import (
    AssumedControl,
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
)
from flotilla.control.constraints import Avoider, RowRequest, RowSolution, predicted_path
from flotilla.control.drhc import DRHCController, DRHCSettings, drive_plan
from flotilla.formation.graph import LeaderFollowerGraph
from flotilla.formation.reference import OffsetSchedule, Reference
from flotilla.models.base import Array, LinearModel
from flotilla.solvers.base import SolveStatus


class AvoidingFleet(Controller):
    """Per-vehicle DRHC local problems with keep-out rows, run together (see the module).

    Parameters
    ----------
    controllers : sequence of DRHCController
        Each built with an avoider.
    """

    def __init__(self, controllers: Sequence[DRHCController]) -> None:
        if not controllers:
            raise ValueError("a fleet needs at least one controller")
        self.subs = list(controllers)
        self.vehicles = tuple(c.vehicle for c in self.subs)
        inside = set(self.vehicles)
        outside = [j for c in self.subs for j in c.neighbors if j not in inside]
        self.neighbors = tuple(dict.fromkeys(outside))
        self._inside = frozenset(self.vehicles)
        self.update_period = self.subs[0].update_period
        self.compatibility_bound = self.subs[0].compatibility_bound
        av = self.subs[0]._avoid
        assert av is not None
        self.sensing_radius = av.avoider.s.sensing_radius
        self._requests = tuple(dict.fromkeys(r for c in self.subs for r in c.measurements()))
        # besides the vehicles within the sensing radius, each listens to its leader and outsiders
        self._extra = [
            tuple(j for j in c.neighbors if c.leader == j or j not in self._inside) for c in self.subs
        ]
        #: the local problems with rows are solved in one batch (else one by one), and their
        #: rows against the other vehicles built for the whole fleet at once
        self.batched = bool(av.avoider.s.batch_solve)
        self._fleet_rows = self.batched and av.avoider.s.mode != "exact" and bool(av.avoider.others)
        self._steps = self.subs[0]._avoid.N + 1  # type: ignore[union-attr]
        self._no_dev = np.full(self._steps, np.inf)
        self.solver = RowBatchSolver()
        self.counts = {"updates": 0, "constrained_solves": 0, "box_solves": 0, "rows": 0}
        #: wall time of the local problems with rows and without, s (per vehicle: its plan; with
        #: the batched solve, the vehicle's share of the batch included), and of the batches
        self.times = {"constrained_s": 0.0, "box_s": 0.0, "batch_s": 0.0}
        #: per update: (the whole fleet in this process, the slowest vehicle), s
        self.update_times: list[tuple[float, float]] = []
        #: per update: CPU time of this process, s (what the update costs on a loaded machine)
        self.update_cpu: list[float] = []
        self.reset()

    def measurements(self) -> tuple[MeasurementRequest, ...]:
        return self._requests

    def reset(self) -> None:
        for c in self.subs:
            c.reset()
        self._messages: dict[str, AssumedControl] = {}

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        t_start = time.perf_counter()
        cpu_start = time.process_time()
        msgs: dict[str, AssumedControl] = {**inbox.messages, **self._messages}
        names, paths = [], []
        for v, m in msgs.items():
            p = predicted_path(m, t, self._steps)
            if p is not None:
                names.append(v)
                paths.append(p)
        where = {v: k for k, v in enumerate(names)}
        pairs = np.zeros((0, 2), dtype=np.intp)
        if names:
            Pall = np.asarray(paths)
            pairs = cKDTree(Pall[:, 0]).query_pairs(self.sensing_radius, output_type="ndarray")
            pairs = np.concatenate([pairs, pairs[:, ::-1]])
        ready = self._vehicle_rows(t, observation, msgs, names, where, Pall if names else None, pairs)
        near: dict[int, list[str]] = {}
        if len(ready) < len(self.subs) and names:
            for a, b in pairs:
                near.setdefault(int(a), []).append(names[b])
        steps = []
        for i, (c, extra) in enumerate(zip(self.subs, self._extra, strict=True)):
            box = {}
            if i not in ready and c.vehicle in where:
                box = {j: msgs[j] for j in near.get(where[c.vehicle], [])}
            for j in extra:
                if j in msgs:
                    box[j] = msgs[j]
            steps.append(c.plan_steps(t, observation, Inbox(box)))
        plans = self._drive(steps)
        out_msgs = tuple(m for p in plans for m in p.messages)
        self._messages = {m.sender: m for m in out_msgs}
        elapsed = time.perf_counter() - t_start
        self.counts["updates"] += 1
        slowest = 0.0
        for c, pl in zip(self.subs, plans, strict=True):
            rows = c._avoid.rows_last if c._avoid is not None else 0
            self.counts["rows"] += rows
            kind = "constrained" if rows else "box"
            self.counts[f"{kind}_solves"] += 1
            self.times[f"{kind}_s"] += pl.solve_time
            slowest = max(slowest, pl.solve_time)
        self.update_times.append((elapsed, slowest))
        self.update_cpu.append(time.process_time() - cpu_start)
        bad = [p for p in plans if not p.status.ok]
        return Plan(
            self.vehicles,
            t,
            np.concatenate([p.controls for p in plans], axis=1),
            float(sum(p.cost for p in plans)),
            float(sum(p.stage_cost for p in plans)),
            bad[0].status if bad else SolveStatus.OPTIMAL,
            elapsed,
            int(sum(p.iterations for p in plans)),
            bool(bad),
            out_msgs,
            float(max(p.error_norm for p in plans)),
            n_solves=len(plans),
            n_fallbacks=int(sum(p.fallback_count for p in plans)),
        )

    def _vehicle_rows(
        self, t: float, observation: Observation, msgs: Mapping[str, AssumedControl], names: list[str],
        where: Mapping[str, int], paths: Array | None, pairs: NDArray[np.intp],
    ) -> set[int]:
        """Hand the vehicles that can take them their rows of this update, built for all at once.

        A vehicle can when it tracks absolute positions, its own prediction is the message the
        fleet holds, and its keep-out is convexified (see :mod:`flotilla.control.avoid_rows`).
        Returns their indices; the others build their rows from their inboxes.
        """
        if paths is None or not self._fleet_rows:
            return set()
        idx, now, prev, dev = [], [], [], []
        for i, c in enumerate(self.subs):
            la = c._avoid
            assert la is not None
            k = where.get(c.vehicle)
            if k is None or la.relative or la.last is None or msgs[c.vehicle] is not la.last:
                continue
            idx.append(i)
            now.append(observation.absolute[c.vehicle][la.pos])
            prev.append(paths[k, 1:])
            dev.append(la.deviation if c._k else self._no_dev)
        if not idx:
            return set()
        own = np.array([where[self.subs[i].vehicle] for i in idx])
        back = np.full(len(names), -1)
        back[own] = np.arange(len(idx))
        sel = back[pairs[:, 0]] >= 0 if pairs.size else np.zeros(0, dtype=bool)
        vp = np.column_stack([back[pairs[sel, 0]], pairs[sel, 1]]) if pairs.size else pairs
        av0 = self.subs[0]._avoid
        assert av0 is not None
        radii = av0.avoider.radii
        parts = fleet_vehicle_rows(
            [self.subs[i].vehicle for i in idx],
            np.array([self.subs[i]._avoid.avoider.radius for i in idx]),  # type: ignore[union-attr]
            np.asarray(now, float),
            np.asarray(prev),
            own,
            np.asarray(dev),
            names,
            np.array([radii.get(v, np.nan) for v in names]),
            paths,
            vp,
            av0.avoider.s,
            av0.avoider.dt,
        )
        for i, part in zip(idx, parts, strict=True):
            self.subs[i]._avoid.avoider.pending = (t, *part)  # type: ignore[union-attr]
        return set(idx)

    def _drive(self, steps: list[Generator[RowRequest, RowSolution, Plan]]) -> list[Plan]:
        """Run every vehicle's :meth:`~DRHCController.plan_steps`; its row problems in one batch."""
        plans: list[Plan | None] = [None] * len(steps)
        waiting: list[tuple[int, RowRequest]] = []
        for i, st in enumerate(steps):
            try:
                req = next(st)
            except StopIteration as done:
                plans[i] = done.value
                continue
            if self.batched:
                waiting.append((i, req))
                continue
            plans[i] = drive_plan(st, req)  # one by one
        if waiting:
            t0 = time.perf_counter()
            sols = self.solver.solve(
                [r for _, r in waiting], [self.subs[i]._assumed_flat for i, _ in waiting]
            )
            spent = time.perf_counter() - t0
            self.times["batch_s"] += spent
            share = spent / len(waiting)
            for (i, _), sol in zip(waiting, sols, strict=True):
                try:
                    steps[i].send(sol)
                    raise RuntimeError("a local problem asked for a second solve")
                except StopIteration as done:
                    pl: Plan = done.value
                    plans[i] = replace(pl, solve_time=pl.solve_time + share)
        assert all(p is not None for p in plans)
        return plans  # type: ignore[return-value]

    def __repr__(self) -> str:
        return f"AvoidingFleet({len(self.vehicles)} vehicles)"


def avoiding_controllers(
    graph: LeaderFollowerGraph,
    model: LinearModel,
    settings: DRHCSettings,
    references: Mapping[str, Reference],
    offsets: OffsetSchedule,
    avoiders: Mapping[str, Avoider],
    batch: str = "auto",
    batch_min: int = 64,
) -> list[Controller]:
    """DRHC controllers with keep-out: one per vehicle, or one :class:`AvoidingFleet`.

    ``batch = "always"``, or ``"auto"`` with at least ``batch_min`` vehicles, runs the
    fleet in one :class:`AvoidingFleet`; ``"never"`` gives one controller per vehicle.
    """
    like: dict[bool, DRHCController] = {}
    subs: list[DRHCController] = []
    for v in graph.vehicles:
        lead = graph.is_leader(v)
        if lead:
            c = DRHCController(v, model, settings, reference=references[v], like=like.get(True), avoider=avoiders[v])
        else:
            c = DRHCController(
                v, model, settings, leader=graph.leader_of[v], offsets=offsets,
                like=like.get(False), avoider=avoiders[v],
            )
        like.setdefault(lead, c)
        subs.append(c)
    if batch == "always" or (batch == "auto" and len(subs) >= batch_min):
        return [AvoidingFleet(subs)]
    return list(subs)


__all__ = ["AvoidingFleet", "avoiding_controllers"]
