"""DRHC for many followers at once: one vectorized solve of all their local problems.

Followers with the same local problem structure (model, horizon, weights,
constraint pattern) share one condensed Hessian; :class:`BatchedDRHC` stacks their
parameter vectors, computes every linear term with one matrix product, and solves
all box-constrained QPs of an update with :class:`~flotilla.solvers.batched_box.BatchedBoxQP`.
It is the same algorithm as one :class:`~flotilla.control.drhc.DRHCController` per
follower (same measurements, same messages, same compatibility constraint and
assumed-control tail), and the tests check that both give the same inputs.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from flotilla.control.base import (
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
)
from flotilla.control.blocks import BlockRequest, Index, MessageBlock
from flotilla.control.drhc import DRHCController, DRHCSettings
from flotilla.formation.reference import OffsetSchedule
from flotilla.models.base import Array, LinearModel
from flotilla.solvers.base import SolveStatus
from flotilla.solvers.batched_box import BatchedBoxQP


def batchable(settings: DRHCSettings) -> bool:
    """Whether followers with these settings can be solved as one batch.

    The batch solves box-constrained QPs: no terminal set, a QP solver (not CasADi),
    and references held over the horizon (no preview).
    """
    return (
        settings.terminal_epsilon is None
        and settings.solver in ("auto", "daqp")
        and not settings.preview
    )


class BatchedDRHC(Controller):
    """The DRHC local problems of a group of followers, solved together.

    Parameters
    ----------
    followers : sequence of (str, str)
        ``(vehicle, leader)`` pairs, all followers.
    base : LinearModel
    settings : DRHCSettings
        Shared by the group; must satisfy :func:`batchable`.
    offsets : OffsetSchedule
    threads : int
        Threads for the batched solve.
    """

    def __init__(
        self,
        followers: Sequence[tuple[str, str]],
        base: LinearModel,
        settings: DRHCSettings,
        offsets: OffsetSchedule,
        threads: int = 2,
    ) -> None:
        if not followers:
            raise ValueError("a batch needs at least one follower")
        if not batchable(settings):
            raise ValueError("these settings cannot be batched (terminal set, CasADi or preview)")
        self.template = DRHCController(
            followers[0][0], base, settings, leader=followers[0][1], offsets=offsets
        )
        t = self.template
        self.s = settings
        self.base = base
        self.offsets = offsets
        self.vehicles = tuple(v for v, _ in followers)
        self.leaders = tuple(j for _, j in followers)
        self.neighbors = tuple(dict.fromkeys(self.leaders))
        self.update_period = settings.update_period
        self.compatibility_bound = t.compatibility_bound
        self._N, self._m, self._n = t._N, t._m, t._n
        B, N, m = len(self.vehicles), self._N, self._m
        self._nz, nq = t.pm.nz, t._T.shape[1]
        self._nr = len(base.position_indices)
        self._Q = np.zeros((B, nq))
        self._qp = BatchedBoxQP(t.problem.H, threads=threads)
        self._assumed = np.zeros((B, N, m))
        # per member: last plan's active sets (the warm start), its assumed input's start
        # time and its update counter, so that members can plan at different updates
        self._up = np.zeros((B, N * m), dtype=bool)
        self._lo = np.zeros((B, N * m), dtype=bool)
        self._warm_ok = np.zeros(B, dtype=bool)
        self._t0 = np.zeros(B)
        self._kr = np.zeros(B, dtype=np.int64)
        self._all = np.arange(B)
        self._phase_tables: dict[int, Array] = {}
        self._rel_keys = [(v, j) for v, j in followers]

    def measurements(self) -> tuple[MeasurementRequest, ...]:
        if self.s.model == "relative":
            return tuple(MeasurementRequest("relative", v, j) for v, j in self._rel_keys)
        out: list[MeasurementRequest] = []
        for v, j in self._rel_keys:
            out += [MeasurementRequest("absolute", v), MeasurementRequest("absolute", j)]
        return tuple(out)

    # -- the array interface (flotilla.control.blocks) -------------------------------------
    def block_request(self) -> BlockRequest:
        """Relative states to the leaders, or absolute states of member and leader."""
        kind = "relative" if self.s.model == "relative" else "absolute_pair"
        return BlockRequest(kind, self.vehicles, self.leaders, (self._N, self._m))

    def block_links(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """Each member listens to its leader."""
        return self.vehicles, self.leaders

    def reset(self) -> None:
        self.reset_rows(self._all)

    def reset_rows(self, rows: Index) -> None:
        """Members ``rows`` forget their assumed inputs, warm starts and update counters."""
        self._assumed[rows] = 0.0
        self._warm_ok[rows] = False
        self._t0[rows] = 0.0
        self._kr[rows] = 0

    @property
    def _k(self) -> int:
        """Updates planned so far (by the member that planned most)."""
        return int(self._kr.max())

    def _offsets(self, t: float) -> Array:
        k = self.offsets.phase_at(t)
        table = self._phase_tables.get(k)
        if table is None:
            table = np.array([self.offsets.offsets[k][v] for v in self.vehicles], float)
            self._phase_tables[k] = table
        return table

    def _leader_controls(self, inbox: Inbox, t: float) -> Array:
        N, m = self._N, self._m
        msgs = inbox.messages
        rows = []
        for j in self.leaders:
            msg = msgs.get(j)
            if msg is not None and abs(msg.t0 - t) < 1e-9 and msg.controls.shape == (N, m):
                rows.append(msg.controls)
            else:
                rows.append(inbox.assumed_controls(j, t, N, m))
        return np.asarray(rows).reshape(len(rows), N * m)

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        t_start = time.perf_counter()
        n, nz = self._n, self._nz
        if self.s.model == "relative":
            rel = observation.relative
            meas = np.asarray([rel[key] for key in self._rel_keys])
        else:
            ab = observation.absolute
            meas = np.empty((len(self.vehicles), nz))
            meas[:, :n] = np.asarray([ab[v] for v in self.vehicles])
            meas[:, n:nz] = np.asarray([ab[j] for j in self.leaders])
        plan = self._plan_rows(t, self._all, meas, self._leader_controls(inbox, t), t_start)
        assert plan.block is not None
        t_msgs = time.perf_counter()
        msgs = plan.block.messages()  # one message object per vehicle
        spent = plan.solve_time + time.perf_counter() - t_msgs
        return replace(plan, messages=msgs, block=None, solve_time=spent)

    def plan_block(self, t: float, rows: Index, measured: Array, assumed: Array) -> Plan:
        """Plan for members ``rows`` from arrays (see :class:`~flotilla.control.blocks.BlockController`)."""
        t_start = time.perf_counter()
        return self._plan_rows(
            t, rows, measured, assumed.reshape(len(rows), self._N * self._m), t_start
        )

    def _plan_rows(
        self, t: float, rows: Index, meas: Array, leader_u: Array, t_start: float
    ) -> Plan:
        tm = self.template
        B, N, m, nz = len(rows), self._N, self._m, self._nz
        whole = B == len(self.vehicles)
        sel: slice | Index = slice(None) if whole else rows  # views for the whole group
        kr, t0 = self._kr[sel], self._t0[sel]
        # skipped updates (sequential schedule, outage): shift the own assumed inputs
        skipped = (kr > 0) & (np.abs(t - t0) > 1e-9 * max(1.0, abs(t)))
        if skipped.any():
            sk = rows[skipped]
            shift = np.rint((t - self._t0[sk]) / self.update_period).astype(int)
            old = self._assumed[sk]
            a = np.zeros_like(old)
            for s in np.unique(shift):
                sel = shift == s
                if s <= 0:
                    a[sel] = old[sel]
                elif s < N:
                    a[sel, : N - s] = old[sel, s:]
            self._assumed[sk] = a
            self._warm_ok[sk[shift > 0]] = False
            self._t0[sk] = t
        assumed_now = self._assumed[sel].reshape(B, N * m)
        Q = self._Q if whole else np.empty((B, self._Q.shape[1]))
        Q[:, :nz] = meas
        Q[:, nz : nz + self._nr] = self._offsets(t)[sel]
        Q[:, nz + self._nr :] = leader_u
        f = Q @ tm._F.T
        lb0, ub0 = tm._lb0[None, :], tm._ub0[None, :]
        lb = np.broadcast_to(lb0, f.shape).copy()
        ub = np.broadcast_to(ub0, f.shape).copy()
        if self.s.compatibility:
            # the first update of a member has no compatibility constraint
            b = self.compatibility_bound
            if bool((kr > 0).all()):
                np.maximum(lb0, assumed_now - b, out=lb)
                np.minimum(ub0, assumed_now + b, out=ub)
            else:
                c = np.flatnonzero(kr > 0)
                lb[c] = np.maximum(lb0, assumed_now[c] - b)
                ub[c] = np.minimum(ub0, assumed_now[c] + b)
        warm = self._warm_ok[sel]
        if warm.all():
            sol = self._qp.solve(f, lb, ub, self._up[sel], self._lo[sel])
        elif warm.any():
            up = np.where(warm[:, None], self._up[sel], False)
            lo = np.where(warm[:, None], self._lo[sel], False)
            sol = self._qp.solve(f, lb, ub, up, lo)
        else:
            sol = self._qp.solve(f, lb, ub)
        ok = np.array([s.ok for s in sol.status]) if sol.fallbacks else np.ones(B, dtype=bool)
        U = sol.x if bool(ok.all()) else np.where(ok[:, None], sol.x, assumed_now)
        U3 = U.reshape(B, N, m)
        assumed = np.empty((B, N, m))
        assumed[:, :-1] = U3[:, 1:]
        if self.s.padding == "terminal":
            eN = U @ tm._EN_U.T + Q @ tm._EN_p.T
            pad = eN @ tm.terminal.K.T
            if self.s.u_max is not None:
                pad = np.clip(pad, -self.s.u_max, self.s.u_max)
            assumed[:, -1] = pad
        else:
            assumed[:, -1] = 0.0
        # next update's warm start: the active sets shifted by one interval
        up, lo = BatchedBoxQP.active_sets(U, lb, ub)
        up3, lo3 = up.reshape(B, N, m), lo.reshape(B, N, m)
        up_next = np.zeros((B, N, m), dtype=bool)
        lo_next = np.zeros((B, N, m), dtype=bool)
        up_next[:, :-1], lo_next[:, :-1] = up3[:, 1:], lo3[:, 1:]
        self._up[sel] = up_next.reshape(B, N * m)
        self._lo[sel] = lo_next.reshape(B, N * m)
        self._warm_ok[sel] = True
        self._assumed[sel] = assumed
        t1 = t + self.update_period
        self._t0[sel] = t1
        self._kr[sel] += 1
        block = MessageBlock(
            self.vehicles, rows, t1, self.update_period, assumed, self._kr[sel].copy()
        )
        elapsed = time.perf_counter() - t_start
        # diagnostics for the metrics (not part of computing the control)
        P = Q @ tm._T.T
        pr = tm.problem
        costs = (((0.5 * U) @ pr.H + f) * U).sum() + ((P @ pr.K) * P).sum()
        UP = np.hstack([U, P])
        Y = UP[:, tm._h0_idx]
        stage = ((Y @ tm._h0) * Y).sum()
        E = (UP @ pr._E.T).reshape(B, N + 1, -1)
        enorm = float(np.sqrt((E * E).sum(axis=2).max()))
        bad = np.flatnonzero(~ok)
        status = sol.status[bad[0]] if bad.size else SolveStatus.OPTIMAL
        vehicles = self.vehicles if whole else tuple(self.vehicles[int(i)] for i in rows)
        return Plan(
            vehicles,
            t,
            U3.transpose(1, 0, 2),
            float(costs),
            float(stage),
            status,
            elapsed,
            sol.iterations,
            bool(bad.size),
            (),
            enorm,
            n_solves=B,
            n_fallbacks=int(bad.size),
            block=block,
        )

    def __repr__(self) -> str:
        return f"BatchedDRHC({len(self.vehicles)} followers, model={self.s.model!r})"
