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
from flotilla.control.drhc import DRHCSettings, DRHCStructure, build_structure
from flotilla.control.drhc_terms import successor_terms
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
    roots : sequence of str, optional
        Each follower's root leader (``topology = "predecessor-leader"``).
    place_offsets : OffsetSchedule, optional
        Desired ``q_i − q_root`` (``topology = "predecessor-leader"``).
    structure : DRHCStructure, optional
        The followers' shared structure (built from the settings if not given).
    successors : sequence of sequence of str, optional
        Each follower's own followers, the same number for all (``topology = "bidirectional"``).
    """

    def __init__(
        self,
        followers: Sequence[tuple[str, str]],
        base: LinearModel,
        settings: DRHCSettings,
        offsets: OffsetSchedule,
        threads: int = 2,
        roots: Sequence[str] | None = None,
        place_offsets: OffsetSchedule | None = None,
        structure: DRHCStructure | None = None,
        successors: Sequence[Sequence[str]] | None = None,
    ) -> None:
        if not followers:
            raise ValueError("a batch needs at least one follower")
        if not batchable(settings):
            raise ValueError("these settings cannot be batched (terminal set, CasADi or preview)")
        succ = [tuple(c) for c in successors] if successors is not None else [() for _ in followers]
        if settings.topology != "bidirectional":
            succ = [() for _ in followers]
        if len(succ) != len(followers) or len({len(c) for c in succ}) > 1:
            raise ValueError("a batch needs one successor list per follower, all of the same length")
        n_succ = len(succ[0])
        st = structure if structure is not None else build_structure(base, settings, False, n_succ)
        self.structure = st
        lay = st.layout
        assert lay is not None
        self.layout = lay
        self.s = settings
        self.base = base
        self.offsets = offsets
        self.place_offsets = place_offsets
        self.vehicles = tuple(v for v, _ in followers)
        self.leaders = tuple(j for _, j in followers)
        self.terms = not lay.paper
        self.roots: tuple[str, ...] = ()
        if "leader" in lay.terms:
            if roots is None or place_offsets is None:
                raise ValueError("topology 'predecessor-leader' needs the root leaders and place offsets")
            self.roots = tuple(roots)
        self.successors = succ
        self._succ_terms = successor_terms(lay)
        if len(self._succ_terms) != n_succ:
            raise ValueError("the structure has a different number of successors")
        self._succ_cols = [tuple(c[k] for c in succ) for k in range(n_succ)]
        self.neighbors = tuple(dict.fromkeys([*self.leaders, *self.roots, *(c for s in succ for c in s)]))
        self.update_period = settings.update_period
        self.compatibility_bound = settings.compatibility_bound if settings.compatibility else np.inf
        self._n, self._m, self._N = base.n_x, base.n_u, settings.horizon_steps
        B, N, m = len(self.vehicles), self._N, self._m
        self._nz, nq = st.pm.nz, st.T.shape[1]
        self._nr = len(base.position_indices)
        self._Q = np.zeros((B, nq))
        self._qp = BatchedBoxQP(st.problem.H, threads=threads)
        self._assumed = np.zeros((B, N, m))
        self._warm: tuple[np.ndarray, np.ndarray] | None = None
        self._k = 0
        self._phase_tables: dict[tuple[int, int], Array] = {}
        self._rel_keys = [(v, j) for v, j in followers]
        self._root_keys = [(v, r) for v, r, j in zip(self.vehicles, self.roots, self.leaders) if r != j]
        self._root_is_leader = np.array([r == j for r, j in zip(self.roots, self.leaders)], dtype=bool)
        # the few distinct roots: read each one's broadcast once, then index
        self._root_ids = tuple(dict.fromkeys(self.roots))
        where = {r: k for k, r in enumerate(self._root_ids)}
        self._root_index = np.array([where[r] for r in self.roots], dtype=int)

    def measurements(self) -> tuple[MeasurementRequest, ...]:
        if self.s.model == "relative":
            out = [MeasurementRequest("relative", v, j) for v, j in self._rel_keys]
            out += [MeasurementRequest("relative", v, r) for v, r in self._root_keys]
            out += [MeasurementRequest("relative", v, c) for v, cs in zip(self.vehicles, self.successors) for c in cs]
            if self.layout.headway:
                out += [MeasurementRequest("absolute", v) for v in self.vehicles]
            return tuple(out)
        out = []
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

    def _offsets(self, t: float, which: int = 0) -> Array:
        sched = self.offsets if which == 0 else self.place_offsets
        assert sched is not None
        k = sched.phase_at(t)
        table = self._phase_tables.get((which, k))
        if table is None:
            table = np.array([sched.offsets[k][v] for v in self.vehicles], float)
            self._phase_tables[(which, k)] = table
        return table

    def _successor_offsets(self, t: float, col: Sequence[str]) -> Array:
        k = self.offsets.phase_at(t)
        return np.array([self.offsets.offsets[k][c] for c in col], float)

    def _controls_of(self, senders: Sequence[str], inbox: Inbox, t: float) -> Array:
        N, m = self._N, self._m
        msgs = inbox.messages
        cache: dict[str, Array] = {}
        rows = []
        for j in senders:
            c = cache.get(j)
            if c is None:
                msg = msgs.get(j)
                if msg is not None and abs(msg.t0 - t) < 1e-9 and msg.controls.shape == (N, m):
                    c = msg.controls
                else:
                    c = inbox.assumed_controls(j, t, N, m)
                cache[j] = c
            rows.append(c)
        return np.asarray(rows).reshape(len(rows), N * m)

    def _fill(self, t: float, observation: Observation, inbox: Inbox) -> Array:
        """Every follower's ``q = (z0, r, w)``, one row each."""
        Q, nz, n = self._Q, self._nz, self._n
        if not self.terms:
            if self.s.model == "relative":
                rel = observation.relative
                Q[:, :nz] = np.asarray([rel[key] for key in self._rel_keys])
            else:
                ab = observation.absolute
                Q[:, :n] = np.asarray([ab[v] for v in self.vehicles])
                Q[:, n:nz] = np.asarray([ab[j] for j in self.leaders])
            Q[:, nz : nz + self._nr] = self._offsets(t)
            Q[:, nz + self._nr :] = self._controls_of(self.leaders, inbox, t)
            return Q
        lay, rel = self.layout, observation.relative
        pred = np.asarray([rel[key] for key in self._rel_keys])
        Q[:, lay.z0("predecessor")] = pred
        Q[:, lay.r("predecessor")] = self._offsets(t)
        Q[:, lay.w("predecessor")] = self._controls_of(self.leaders, inbox, t)
        if "leader" in lay.terms:
            zr = Q[:, lay.z0("leader")]
            zr[self._root_is_leader] = pred[self._root_is_leader]
            if self._root_keys:
                zr[~self._root_is_leader] = np.asarray([rel[key] for key in self._root_keys])
            Q[:, lay.z0("leader")] = zr
            Q[:, lay.r("leader")] = self._offsets(t, 1)
            Q[:, lay.w("leader")] = self._controls_of(self._root_ids, inbox, t)[self._root_index]
        for term, col in zip(self._succ_terms, self._succ_cols):
            Q[:, lay.z0(term)] = np.asarray([rel[(v, c)] for v, c in zip(self.vehicles, col)])
            Q[:, lay.r(term)] = -self._successor_offsets(t, col)
            Q[:, lay.w(term)] = self._controls_of(col, inbox, t)
        if "move" in lay.terms:
            Q[:, lay.z0("move")] = 0.0
            Q[:, lay.w("move")] = self._assumed.reshape(len(self.vehicles), -1)
        if lay.headway:
            ab = observation.absolute
            Q[:, lay.own_state] = np.asarray([ab[v] for v in self.vehicles])
        return Q

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        t_start = time.perf_counter()
        st = self.structure
        B, N, m = len(self.vehicles), self._N, self._m
        if self._k and abs(t - self._assumed_t0) > 1e-9 * max(1.0, abs(t)):
            self._shift_assumed(t)
        Q = self._fill(t, observation, inbox)
        f = Q @ st.F.T
        lb0, ub0 = st.lb0[None, :], st.ub0[None, :]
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
            eN = U @ st.EN_U.T + Q @ st.EN_p.T
            pad = eN[:, st.pad_rows] @ st.terminal.K.T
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
        P = Q @ st.T.T
        pr = st.problem
        costs = (((0.5 * U) @ pr.H + f) * U).sum() + ((P @ pr.K) * P).sum()
        UP = np.hstack([U, P])
        Y = UP[:, st.h0_idx]
        stage = ((Y @ st.h0) * Y).sum()
        E = (UP @ pr.E.T).reshape(B, N + 1, -1)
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
