"""DRHC with keep-out rows for a whole fleet, and the KD-tree that finds each vehicle's neighbours.

With avoidance every vehicle listens to every other one it may meet (its
:class:`~flotilla.control.keepout.avoider.Avoider` picks, at each update, those within the
sensing radius). For a large fleet that is N² messages per update; :class:`AvoidingFleet`
instead runs the same per-vehicle local problems in one process: it builds one
:class:`scipy.spatial.cKDTree` over the fleet's predicted positions per update, hands
each vehicle an inbox with only the neighbours within its sensing radius, and calls
its :class:`~flotilla.control.drhc.controller.DRHCController`. The result is the same as one
controller per vehicle on the ideal network (each local problem sees the same
messages); the tests check it. The fleet builds every vehicle's rows at once
(:mod:`flotilla.control.keepout.fleet_rows`) and solves the local problems with rows in one batch
(:mod:`flotilla.control.keepout.batch`); its leaders it plans with arrays
(:mod:`flotilla.control.drhc.leaders`), the others through their own
:meth:`~flotilla.control.drhc.controller.DRHCController.plan_steps`. :attr:`AvoidingFleet.counts` says
how many local problems had rows (a general-inequality QP) and how many did not (the box QP).
"""

from __future__ import annotations

import time
from collections.abc import Generator, Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from flotilla.control.base import (
    AssumedControl,
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
)
from flotilla.control.drhc.controller import DRHCController, drive_plan
from flotilla.control.drhc.leaders import LeaderArrays, LeaderUpdate, eligible
from flotilla.control.drhc.structure import DRHCSettings
from flotilla.control.keepout.avoider import Avoider
from flotilla.control.keepout.batch import RowBatchSolver
from flotilla.control.keepout.fleet_rows import fleet_rows
from flotilla.control.keepout.messages import PredictedControl, predicted_path
from flotilla.control.keepout.rows import RowRequest, RowSolution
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
    arrays : bool
        Plan the members :class:`~flotilla.control.drhc.leaders.LeaderArrays` can take
        (leaders with convexified keep-out solved in a batch) with arrays; False: every
        member through its own :meth:`~DRHCController.plan_steps` (the same result).
    """

    def __init__(self, controllers: Sequence[DRHCController], arrays: bool = True) -> None:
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
        #: every member's keep-out rows (:attr:`DRHCController.avoider`)
        self.avoiders: list[Avoider] = []
        for c in self.subs:
            if c.avoider is None:
                raise ValueError(f"vehicle {c.vehicle!r} of a fleet has no keep-out (avoider)")
            self.avoiders.append(c.avoider)
        av = self.avoiders[0]
        self.sensing_radius = av.s.sensing_radius
        self._requests = tuple(dict.fromkeys(r for c in self.subs for r in c.measurements()))
        # besides the vehicles within the sensing radius, each listens to its leader and outsiders
        self._extra = [
            tuple(j for j in c.neighbors if c.leader == j or j not in self._inside) for c in self.subs
        ]
        #: the local problems with rows are solved in one batch (else one by one), and their
        #: rows against the other vehicles built for the whole fleet at once
        self.batched = bool(av.s.batch_solve)
        self._fleet_rows = self.batched and av.s.mode != "exact" and bool(av.others)
        self._priority = av.s.deadlock == "priority" and bool(av.others)
        self._steps = self.subs[0]._avoid.N + 1  # type: ignore[union-attr]
        self._no_dev = np.full(self._steps, np.inf)
        self.arrays: LeaderArrays | None = None
        self.solver = RowBatchSolver()
        self.set_arrays(arrays)
        self.counts = {"updates": 0, "constrained_solves": 0, "box_solves": 0, "rows": 0}
        #: wall time of the local problems with rows and without, s (per vehicle: its plan; with
        #: the batched solve, the vehicle's share of the batch included; planned with arrays,
        #: an equal share of the array path), of the batches, and of the array path
        self.times = {"constrained_s": 0.0, "box_s": 0.0, "batch_s": 0.0, "arrays_s": 0.0}
        #: per update: (the whole fleet in this process, the slowest vehicle), s
        self.update_times: list[tuple[float, float]] = []
        #: per update: CPU time of this process, s (what the update costs on a loaded machine)
        self.update_cpu: list[float] = []
        self._slowest = 0.0
        self._pools: Any = None  # threadpoolctl's controller, made at the first plan
        self.reset()

    def set_arrays(self, on: bool) -> None:
        """Plan the members the array path can take with arrays (``on``), or all through their own plans.

        The members' state starts afresh (call it before a run, or after :meth:`reset`).
        """
        first = self.subs[0]
        take = [i for i, c in enumerate(self.subs) if on and eligible(c, first)]
        #: the members planned with arrays (None: none), and the rest (their own plan_steps)
        self.arrays = LeaderArrays([self.subs[i] for i in take], [self.avoiders[i] for i in take], self._solver) if take else None
        self._array_idx = np.asarray(take, dtype=np.intp)
        taken = set(take)
        self._loose = [i for i in range(len(self.subs)) if i not in taken]

    @property
    def solver(self) -> RowBatchSolver:
        """Solves the local problems with rows in batches (the array path's too); its counters count them."""
        return self._solver

    @solver.setter
    def solver(self, solver: RowBatchSolver) -> None:
        self._solver = solver
        if self.arrays is not None:
            self.arrays.solver = solver

    def measurements(self) -> tuple[MeasurementRequest, ...]:
        return self._requests

    def reset(self) -> None:
        for c in self.subs:
            c.reset()
        if getattr(self, "arrays", None) is not None:
            self.arrays.reset()  # type: ignore[union-attr]
        self._messages: dict[str, AssumedControl] = {}

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        t_start = time.perf_counter()
        cpu_start = time.process_time()
        # BLAS single-threaded: the fleet's products are tall and thin (a row per member or row),
        # and on a loaded machine OpenBLAS's threads cost more than they share (the results do not
        # depend on it: its threads split a product's rows and columns, never a sum)
        if self._pools is None:
            from threadpoolctl import ThreadpoolController

            self._pools = ThreadpoolController()
        with self._pools.limit(limits=1, user_api="blas"):
            pl = self._plan(t, observation, inbox, t_start)
        self.update_times.append((time.perf_counter() - t_start, self._slowest))
        self.update_cpu.append(time.process_time() - cpu_start)
        return pl

    def _plan(self, t: float, observation: Observation, inbox: Inbox, t_start: float) -> Plan:
        msgs: dict[str, AssumedControl] = {**inbox.messages, **self._messages}
        names, Pall = self._senders(t, inbox)
        where = {v: k for k, v in enumerate(names)}
        pairs = np.zeros((0, 2), dtype=np.intp)
        if names:
            pairs = cKDTree(Pall[:, 0]).query_pairs(self.sensing_radius, output_type="ndarray")
            pairs = np.concatenate([pairs, pairs[:, ::-1]])
        loose = [self.subs[i] for i in self._loose]
        steps = []
        if loose:
            ready = self._vehicle_rows(t, observation, msgs, names, where, Pall if names else None, pairs)
            near: dict[int, list[str]] = {}
            # the priority rule reads the neighbours' messages even when the fleet built the rows
            listen = self._priority
            if (len(ready) < len(loose) or listen) and names:
                for a, b in pairs:
                    near.setdefault(int(a), []).append(names[b])
            for i, c in zip(self._loose, loose, strict=True):
                box = {}
                if (i not in ready or listen) and c.vehicle in where:
                    box = {j: msgs[j] for j in near.get(where[c.vehicle], [])}
                for j in self._extra[i]:
                    if j in msgs:
                        box[j] = msgs[j]
                steps.append(c.plan_steps(t, observation, Inbox(box)))
        plans = self._drive(steps, self._loose)
        arr = self.arrays
        up = None
        if arr is not None:
            t_arr = time.perf_counter()
            own = np.array([where.get(v, -1) for v in arr.vehicles], dtype=np.intp)
            back = np.full(len(names), -1, dtype=np.intp)
            have = own >= 0
            back[own[have]] = np.flatnonzero(have)
            sel = back[pairs[:, 0]] >= 0
            vp = np.column_stack([back[pairs[sel, 0]], pairs[sel, 1]])
            X = np.asarray([observation.absolute[v] for v in arr.vehicles], float)
            if arr.avoidance.deadlock == "priority":
                arr._sender_info = {
                    v: (m.to_goal, m.waiting) for v, m in msgs.items() if isinstance(m, PredictedControl)
                }
            up = arr.plan(t, X, names, Pall if names else None, vp, own)
            self.times["arrays_s"] += time.perf_counter() - t_arr
            self.times["batch_s"] += arr.solve_time
        V = len(self.subs)
        out: list[AssumedControl | None] = [None] * V
        for i, pl in zip(self._loose, plans, strict=True):
            out[i] = pl.messages[0] if len(pl.messages) == 1 else None
        if up is not None:
            for i, msg in zip(self._array_idx.tolist(), up.messages, strict=True):
                out[i] = msg
        if any(o is None for o in out):  # a member that sent no message or several
            out_msgs = tuple(m for p in self._ordered(plans, up) for m in p)
        else:
            out_msgs = tuple(out)  # type: ignore[arg-type]
        self._messages = {m.sender: m for m in out_msgs}
        elapsed = time.perf_counter() - t_start
        self.counts["updates"] += 1
        slowest = 0.0
        for c, pl in zip(loose, plans, strict=True):
            rows = c._avoid.rows_last if c._avoid is not None else 0
            self.counts["rows"] += rows
            kind = "constrained" if rows else "box"
            self.counts[f"{kind}_solves"] += 1
            self.times[f"{kind}_s"] += pl.solve_time
            slowest = max(slowest, pl.solve_time)
        controls = np.empty((self.subs[0]._N, V, self.subs[0]._m))
        for i, pl in zip(self._loose, plans, strict=True):
            controls[:, i] = pl.controls[:, 0]
        cost = float(sum(p.cost for p in plans))
        stage = float(sum(p.stage_cost for p in plans))
        iterations = int(sum(p.iterations for p in plans))
        enorm = max((p.error_norm for p in plans), default=0.0)
        bad = [(i, p.status) for i, p in zip(self._loose, plans, strict=True) if not p.status.ok]
        if up is not None:
            assert arr is not None
            controls[:, self._array_idx] = up.controls.transpose(1, 0, 2)
            n_rows = int((up.rows > 0).sum())
            share = (time.perf_counter() - t_arr) / arr.V
            self.counts["rows"] += int(up.rows.sum())
            self.counts["constrained_solves"] += n_rows
            self.counts["box_solves"] += arr.V - n_rows
            self.times["constrained_s"] += share * n_rows
            self.times["box_s"] += share * (arr.V - n_rows)
            slowest = max(slowest, share)
            cost += up.cost
            stage += up.stage_cost
            iterations += up.iterations
            enorm = max(enorm, up.error_norm)
            bad += [(int(self._array_idx[i]), st) for i, st in up.bad]
        self._slowest = slowest
        bad.sort(key=lambda b: b[0])
        return Plan(
            self.vehicles,
            t,
            controls,
            cost,
            stage,
            bad[0][1] if bad else SolveStatus.OPTIMAL,
            elapsed,
            iterations,
            bool(bad),
            out_msgs,
            float(enorm),
            n_solves=V,
            n_fallbacks=int(sum(p.fallback_count for p in plans)) + (len(up.bad) if up is not None else 0),
        )

    def _ordered(self, plans: list[Plan], up: LeaderUpdate | None) -> list[tuple[AssumedControl, ...]]:
        """Every member's messages, in member order."""
        out: list[tuple[AssumedControl, ...]] = [()] * len(self.subs)
        for i, pl in zip(self._loose, plans, strict=True):
            out[i] = pl.messages
        if up is not None:
            for i, msg in zip(self._array_idx.tolist(), up.messages, strict=True):
                out[i] = (msg,)
        return out

    def _senders(self, t: float, inbox: Inbox) -> tuple[list[str], Array]:
        """Everybody heard from and their predicted positions at ``t + k δ``, ``k = 0..N + 1``.

        In the order of ``{**inbox.messages, **own messages}``: vehicles outside the fleet,
        then the members in member order (the array path's from its arrays).
        """
        names: list[str] = []
        paths: list[Array] = []
        for v, m in inbox.messages.items():
            if v in self._inside:
                continue
            p = predicted_path(m, t, self._steps)
            if p is not None:
                names.append(v)
                paths.append(p)
        arr = self.arrays
        block = arr.predicted(t, self._steps) if arr is not None else None
        if not self._loose:
            if block is None:
                return names, np.asarray(paths) if paths else np.zeros((0, self._steps + 1, 0))
            assert arr is not None
            out = np.concatenate([np.asarray(paths).reshape(-1, *block.shape[1:]), block]) if paths else block
            return names + list(arr.vehicles), out
        slot: list[Array | None] = [None] * len(self.subs)
        for i in self._loose:
            slot[i] = predicted_path(self._messages.get(self.vehicles[i]), t, self._steps)
        if block is not None:
            for r, i in enumerate(self._array_idx.tolist()):
                slot[i] = block[r]
        for v, p in zip(self.vehicles, slot, strict=True):
            if p is not None:
                names.append(v)
                paths.append(p)
        return names, np.asarray(paths) if paths else np.zeros((0, self._steps + 1, 0))

    def _vehicle_rows(
        self, t: float, observation: Observation, msgs: Mapping[str, AssumedControl], names: list[str],
        where: Mapping[str, int], paths: Array | None, pairs: NDArray[np.intp],
    ) -> set[int]:
        """Hand the vehicles that can take them their rows of this update, built for all at once.

        A vehicle can when it tracks absolute positions, its own prediction is the message the
        fleet holds, and its keep-out is convexified (see :mod:`flotilla.control.keepout.fleet_rows`).
        Returns their indices; the others build their rows from their inboxes.
        """
        if paths is None or not self._fleet_rows:
            return set()
        idx, now, prev, dev, start = [], [], [], [], []
        for i in self._loose:
            c = self.subs[i]
            la = c._avoid
            assert la is not None
            k = where.get(c.vehicle)
            if k is None or la.relative or la.last is None or msgs[c.vehicle] is not la.last:
                continue
            idx.append(i)
            now.append(observation.absolute[c.vehicle][la.pos])
            prev.append(paths[k, 1:])
            start.append(paths[k, 0])
            dev.append(la.deviation if c._k else self._no_dev)
        if not idx:
            return set()
        own = np.array([where[self.subs[i].vehicle] for i in idx])
        back = np.full(len(names), -1)
        back[own] = np.arange(len(idx))
        sel = back[pairs[:, 0]] >= 0 if pairs.size else np.zeros(0, dtype=bool)
        vp = np.column_stack([back[pairs[sel, 0]], pairs[sel, 1]]) if pairs.size else pairs
        av0 = self.avoiders[0]
        radii = av0.radii
        parts = fleet_rows(
            [self.subs[i].vehicle for i in idx],
            np.array([self.avoiders[i].radius for i in idx]),
            np.asarray(now, float),
            np.asarray(prev),
            own,
            np.asarray(dev),
            names,
            np.array([radii.get(v, np.nan) for v in names]),
            paths,
            vp,
            av0.s,
            av0.dt,
            np.asarray(start, float),
        ).parts(names)
        for i, part in zip(idx, parts, strict=True):
            self.avoiders[i].pending = (t, *part)
        return set(idx)

    def _drive(self, steps: list[Generator[RowRequest, RowSolution, Plan]], members: Sequence[int]) -> list[Plan]:
        """Run each member's :meth:`~DRHCController.plan_steps` (``members[i]``: whose ``steps[i]``); its row problems in one batch."""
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
                [r for _, r in waiting], [self.subs[members[i]]._assumed_flat for i, _ in waiting]
            )
            spent = time.perf_counter() - t0
            self.times["batch_s"] += spent
            share = spent / len(waiting)
            for (i, _), sol in zip(waiting, sols, strict=True):
                try:
                    again = steps[i].send(sol)
                except StopIteration as done:
                    pl: Plan = done.value
                    plans[i] = replace(pl, solve_time=pl.solve_time + share)
                    continue
                # a second problem (its state limits had to go soft): solved alone
                pl = drive_plan(steps[i], again)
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
