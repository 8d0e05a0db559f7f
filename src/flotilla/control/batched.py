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

import numpy as np

from flotilla.control.base import (
    AssumedControl,
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
)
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
        self._warm: tuple[np.ndarray, np.ndarray] | None = None
        self._k = 0
        self._phase_tables: dict[int, Array] = {}
        self._rel_keys = [(v, j) for v, j in followers]

    def measurements(self) -> tuple[MeasurementRequest, ...]:
        if self.s.model == "relative":
            return tuple(MeasurementRequest("relative", v, j) for v, j in self._rel_keys)
        out: list[MeasurementRequest] = []
        for v, j in self._rel_keys:
            out += [MeasurementRequest("absolute", v), MeasurementRequest("absolute", j)]
        return tuple(out)

    def reset(self) -> None:
        self._assumed[:] = 0.0
        self._warm = None
        self._k = 0
        self._assumed_t0 = 0.0

    def _shift_assumed(self, t: float) -> None:
        """Align the assumed inputs with ``t`` after skipped updates (zero beyond the horizon)."""
        shift = int(round((t - self._assumed_t0) / self.update_period))
        if shift <= 0:
            return
        a = np.zeros_like(self._assumed)
        if shift < self._N:
            a[:, : self._N - shift] = self._assumed[:, shift:]
        self._assumed = a
        self._warm = None
        self._assumed_t0 = t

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
        tm = self.template
        B, N, m, nz, n = len(self.vehicles), self._N, self._m, self._nz, self._n
        if self._k and abs(t - self._assumed_t0) > 1e-9 * max(1.0, abs(t)):
            self._shift_assumed(t)
        Q = self._Q
        if self.s.model == "relative":
            rel = observation.relative
            Q[:, :nz] = np.asarray([rel[key] for key in self._rel_keys])
        else:
            ab = observation.absolute
            Q[:, :n] = np.asarray([ab[v] for v in self.vehicles])
            Q[:, n:nz] = np.asarray([ab[j] for j in self.leaders])
        Q[:, nz : nz + self._nr] = self._offsets(t)
        Q[:, nz + self._nr :] = self._leader_controls(inbox, t)
        f = Q @ tm._F.T
        lb0, ub0 = tm._lb0[None, :], tm._ub0[None, :]
        if self._k == 0 or not self.s.compatibility:
            lb = np.broadcast_to(lb0, f.shape).copy()
            ub = np.broadcast_to(ub0, f.shape).copy()
        else:
            a = self._assumed.reshape(B, N * m)
            b = self.compatibility_bound
            lb = np.maximum(lb0, a - b)
            ub = np.minimum(ub0, a + b)
        warm = self._warm
        sol = self._qp.solve(f, lb, ub, *(warm if warm is not None else (None, None)))
        ok = np.array([s.ok for s in sol.status]) if sol.fallbacks else np.ones(B, dtype=bool)
        U = np.where(ok[:, None], sol.x, self._assumed.reshape(B, N * m))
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
        up_next, lo_next = np.zeros_like(up3), np.zeros_like(lo3)
        up_next[:, :-1], lo_next[:, :-1] = up3[:, 1:], lo3[:, 1:]
        self._warm = (up_next.reshape(B, N * m), lo_next.reshape(B, N * m))
        self._assumed = assumed
        self._assumed_t0 = t + self.update_period
        self._k += 1
        t1 = t + self.update_period
        dt = self.update_period
        k = self._k
        msgs = tuple([AssumedControl(v, t1, dt, a, k) for v, a in zip(self.vehicles, assumed)])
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
        return Plan(
            self.vehicles,
            t,
            U3.transpose(1, 0, 2),
            float(costs),
            float(stage),
            status,
            elapsed,
            sol.iterations,
            bool(bad.size),
            msgs,
            enorm,
            n_solves=B,
            n_fallbacks=int(bad.size),
        )

    def __repr__(self) -> str:
        return f"BatchedDRHC({len(self.vehicles)} followers, model={self.s.model!r})"
