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
from collections.abc import Mapping, Sequence

import numpy as np
from scipy.spatial import cKDTree

from flotilla.control.base import (
    AssumedControl,
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
)
from flotilla.control.constraints import Avoider, predicted_path
from flotilla.control.drhc import DRHCController, DRHCSettings
from flotilla.formation.graph import LeaderFollowerGraph
from flotilla.formation.reference import OffsetSchedule, Reference
from flotilla.models.base import LinearModel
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
        self.counts = {"updates": 0, "constrained_solves": 0, "box_solves": 0, "rows": 0}
        #: wall time of the local problems with rows and without, s
        self.times = {"constrained_s": 0.0, "box_s": 0.0}
        #: per update: (the whole fleet in this process, the slowest vehicle), s
        self.update_times: list[tuple[float, float]] = []
        self.reset()

    def measurements(self) -> tuple[MeasurementRequest, ...]:
        return self._requests

    def reset(self) -> None:
        for c in self.subs:
            c.reset()
        self._messages: dict[str, AssumedControl] = {}

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        t_start = time.perf_counter()
        msgs: dict[str, AssumedControl] = {**inbox.messages, **self._messages}
        names, pts = [], []
        for v, m in msgs.items():
            p = predicted_path(m, t, 0)
            if p is not None:
                names.append(v)
                pts.append(p[0])
        near: dict[str, list[str]] = {}
        if names:
            P = np.asarray(pts)
            tree = cKDTree(P)
            for k, js in enumerate(tree.query_ball_point(P, self.sensing_radius)):
                near[names[k]] = [names[j] for j in js if j != k]
        plans = []
        for c in self.subs:
            own = near.get(c.vehicle, [])
            box = {j: msgs[j] for j in own}
            for j in c.neighbors:
                if j in msgs and (c.leader == j or j not in self._inside):
                    box[j] = msgs[j]
            plans.append(c.plan(t, observation, Inbox(box)))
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
