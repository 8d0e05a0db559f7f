"""The leaders of an :class:`~flotilla.control.drhc.fleet.AvoidingFleet`, planned with arrays.

In the antipodal swap every vehicle is a DRHC leader tracking its own reference. Run one
by one, each of 1,000 leaders spends ~0.25 ms per update in Python around its share of
the batched solve: filling its parameters, the deadlock rule, mapping its rows onto its
inputs, its message and its diagnostics. :class:`LeaderArrays` does the same for all of
them in array operations, holding their state (assumed inputs, last predictions,
deadlock counters) as arrays:

- the parameters ``q = (x, r)`` of all members as one matrix (the references stacked,
  :class:`~flotilla.formation.stacked.StackedReferences`);
- the deadlock rule of :meth:`~flotilla.control.keepout.deadlock.DeadlockRule.steer`,
  vectorized (only a vehicle whose stuck timer runs out draws its yield, by name);
- the separating planes of the whole fleet (:func:`~flotilla.control.keepout.fleet_rows.fleet_rows`)
  and the obstacle half-planes, mapped onto the inputs in one ``einsum`` over all rows
  (the members share the prediction matrices);
- the local problems with rows in one :meth:`~flotilla.control.keepout.batch.RowBatchSolver.solve_flat`
  (packed without a loop over vehicles), those without in one
  :class:`~flotilla.solvers.batched_box.BatchedBoxQP`;
- the predicted positions of every message and the diagnostics as matrix products.

The arithmetic is that of :meth:`~flotilla.control.drhc.controller.DRHCController.plan_steps` with its
:class:`~flotilla.control.keepout.local.LocalAvoidance`; the tests compare the two paths. A
member can be taken when it is a leader, shares the fleet's condensed problem (one
Hessian), holds its reference over the horizon (no preview), has no terminal set and
its keep-out is convexified (``soft`` or ``hard``), solved in a batch
(:func:`eligible`); the others keep the per-vehicle route.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix

from flotilla.control.drhc.controller import DRHCController
from flotilla.control.keepout.avoider import Avoider
from flotilla.control.keepout.batch import (
    FlatRows,
    LimitedPositionRows,
    PositionRows,
    RowBatchSolver,
)
from flotilla.control.keepout.corridors import obstacle_corridor_rows, rest_box_rows, terminal_rows
from flotilla.control.keepout.deadlock import seek_lead
from flotilla.control.keepout.fleet_rows import FleetRows, fleet_rows
from flotilla.control.keepout.geometry import dot_last, obstacle_rows, pair_factor, rotate_normals
from flotilla.control.keepout.messages import PredictedControl
from flotilla.control.keepout.rows import Rows, solve_with_rows
from flotilla.control.keepout.subgoals import (
    IDLE_TIME,
    REACH,
    SEEK_DECEL,
    braking_distance,
    closing_ahead,
    detour_aims,
    keep_right,
    priority_yields,
    progress,
    right_of,
    seek,
    seek_speed,
)
from flotilla.formation.stacked import StackedReferences
from flotilla.models.base import Array
from flotilla.solvers.base import SolveStatus
from flotilla.solvers.batched_box import BatchedBoxQP

Ix = NDArray[np.intp]

#: a state-limit row enters a member's first batch when its slack at the shifted plan is below
#: this (relative to max(1, |bound|)); the others enter only when a solution violates them
LAZY_MARGIN = 0.05
#: rounds of adding the violated rows before the members still violating go alone with all rows
LAZY_ROUNDS = 4
#: violation of a left-out row that brings it in
LAZY_TOL = 1e-9


def eligible(c: DRHCController, first: DRHCController) -> bool:
    """Whether :class:`LeaderArrays` can plan ``c`` together with ``first`` (see the module)."""
    a = c.avoider
    if a is None or c.leader is not None or c._qp_solver is None:
        return False
    st = c.structure
    s = a.s
    f = first.avoider
    return (
        st is first.structure
        and st.reduced
        and st.nlp is None
        and st.soc_F is None
        and s.mode in ("soft", "hard", "corridor")
        and bool(s.batch_solve)
        and f is not None
        and s == f.s
        and a.obstacles == f.obstacles
        and a.dt == f.dt
        and bool(a.others) == bool(f.others)
        and c.s == first.s
    )


@dataclass(frozen=True)
class LeaderUpdate:
    """What :meth:`LeaderArrays.plan` returns for its members.

    Attributes
    ----------
    controls : ndarray, shape (V, N, n_u)
    messages : tuple of PredictedControl
        In member order.
    cost, stage_cost : float
        Summed over the members.
    error_norm : float
        Largest over the members.
    iterations : int
        Summed over the members (each batched member counts its batch's iterations).
    rows : ndarray of int, shape (V,)
        Rows of each member's local problem (0: its problem had only box constraints).
    bad : list of (int, SolveStatus)
        Members whose solve failed (they fell back to their assumed input).
    """

    controls: Array
    messages: tuple[PredictedControl, ...]
    cost: float
    stage_cost: float
    error_norm: float
    iterations: int
    rows: Ix
    bad: list[tuple[int, SolveStatus]]


class LeaderArrays:
    """Plan many DRHC leaders with keep-out rows as arrays (see the module).

    Parameters
    ----------
    controllers : sequence of DRHCController
        All :func:`eligible` with the first; their settings and structure are read, and
        from then on their state lives here.
    avoiders : sequence of Avoider
        Their keep-out rows (:attr:`DRHCController.avoider`): radii, settings, obstacles.
    solver : RowBatchSolver
        Solves the problems with rows (its counters count them).
    """

    def __init__(
        self, controllers: Sequence[DRHCController], avoiders: Sequence[Avoider], solver: RowBatchSolver
    ) -> None:
        c0 = controllers[0]
        la0 = c0._avoid
        assert la0 is not None
        st = c0.structure
        self.subs = list(controllers)
        self.vehicles = tuple(c.vehicle for c in controllers)
        self.V = len(controllers)
        self.N, self.m = c0._N, c0._m
        self.nz = c0.pm.nz
        self.dt = c0.update_period
        self.st = st
        self.settings = c0.s
        self.avoidance = avoiders[0].s
        self.obstacles = avoiders[0].obstacles
        self.others = bool(avoiders[0].others)
        self.sender_radii = avoiders[0].radii
        self.solver_name = c0.solver_name
        self.pos = np.asarray(la0.pos, dtype=np.intp)
        self.vel = np.asarray(list(c0.base.velocity_indices), dtype=np.intp)
        self.d = int(self.pos.shape[0])
        self.refs = StackedReferences([c.reference for c in controllers])  # type: ignore[misc]
        self.radii = np.array([a.radius for a in avoiders])
        goals = [c._avoid.deadlock.goal for c in controllers]  # type: ignore[union-attr]
        speeds = [c._avoid.deadlock.speed for c in controllers]  # type: ignore[union-attr]
        self.speeds = np.array([np.nan if v is None else v for v in speeds], dtype=float)
        self.has_goal = np.array([g is not None for g in goals])
        self.goals = np.array([np.full(len(la0.pos), np.nan) if g is None else g for g in goals])
        self.PU = la0.PU  # (N + 1, d, n_u N): shared by every member
        self.Pq = la0.Pq  # (N + 1, d, n_q)
        self._PU_flat = self.PU.reshape(-1, self.PU.shape[2])
        self.ZN_U, self.ZN_q, self.Az, self.Bu = la0.ZN_U, la0.ZN_q, la0.Az, la0.Bu
        self.deviation = la0.deviation
        self.bend = la0.avoider.bend
        self.stop_U: Array | None = la0.stop_U if la0.stop is not None else None
        self.stop_q: Array = la0.stop_q if la0.stop is not None else np.zeros((0, self.Pq.shape[2]))
        #: corridors: the positions' map with the stop input as one more "sample" (its bounds
        #: are rows on it), so every row stays in position space (:class:`PositionRows`)
        self.PU_ext: Array | None = None
        if self.stop_U is not None and self.stop_U.shape[0] == self.d:
            self.PU_ext = np.concatenate([self.PU, self.stop_U[None]], axis=0)
        #: each member's seek lead (s; subgoals.cruise_lead on the shared problem, per speed)
        seeking = self.avoidance.deadlock == "priority"
        leads = {v: seek_lead(c0, v) for v in set(self.speeds[np.isfinite(self.speeds)].tolist())} if seeking else {}
        self.leads = np.array([leads.get(v, 0.5 * self.N * self.dt) for v in self.speeds.tolist()])
        self.bound = c0.compatibility_bound
        self.H = st.problem.H
        self.box = BatchedBoxQP(self.H, threads=1)
        #: up to this many members without rows are solved one by one (by their own DAQP, as
        #: each vehicle does), more in one batched box QP (the same optimum, to its tolerance)
        self.box_alone = 32
        self.solver = solver
        #: the members' state limits (flotilla.control.mpc.state_limits): the same rows for all,
        #: appended to each member's keep-out rows (hard; a member outside the bound alone, soft)
        self.limits = st.limits
        self.limit_penalty = c0.s.limits.penalty if c0.s.limits is not None else 0.0
        self.reset()

    def reset(self) -> None:
        """Every member forgets its past (as :meth:`DRHCController.reset` does)."""
        V, N, m, d = self.V, self.N, self.m, self.d
        self.k = 0
        self.assumed = np.zeros((V, N * m))
        self.assumed_t0 = 0.0
        self.paths: Array | None = None  # (V, N + 1, d): each member's last predicted positions
        self.paths_t0 = 0.0
        self.stuck = np.zeros(V)
        self.attempt = np.zeros(V, dtype=np.intp)
        self.yield_until = np.full(V, -np.inf)
        self.yield_goal = np.zeros((V, d))
        self.yields = np.zeros(V, dtype=np.intp)
        self.sent_to_goal = np.full(V, -1.0)  # each member's distance to its goal, as last sent
        self.waited = np.zeros(V)  # each member's time stuck, as its messages tell
        self.slow = np.zeros(V)  # how long each member has been held back (subgoals.keep_right), s
        self.best = np.full(V, np.inf)  # closest distance to the goal so far, m (subgoals.progress)
        self.idle = np.zeros(V)  # time since it got closer, s
        self.neighbors = np.zeros(V, dtype=np.intp)  # neighbours with rows at the last update
        #: every sender's (distance to its goal, time stuck) of its last message (the fleet sets it)
        self._sender_info: dict[str, tuple[float, float]] = {}
        #: the senders' radii of the last update's senders (kept while they are the same)
        self._radii_of: tuple[list[str], Array] | None = None
        self._near: Array | None = None
        #: the fleet's rows are written into these from update to update (fleet_rows' ``work``)
        self._work: dict[str, Array] = {}
        self._tg = self._wt = self._sr = np.zeros(0)
        #: state-limit solves by kind (as DRHCController's): hard, soft (outside), retried
        self.limit_counts = {"hard": 0, "soft": 0, "retried": 0}
        #: extra solves of members whose solution violated a limit row left out (see plan)
        self.lazy_rounds = 0
        #: wall time of the last update's solves (the batches and any alone), s
        self.solve_time = 0.0

    # -- the members' own predictions, as the fleet's senders ------------------------------
    def predicted(self, t: float, steps: int) -> Array | None:
        """Each member's last predicted positions at ``t + k δ``, ``k = 0..steps``, shape (V, steps + 1, d).

        As :func:`~flotilla.control.keepout.messages.predicted_path` shifts one message; None
        before the first plan.
        """
        P = self.paths
        if P is None:
            return None
        shift = max(int(round((t - self.paths_t0) / self.dt)), 0)
        if shift + steps < P.shape[1]:
            return P[:, shift : shift + steps + 1]
        idx = np.minimum(shift + np.arange(steps + 1), P.shape[1] - 1)
        return P[:, idx]

    # -- one update --------------------------------------------------------------------------
    def plan(
        self, t: float, X: Array, senders: Sequence[str], paths: Array | None, pairs: Ix, own: Ix
    ) -> LeaderUpdate:
        """Plan every member at ``t``.

        Parameters
        ----------
        t : float
        X : ndarray, shape (V, n_x)
            The members' measured absolute states.
        senders : sequence of str, length S
            Every vehicle the fleet heard from (the members included).
        paths : ndarray, shape (S, N + 2, d), or None
            Their predicted positions at ``t + k δ`` (None: nobody heard from yet).
        pairs : ndarray of int, shape (K, 2)
            Candidate (member, sender) pairs.
        own : ndarray of int, shape (V,)
            Each member's own index among the senders (−1: none).
        """
        N, m, dt, st, V = self.N, self.m, self.dt, self.st, self.V
        pr = st.problem
        if self.k and abs(t - self.assumed_t0) > 1e-9 * max(1.0, abs(t)):
            self._shift_assumed(t)
        nz = self.nz
        Q = np.empty((V, st.T.shape[1]))
        Q[:, :nz] = X
        ref = self.refs.states(t)
        Q[:, nz : nz + ref.shape[1]] = ref
        # each candidate pair's distance at t (the deadlock rule's and the rows', the same arithmetic)
        self._near = None
        if paths is not None and len(senders) and pairs.shape[0]:
            gap = X[:, self.pos][pairs[:, 0]] - paths[pairs[:, 1], 0]
            self._near = np.sqrt(dot_last(gap, gap))
        self._senders_now(senders)
        self._steer(t, X, Q, senders, paths, pairs, own)
        if self.k == 0 or not self.settings.compatibility:
            lb = np.broadcast_to(st.lb0, (V, st.lb0.shape[0]))
            ub = np.broadcast_to(st.ub0, (V, st.ub0.shape[0]))
        else:
            b = self.bound
            lb = np.maximum(st.lb0, self.assumed - b)
            ub = np.minimum(st.ub0, self.assumed + b)
        # stacked matrix-vector products (one BLAS gemv per member, as each vehicle computes
        # F q and Pq q): the same bits as the per-vehicle path, which the batch's 1e-9
        # tolerance on the rows would otherwise turn into differences of ~1e-8 in the inputs
        f = _gemv(st.F, Q)
        C = _gemv(self.Pq, Q[:, None, :])  # positions with zero input, steps 1..N + 1, (V, N + 1, d)
        now = X[:, self.pos]
        flat: FlatRows | PositionRows | LimitedPositionRows = self._rows(t, now, C, senders, paths, pairs, own, Q)
        counts = flat.counts  # keep-out rows (reported); the state limits come after them
        outside = np.zeros(V, dtype=bool)
        lim = self.limits
        keep_flat = flat
        if lim is not None:
            # the limit rows an input within the bounds can reach; of those, first only the ones
            # near their bound at the shifted plan, then every one a solution violates (below)
            lim_upper = lim.upper_batch(X)
            reach = lim.reachable(lb, ub, lim_upper)
            outside = lim.outside_batch(X)
            guess = np.minimum(np.maximum(self.assumed, lb), ub)
            near = lim_upper - guess @ lim.G.T <= LAZY_MARGIN * np.maximum(1.0, np.abs(lim_upper))
            sel = reach & (near | outside[:, None])
            if isinstance(flat, PositionRows):
                # corridors: every reachable limit row, on the inputs only when the constraint
                # generation of the solve needs it (it checks them all: no rounds here)
                sel = reach.copy()
                mv, mr = np.nonzero(sel)
                flat = LimitedPositionRows(flat, lim.G, lim_upper, mv.astype(np.intp), mr.astype(np.intp))
            else:
                flat = self._with_limits(keep_flat, lim_upper, sel)
        U = np.zeros((V, N * m))
        cost = np.zeros(V)
        iters = np.zeros(V, dtype=np.intp)
        ok = np.ones(V, dtype=bool)
        status: dict[int, SolveStatus] = {}
        t_solve = time.perf_counter()
        if not (self.k == 0 and self.others):  # else: the zero first plan, no solve
            with_rows = flat.counts > 0
            batch = with_rows & ~outside
            retried = self.limit_counts["retried"]
            if batch.any():
                idx = np.flatnonzero(batch)
                self._solve_rows(idx, f, lb, ub, flat, U, cost, iters, ok, status)
                for _ in range(LAZY_ROUNDS if lim is not None else 0):
                    # rows left out that the solutions violate: add them, solve those members again
                    assert lim is not None
                    viol = reach[idx] & ~sel[idx] & (U[idx] @ lim.G.T > lim_upper[idx] + LAZY_TOL)
                    again = viol.any(axis=1)
                    if not again.any():
                        break
                    idx = idx[again]
                    sel[idx] |= viol[again]
                    self.lazy_rounds += 1
                    flat = self._with_limits(keep_flat, lim_upper, sel)
                    self._solve_rows(idx, f, lb, ub, flat, U, cost, iters, ok, status)
                else:
                    if lim is not None:  # still violated after the rounds: every reachable row, alone
                        viol = reach[idx] & ~sel[idx] & (U[idx] @ lim.G.T > lim_upper[idx] + LAZY_TOL)
                        rest = idx[viol.any(axis=1)]
                        if rest.size:
                            sel[rest] = reach[rest]
                            flat = self._with_limits(keep_flat, lim_upper, sel)
                            for i in rest:
                                self._solve_alone(int(i), f, lb, ub, flat, U, cost, iters, ok, status)
            if lim is not None:  # the batch's members solved with hard limits (the rest retried soft)
                self.limit_counts["hard"] += int(batch.sum()) - (self.limit_counts["retried"] - retried)
            for i in np.flatnonzero(outside):  # over the bound: soft limits, alone
                self._solve_alone(int(i), f, lb, ub, flat, U, cost, iters, ok, status, soft=True)
            if not with_rows.all():
                self._solve_box(np.flatnonzero(~with_rows), f, lb, ub, U, cost, iters, ok, status)
        self.solve_time = time.perf_counter() - t_solve
        bad = np.flatnonzero(~ok)
        if bad.size:
            U[bad] = self.assumed[bad]
        controls = U.reshape(V, N, m)
        assumed = np.empty((V, N, m))
        assumed[:, :-1] = controls[:, 1:]
        if self.stop_U is not None:  # corridors: every plan ends at rest
            assumed[:, -1] = _gemv(self.stop_U, U) + _gemv(self.stop_q, Q)
        elif self.settings.padding == "terminal":
            eN = _gemv(st.EN_U, U) + _gemv(st.EN_p, Q)
            pad = _gemv(st.terminal.K, eN[:, st.pad_rows])
            if self.settings.u_max is not None:
                pad = np.clip(pad, -self.settings.u_max, self.settings.u_max)
            assumed[:, -1] = pad
        else:
            assumed[:, -1] = 0.0
        self.assumed = assumed.reshape(V, N * m)
        self.assumed_t0 = t + dt
        self.k += 1
        msgs = self._messages(t, U, Q, C, assumed)
        # diagnostics for the metrics (not part of computing the control)
        p = Q @ st.T.T
        const = np.einsum("vi,ij,vj->v", p, pr.K, p)
        if bad.size:
            Ub = U[bad]
            cost[bad] = 0.5 * np.einsum("vi,ij,vj->v", Ub, self.H, Ub) + (f[bad] * Ub).sum(axis=1)
        Y = np.concatenate([U, p], axis=1)
        ys = Y[:, st.h0_idx]
        stage = np.einsum("vi,ij,vj->v", ys, st.h0, ys)
        E = (Y @ pr.E.T).reshape(V, N + 1, -1)
        enorm = float(np.sqrt((E * E).sum(axis=2).max())) if V else 0.0
        return LeaderUpdate(
            controls,
            msgs,
            float((cost + const).sum()),
            float(stage.sum()),
            enorm,
            int(iters.sum()),
            counts,
            sorted(status.items()),
        )

    def _shift_assumed(self, t: float) -> None:
        """Skipped updates: align the assumed inputs with ``t`` (zero beyond the old horizon)."""
        N, m = self.N, self.m
        shift = int(round((t - self.assumed_t0) / self.dt))
        a = np.zeros((self.V, N, m))
        old = self.assumed.reshape(self.V, N, m)
        if 0 < shift < N:
            a[:, : N - shift] = old[:, shift:]
        elif shift <= 0:
            a = old
        self.assumed = a.reshape(self.V, N * m)
        self.assumed_t0 = t

    def _senders_now(self, senders: Sequence[str]) -> None:
        """Every sender's radius, distance to its goal and time stuck (its last message), as arrays."""
        got = self._radii_of
        if got is None or got[0] != senders:
            got = (list(senders), np.array([self.sender_radii.get(v, np.nan) for v in senders]))
            self._radii_of = got
        self._sr = got[1]
        if self.avoidance.deadlock == "priority":
            info = self._sender_info
            tw = [info.get(v, (-1.0, 0.0)) for v in senders]
            self._tg = np.array([x[0] for x in tw], dtype=float)
            self._wt = np.array([x[1] for x in tw], dtype=float)

    def _steer(
        self, t: float, X: Array, Q: Array, senders: Sequence[str] = (), paths: Array | None = None,
        pairs: Ix | None = None, own: Ix | None = None,
    ) -> None:
        """:meth:`~flotilla.control.keepout.deadlock.DeadlockRule.steer` of every member: edits ``Q``."""
        s = self.avoidance
        if s.stuck_time <= 0:
            return
        nz, d = self.nz, self.d
        p = X[:, self.pos]
        goal_sl = slice(nz, nz + d)
        vel_sl = slice(nz + d, nz + 2 * d)
        yielding = t < self.yield_until
        if yielding.any():
            Q[yielding, goal_sl] = self.yield_goal[yielding]
            Q[yielding, vel_sl] = 0.0
            self.best[yielding], self.idle[yielding] = np.inf, 0.0  # the progress timer starts again after
        free = ~yielding
        goal = Q[:, goal_sl].copy()
        speed = np.sqrt((X[:, self.vel] ** 2).sum(axis=1)) if self.vel.size else np.zeros(self.V)
        gap = goal - p
        far = np.sqrt((gap * gap).sum(axis=1)) > s.goal_tolerance
        blocked = far & (speed < s.stuck_speed) & (self.neighbors > 0)
        self.stuck = np.where(free, np.where(blocked, self.stuck + self.dt, 0.0), self.stuck)
        self.waited = np.where(free, self.stuck, self.waited)  # what the messages tell (before a yield resets it)
        if s.deadlock == "priority":  # getting nowhere for IDLE_TIME counts as stuck (subgoals.progress)
            track = free & self.has_goal & np.isfinite(self.speeds)
            if track.any():
                g = self.goals[track] - p[track]
                self.best[track], self.idle[track] = progress(
                    self.best[track], self.idle[track], np.sqrt(dot_last(g, g)), s.goal_tolerance, self.dt,
                )
                idle = track & (self.idle >= IDLE_TIME - 1e-9)
                self.waited[idle] = np.maximum(self.waited[idle], s.stuck_time)
        yielded = np.zeros(self.V, dtype=bool)
        if s.deadlock == "priority" and paths is not None and pairs is not None and own is not None and len(senders):
            self._priority(t, p, Q, free, senders, paths, pairs, own, goal_sl, vel_sl, yielded)
        if s.deadlock in ("priority", "right_hand"):
            hit = free & ~yielded & (self.stuck >= s.stuck_time - 1e-9)
        else:
            hit = np.zeros(self.V, dtype=bool)
        for i in np.flatnonzero(hit):  # rare: a vehicle whose timer ran out draws its yield
            self.stuck[i] = 0.0
            self.attempt[i] += 1
            if pair_factor(self.vehicles[i], f"yield{self.attempt[i]}") - 0.5 < s.yield_share:
                away = p[i] - goal[i]
                away /= max(float(np.linalg.norm(away)), 1e-9)
                away = rotate_normals(away[None], s.yield_angle)[0]
                self.yield_goal[i] = p[i] + s.yield_distance * away
                self.yield_until[i] = t + s.yield_time
                self.yields[i] += 1
                Q[i, goal_sl] = self.yield_goal[i]
                Q[i, vel_sl] = 0.0
                yielded[i] = True
        if s.deadlock == "priority":  # seek the goal from here (or a subgoal past the parked neighbour ahead)
            act = free & ~yielded & self.has_goal & np.isfinite(self.speeds)
            aim = self.goals.copy()
            moving = np.zeros(self.V, dtype=bool)
            detoured = np.zeros(self.V, dtype=bool)
            if paths is not None and pairs is not None and own is not None and len(senders):
                moving = self._moving_near(p, act, senders, paths, pairs, own)
                det = self._detour(p, act & far, senders, paths, pairs, own)
                detoured = ~np.isnan(det[:, 0])
                aim[detoured] = det[detoured]
            if act.any():
                gap_g = self.goals[act] - p[act]
                u_max = self.settings.u_max
                to_goal = np.sqrt(dot_last(gap_g, gap_g))
                decel = SEEK_DECEL * (u_max or np.inf)
                turn = None
                if self.vel.size:  # keep right when held back, or ahead of a predicted conflict
                    far_ = to_goal > s.goal_tolerance
                    crowded = moving[act] & far_
                    wanted = seek_speed(self.speeds[act], decel, to_goal)
                    closing = np.zeros(self.V, dtype=bool)
                    if paths is not None and pairs is not None and own is not None and len(senders):
                        want = np.zeros(self.V)
                        want[act] = wanted
                        closing = self._closing(p, aim, want, act, senders, paths, pairs, own)
                    self.slow[act], turn = keep_right(
                        self.slow[act], p[act], aim[act], X[act][:, self.vel], wanted,
                        crowded, self.dt, to_goal, 2 * self.radii[act] + s.margin, closing[act] & far_,
                    )
                brake = None
                if self.vel.size and u_max is not None:
                    brake = np.where(
                        detoured[act], -np.inf,
                        braking_distance(p[act], self.goals[act], X[act][:, self.vel], u_max, self.dt),
                    )
                pos, vel = seek(
                    p[act], aim[act], to_goal, self.speeds[act], decel, 0.5 * s.goal_tolerance, bool(self.vel.size),
                    self.leads[act], turn, brake,
                )
                Q[act, goal_sl] = pos
                if self.vel.size:
                    Q[act, vel_sl] = vel
                yielded |= act  # (no tangential bias)
        if s.tangential_bias:
            bias = free & ~yielded & far
            if bias.any():
                side = rotate_normals(gap[bias], -math.pi / 2)
                Q[bias, goal_sl] = goal[bias] + s.tangential_bias * side

    def _moving_near(
        self, p: Array, act: NDArray[np.bool_], senders: Sequence[str], paths: Array, pairs: Ix, own: Ix,
    ) -> NDArray[np.bool_]:
        """Which members ``act`` have a neighbour not parked at its goal within ``REACH`` keep-out distances."""
        s = self.avoidance
        vi, sj = pairs[:, 0], pairs[:, 1]
        tg = self._tg
        parked = (tg >= 0.0) & (tg <= s.goal_tolerance)
        ok = act[vi] & (sj != own[vi]) & ~parked[sj]
        out = np.zeros(self.V, dtype=bool)
        if not ok.any():
            return out
        vi = vi[ok]
        dist = self._pair_distance(p, paths, pairs, ok)
        out[vi[dist <= REACH * (2 * self.radii[vi] + s.margin)]] = True
        return out

    def _closing(
        self, p: Array, aim: Array, wanted: Array, act: NDArray[np.bool_], senders: Sequence[str], paths: Array,
        pairs: Ix, own: Ix,
    ) -> NDArray[np.bool_]:
        """Which members ``act`` predict a conflict with a moving neighbour ahead (:func:`closing_ahead`)."""
        s = self.avoidance
        vi, sj = pairs[:, 0], pairs[:, 1]
        ok = act[vi] & (sj != own[vi])
        vi, sj = vi[ok], sj[ok]
        if vi.size == 0:
            return np.zeros(self.V, dtype=bool)
        msgs = self._sender_info
        tg = np.array([msgs.get(v, (-1.0, 0.0))[0] for v in senders])
        radii = np.array([self.sender_radii.get(v, np.nan) for v in senders])
        nxt = paths[:, 1] if paths.shape[1] > 1 else paths[:, 0]
        return closing_ahead(
            vi, sj, p, aim, wanted, paths[:, 0], nxt, ~((tg >= 0.0) & (tg <= s.goal_tolerance)),
            self.radii[vi] + radii[sj] + s.margin, self.dt, self.V,
        )

    def _pair_distance(self, p: Array, paths: Array, pairs: Ix, ok: NDArray[np.bool_]) -> Array:
        """The distance at t of the candidate pairs ``ok`` (from :meth:`plan`'s, or measured)."""
        if self._near is not None and self._near.shape[0] == pairs.shape[0]:
            return self._near[ok]
        gap = p[pairs[ok, 0]] - paths[pairs[ok, 1], 0]
        return np.sqrt(dot_last(gap, gap))

    def _detour(
        self, p: Array, act: NDArray[np.bool_], senders: Sequence[str], paths: Array, pairs: Ix, own: Ix,
    ) -> Array:
        """The priority rule's subgoals past parked neighbours (:func:`detour_aims`) of the members ``act`` (NaN: none)."""
        s = self.avoidance
        vi, sj = pairs[:, 0], pairs[:, 1]
        tg = self._tg
        parked = (tg >= 0.0) & (tg <= s.goal_tolerance)
        # only parked neighbours are passed (detour_aims): the other pairs are left out first
        ok = act[vi] & (sj != own[vi]) & parked[sj]
        vi, sj = vi[ok], sj[ok]
        if vi.size == 0:
            return np.full((self.V, self.d), np.nan)
        return detour_aims(vi, sj, p, self.goals, paths[:, 0], parked, self.radii[vi] + self._sr[sj] + s.margin, self.V)

    def _priority(
        self, t: float, p: Array, Q: Array, free: NDArray[np.bool_], senders: Sequence[str], paths: Array,
        pairs: Ix, own: Ix, goal_sl: slice, vel_sl: slice, yielded: NDArray[np.bool_],
    ) -> None:
        """The priority rule (:mod:`flotilla.control.keepout.subgoals`) for every free member with a goal."""
        s = self.avoidance
        vi, sj = pairs[:, 0], pairs[:, 1]
        tg, wt = self._tg, self._wt
        # only a member parked at its goal makes way for a stuck neighbour (priority_yields): the
        # other pairs are left out first
        mine = self.sent_to_goal
        parked = (mine >= 0) & (mine <= s.goal_tolerance)
        stuck = wt >= s.stuck_time - 1e-9
        ok = free[vi] & self.has_goal[vi] & (sj != own[vi]) & parked[vi] & stuck[sj]
        if not ok.any():
            return
        gap = self._pair_distance(p, paths, pairs, ok)
        vi, sj = vi[ok], sj[ok]
        reach = REACH * (2 * self.radii[vi] + s.margin)
        names = np.asarray(self.vehicles, dtype=object)
        k = priority_yields(
            vi, sj, gap, self.sent_to_goal, names, tg,
            np.asarray(senders, dtype=object), stuck, reach, s.goal_tolerance, self.V,
        )
        for i in np.flatnonzero(k >= 0):  # rare: step out of the higher-priority neighbour's way
            j = paths[sj[k[i]], 0]
            self.stuck[i] = 0.0
            self.yield_goal[i] = p[i] + s.yield_distance * right_of((j - p[i])[None])[0]
            self.yield_until[i] = t + s.yield_time
            self.yields[i] += 1
            Q[i, goal_sl] = self.yield_goal[i]
            Q[i, vel_sl] = 0.0
            yielded[i] = True

    def _rows(
        self, t: float, now: Array, C: Array, senders: Sequence[str], paths: Array | None, pairs: Ix, own: Ix,
        Q: Array,
    ) -> FlatRows | PositionRows:
        """Every member's rows ``A U ≥ lower`` (vehicles, then obstacles), flat."""
        V, N1 = self.V, self.N + 1
        prev = self.predicted(t, N1)
        own_prev = prev[:, 1:] if prev is not None else _gemv(self.PU, self.assumed[:, None, :]) + C
        s = self.avoidance
        normals, bs, steps, groups, owners = [], [], [], [], []
        n_groups = np.zeros(V, dtype=np.intp)
        if self.others and paths is not None and len(senders):
            dev = np.broadcast_to(self.deviation if self.k else np.full(N1, np.inf), (V, N1))
            # corridors with only the fleet's rows and the stop input's: those written after the others
            box = self.stop_U is not None and self.limits is not None and self.limits.box is not None
            tail = self.PU_ext is not None and not self.obstacles and not box and self.settings.u_max is not None
            fr = fleet_rows(
                self.vehicles, self.radii, now, own_prev, own, dev, senders, self._sr, paths, pairs, s, self.dt,
                prev[:, 0] if prev is not None else None, self._near, 2 * self.d * V if tail else 0, self._work,
            )
            self.neighbors = fr.neighbor_counts
            if tail:
                return self._tail_rows(fr, C, Q)
            normals.append(fr.normals)
            bs.append(fr.b)
            steps.append(fr.steps)
            groups.append(fr.groups)
            owners.append(fr.owner)
            n_groups = fr.neighbor_counts
        self.neighbors = n_groups
        if self.obstacles:
            corridor = s.mode == "corridor"
            start = now if prev is None else prev[:, 0]
            for i in range(V):
                if corridor:
                    n, b, k = obstacle_corridor_rows(
                        np.concatenate([start[i][None], own_prev[i]]), self.obstacles,
                        float(self.radii[i]) + s.margin + 0.5 * self.bend, s.obstacle_rotation, s.sensing_radius,
                    )
                else:
                    n, b, k = obstacle_rows(now[i], own_prev[i], self.obstacles, float(self.radii[i]), s, self.dt)
                if k.size:
                    normals.append(n)
                    bs.append(b)
                    steps.append(k)
                    groups.append(n_groups[i] + np.arange(k.shape[0]) // N1)
                    owners.append(np.full(k.shape[0], i, dtype=np.intp))
        if self.stop_U is not None and self.limits is not None and self.limits.box is not None:
            # corridors with a workspace: every member's rest point in the box (rest_box_rows)
            bn, bb, bk = rest_box_rows(self.limits.box, self.N)
            normals.append(np.tile(bn, (V, 1)))
            bs.append(np.tile(bb, V))
            steps.append(np.tile(bk, V))
            groups.append(np.zeros(V * bk.shape[0], dtype=np.intp))
            owners.append(np.repeat(np.arange(V, dtype=np.intp), bk.shape[0]))
        nu = self.PU.shape[2]
        if self.PU_ext is not None:
            return self._position_rows(normals, bs, steps, groups, owners, C, Q)
        if not normals and self.stop_U is None:
            return FlatRows(np.zeros((0, nu)), np.zeros(0), np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(V, np.intp))
        if normals:
            owner = np.concatenate(owners)
            srt = np.argsort(owner, kind="stable")  # each member's vehicle rows, then its obstacle rows
            n = np.concatenate(normals)[srt]
            b = np.concatenate(bs)[srt]
            k = np.concatenate(steps)[srt]
            owner = owner[srt]
            grp = np.concatenate(groups)[srt]
            # rows_on_inputs of every member at once, p_k = PU[k] U + C[v, k]: A = W PU with W the
            # sparse (R, (N + 1) d) matrix of each row's normal at its step's columns
            R, d = n.shape
            cols = (k[:, None] * d + np.arange(d)[None, :]).reshape(-1)
            W = csr_matrix((n.reshape(-1), cols, np.arange(0, R * d + 1, d)), shape=(R, N1 * d))
            A = np.asarray(W @ self._PU_flat)
            Ck = C[owner, k]
            lower = b - dot_last(n, Ck)
        else:
            A, lower = np.zeros((0, nu)), np.zeros(0)
            owner, grp = np.zeros(0, np.intp), np.zeros(0, np.intp)
        if self.stop_U is not None:
            # corridors: every member's stop input within the input bound, after its other rows
            At, lt = terminal_rows(self.stop_U, self.stop_q, Q, self.settings.u_max)
            T = At.shape[0]
            if T:
                A = np.vstack([A, np.tile(At, (V, 1))])
                lower = np.concatenate([lower, lt.reshape(-1)])
                owner = np.concatenate([owner, np.repeat(np.arange(V, dtype=np.intp), T)])
                grp = np.concatenate([grp, np.zeros(V * T, np.intp)])
                srt = np.argsort(owner, kind="stable")
                A, lower, owner, grp = A[srt], lower[srt], owner[srt], grp[srt]
        return FlatRows(A, lower, owner, grp, np.bincount(owner, minlength=V))

    def _position_rows(
        self, normals: list[Array], bs: list[Array], steps: list[Ix], groups: list[Ix], owners: list[Ix],
        C: Array, Q: Array,
    ) -> PositionRows:
        """Corridors: every member's rows in position space, the stop input's bounds as one more "sample"."""
        V, N1, d = self.V, self.N + 1, self.d
        assert self.PU_ext is not None and self.stop_q is not None
        u_max = self.settings.u_max
        if u_max is not None:  # ±e_c ᵀ (K z_N) ≥ −u_max at the extra sample N + 1
            eye = np.eye(d)
            normals.append(np.tile(np.vstack([eye, -eye]), (V, 1)))
            bs.append(np.full(2 * d * V, -float(u_max)))
            steps.append(np.full(2 * d * V, N1, dtype=np.intp))
            groups.append(np.zeros(2 * d * V, dtype=np.intp))
            owners.append(np.repeat(np.arange(V, dtype=np.intp), 2 * d))
        if not normals:
            z = np.zeros(0, dtype=np.intp)
            return PositionRows(np.zeros((0, d)), np.zeros(0), z, z, z, np.zeros(V, np.intp), self.PU_ext, C)
        owner = np.concatenate(owners)
        srt = np.argsort(owner, kind="stable")  # vehicle rows, obstacle rows, the stop input's
        C_ext = np.concatenate([C, (Q @ self.stop_q.T)[:, None, :]], axis=1)
        return PositionRows(
            np.concatenate(normals)[srt], np.concatenate(bs)[srt], np.concatenate(steps)[srt].astype(np.intp),
            owner[srt], np.concatenate(groups)[srt].astype(np.intp), np.bincount(owner, minlength=V),
            self.PU_ext, C_ext,
        )

    def _tail_rows(self, fr: FleetRows, C: Array, Q: Array) -> PositionRows:
        """Corridors with only the fleet's rows: the stop input's bounds written into the rows' tail.

        The same rows as :meth:`_position_rows`, each member's in the same order (its vehicle rows,
        then its stop input's), without copying the vehicle rows: the stop input's rows of all
        members come after all vehicle rows (the batch takes each problem's rows in their order,
        wherever they are).
        """
        V, N1, d = self.V, self.N + 1, self.d
        assert self.PU_ext is not None and self.settings.u_max is not None
        R0 = int(fr.row_cut[-1])
        eye = np.eye(d)
        fr.normals[R0:] = np.tile(np.vstack([eye, -eye]), (V, 1))
        fr.b[R0:] = -float(self.settings.u_max)
        fr.steps[R0:] = N1
        fr.groups[R0:] = 0
        fr.owner[R0:] = np.repeat(np.arange(V, dtype=np.intp), 2 * d)
        C_ext = np.concatenate([C, (Q @ self.stop_q.T)[:, None, :]], axis=1)
        counts = (np.diff(fr.row_cut) + 2 * d).astype(np.intp)
        return PositionRows(fr.normals, fr.b, fr.steps, fr.owner, fr.groups, counts, self.PU_ext, C_ext)

    def _with_limits(
        self, flat: FlatRows | PositionRows | LimitedPositionRows, upper: Array, keep: NDArray[np.bool_]
    ) -> FlatRows:
        """``flat`` with every member's state-limit rows ``keep`` (V, R) after its keep-out rows
        (group −1: hard in the batch); ``upper`` (V, R) their bounds."""
        lim = self.limits
        assert lim is not None and isinstance(flat, FlatRows)
        V = self.V
        mv, mr = np.nonzero(keep)  # member-major: each member's rows in their order
        nl = np.bincount(mv, minlength=V).astype(np.intp)
        self._limit_counts = nl
        self._limit_rows = mr
        # per member: its keep-out rows, then its limits (scattered to their places, no sort)
        counts = flat.counts + nl
        start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp)
        kstart = np.concatenate([[0], np.cumsum(flat.counts)[:-1]]).astype(np.intp)
        lstart = np.concatenate([[0], np.cumsum(nl)[:-1]]).astype(np.intp)
        kpos = start[flat.owner] + (np.arange(flat.owner.shape[0]) - kstart[flat.owner])
        lpos = start[mv] + flat.counts[mv] + (np.arange(mv.shape[0]) - lstart[mv])
        total = int(counts.sum())
        A = np.empty((total, lim.G.shape[1]))
        A[kpos] = flat.A
        A[lpos] = -lim.G[mr]
        lower = np.empty(total)
        lower[kpos] = flat.lower
        lower[lpos] = -upper[mv, mr]
        owner = np.empty(total, np.intp)
        owner[kpos] = flat.owner
        owner[lpos] = mv
        groups = np.empty(total, np.intp)
        groups[kpos] = flat.groups
        groups[lpos] = -1
        return FlatRows(A, lower, owner, groups, counts)

    def _member_rows(self, i: int, flat: FlatRows | PositionRows | LimitedPositionRows) -> tuple[Rows, NDArray[np.intp]]:
        """Member ``i``'s rows as one :class:`Rows` (its state limits last, hard), and which of the
        limit rows they are."""
        if isinstance(flat, LimitedPositionRows):
            idx, nl, which = flat.of_problem(i)
            A, lower = flat.take(idx)
            return Rows(A, lower, 0, (), flat.position.groups[idx[: idx.shape[0] - nl]], nl), which
        if isinstance(flat, PositionRows):  # (without state limits) its rows, wherever they are (_tail_rows)
            idx = np.flatnonzero(flat.owner == i)
            A, lower = flat.take(idx)
            return Rows(A, lower, 0, (), flat.groups[idx], 0), np.zeros(0, np.intp)
        cut = np.concatenate([[0], np.cumsum(flat.counts)])
        a, e = cut[i], cut[i + 1]
        nl = int(self._limit_counts[i]) if self.limits is not None else 0
        lc = np.concatenate([[0], np.cumsum(self._limit_counts)]) if self.limits is not None else None
        which = self._limit_rows[lc[i] : lc[i + 1]] if lc is not None else np.zeros(0, np.intp)
        A, lower = flat.take(np.arange(a, e))
        return Rows(A, lower, 0, (), flat.groups[a : e - nl], nl), which

    def _solve_alone(
        self, i: int, f: Array, lb: Array, ub: Array, flat: FlatRows | PositionRows | LimitedPositionRows, U: Array, cost: Array,
        iters: Ix, ok: NDArray[np.bool_], status: dict[int, SolveStatus], soft: bool = False,
    ) -> None:
        """Member ``i`` alone (DAQP): its state limits hard (soft when ``soft``, or when hard fails)."""
        s = self.avoidance
        rows, which = self._member_rows(i, flat)
        lim = self.limits
        if lim is not None and soft:
            rows = Rows(rows.A, rows.lower, 0, (), rows.groups, rows.limits, lim.steps[which], True, self.limit_penalty)
            self.limit_counts["soft"] += 1
        sol = solve_with_rows(self.H, f[i], lb[i], ub[i], rows, s, self.solver_name)
        if lim is not None and not soft:
            if not sol.status.ok:
                self.limit_counts["retried"] += 1
                rows = Rows(rows.A, rows.lower, 0, (), rows.groups, rows.limits, lim.steps[which], True, self.limit_penalty)
                sol = solve_with_rows(self.H, f[i], lb[i], ub[i], rows, s, self.solver_name)
        iters[i] = sol.iterations
        if sol.status.ok:
            U[i], cost[i] = sol.x, sol.cost
        else:
            ok[i] = False
            status[i] = sol.status

    def _solve_rows(
        self, idx: Ix, f: Array, lb: Array, ub: Array, flat: FlatRows | PositionRows | LimitedPositionRows, U: Array,
        cost: Array, iters: Ix, ok: NDArray[np.bool_], status: dict[int, SolveStatus],
    ) -> None:
        """The members ``idx`` (each with rows) in one batch; the unconverged alone (DAQP)."""
        s = self.avoidance
        soft = s.mode == "soft"
        back = np.full(self.V, -1, dtype=np.intp)
        back[idx] = np.arange(idx.size)
        # some members may be solved elsewhere (their state limits soft): their rows left out
        keep = None if idx.size == self.V else back[flat.owner] >= 0
        sub = flat.problems(back, flat.counts[idx], keep)
        got = self.solver.solve_flat(
            self.H, f[idx], lb[idx], ub[idx], sub, self.assumed[idx], soft, s.penalty, s.mode == "corridor"
        )
        conv = got.converged
        good = idx[conv]
        U[good] = got.x[conv]
        cost[good] = got.cost[conv]
        iters[good] = got.iterations
        self.solver.counts["batched"] += int(conv.sum())
        for j in np.flatnonzero(~conv):
            self.solver.counts["unconverged"] += 1
            self._solve_alone(int(idx[j]), f, lb, ub, flat, U, cost, iters, ok, status)

    def _solve_box(
        self, idx: Ix, f: Array, lb: Array, ub: Array, U: Array, cost: Array, iters: Ix,
        ok: NDArray[np.bool_], status: dict[int, SolveStatus],
    ) -> None:
        """The members ``idx`` without rows: each with its own DAQP (a few), or one batched box QP."""
        if idx.size <= self.box_alone:  # as each vehicle solves it (the same bits)
            for i in idx.tolist():
                qs = self.subs[i]._qp_solver
                assert qs is not None
                qs.update(f=f[i], lb=lb[i], ub=ub[i], soc_g=None)
                sol1 = qs.solve()
                U[i], cost[i], iters[i] = sol1.x, sol1.cost, sol1.iterations
                if not sol1.status.ok:
                    ok[i] = False
                    status[i] = sol1.status
            return
        lo, up = np.ascontiguousarray(lb[idx]), np.ascontiguousarray(ub[idx])
        warm_up, warm_lo = BatchedBoxQP.active_sets(np.clip(self.assumed[idx], lo, up), lo, up)
        sol = self.box.solve(np.ascontiguousarray(f[idx]), lo, up, warm_up, warm_lo)
        x = sol.x
        U[idx] = x
        cost[idx] = 0.5 * np.einsum("vi,ij,vj->v", x, self.H, x) + (f[idx] * x).sum(axis=1)
        iters[idx] = sol.iterations
        for j, stt in enumerate(sol.status):
            if not stt.ok:
                ok[idx[j]] = False
                status[int(idx[j])] = stt

    def _messages(
        self, t: float, U: Array, Q: Array, C: Array, assumed: Array
    ) -> tuple[PredictedControl, ...]:
        """Every member's assumed control with its positions at ``t + δ … t + (N + 1) δ``."""
        N, d, V, dt = self.N, self.d, self.V, self.dt
        P = np.empty((V, N + 1, d))
        P[:, :N] = np.einsum("kdu,vu->vkd", self.PU[:N], U) + C[:, :N]
        zN = _gemv(self.ZN_U, U) + _gemv(self.ZN_q, Q)
        P[:, N] = (_gemv(self.Az, zN) + _gemv(self.Bu, assumed[:, -1]))[:, self.pos]
        self.paths = P
        self.paths_t0 = t + dt
        flatP = P.reshape(V, -1)
        k = self.k
        gap = Q[:, self.pos] - self.goals
        to_goal = np.where(self.has_goal, np.sqrt(dot_last(gap, gap)), -1.0)
        self.sent_to_goal = to_goal
        tg, wt = to_goal.tolist(), self.waited.tolist()
        return tuple(
            PredictedControl(v, t + dt, dt, assumed[i], k, flatP[i], d, tg[i], wt[i])
            for i, v in enumerate(self.vehicles)
        )

    def state_of(self, i: int) -> dict[str, Any]:
        """Member ``i``'s state (for tests and diagnostics)."""
        return {
            "k": self.k,
            "assumed": self.assumed[i].reshape(self.N, self.m),
            "stuck": float(self.stuck[i]),
            "yields": int(self.yields[i]),
            "neighbors": int(self.neighbors[i]),
        }


def _gemv(M: Array, x: Array) -> Array:
    """``M @ x[..., i]`` for every leading index: one matrix-vector product each (``M`` broadcast)."""
    out: Array = np.matmul(M, x[..., None])[..., 0]
    return out


__all__ = ["LeaderArrays", "LeaderUpdate", "eligible"]
