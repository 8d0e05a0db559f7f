"""DRHC for many followers at once: one vectorized solve of all their local problems.

Followers with the same local problem structure (model, horizon, weights,
constraint pattern) share one condensed Hessian; :class:`BatchedDRHC` stacks their
parameter vectors, computes every linear term with one matrix product, and solves
all box-constrained QPs of an update with :class:`~flotilla.solvers.batched_box.BatchedBoxQP`.
It is the same algorithm as one :class:`~flotilla.control.drhc.controller.DRHCController` per
follower (same measurements, same messages, same compatibility constraint and
assumed-control tail), and the tests check that both give the same inputs.

The simulator drives it in arrays (:mod:`flotilla.control.blocks`), with the paper's
follower (one link: the predecessor) and with the string-stability terms
(:mod:`flotilla.control.drhc.terms`): a member then listens to several links (its
predecessor, its root leader's broadcast, its successors), each kept by the network as
its own link, and takes several measurements (to its predecessor, its root, its
successors, its own absolute state for a time headway). :meth:`BatchedDRHC.plan` (an
observation and an inbox, as for any controller) fills the same arrays from dicts.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from flotilla.control.base import (
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
)
from flotilla.control.blocks import BlockRequest, Index, MessageBlock
from flotilla.control.drhc.structure import DRHCSettings, DRHCStructure, build_structure
from flotilla.control.drhc.terms import successor_terms
from flotilla.control.mpc.state_limits import SLACK_WEIGHT, LimitedQP
from flotilla.formation.reference import OffsetSchedule
from flotilla.models.base import Array, LinearModel
from flotilla.solvers.base import SolveStatus
from flotilla.solvers.batched_box import BatchedBoxQP
from flotilla.solvers.batched_rows import BatchedRowQP, SharedRows

#: members per chunk of the diagnostics (a chunk's arrays stay in cache)
DIAG_CHUNK = 4096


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
    """The DRHC local problems of a group of followers, solved together (see :func:`make_batch`).

    The simulator drives it in arrays (a :class:`~flotilla.control.blocks.BlockController`).
    Its links, in the order of :meth:`block_links`: every member's predecessor; the root
    leader of every member whose root is not its predecessor (``topology =
    "predecessor-leader"``); then every member's ``k``-th successor, for each ``k``
    (``topology = "bidirectional"``). A member's own links are thus in the order its own
    :class:`~flotilla.control.drhc.controller.DRHCController` lists its neighbours.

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
        # per member: last plan's active sets (the warm start), its assumed input's start
        # time and its update counter, so that members can plan at different updates
        self._up = np.zeros((B, N * m), dtype=bool)
        self._lo = np.zeros((B, N * m), dtype=bool)
        self._warm_ok = np.zeros(B, dtype=bool)
        self._t0 = np.zeros(B)
        self._kr = np.zeros(B, dtype=np.int64)
        self._all = np.arange(B)
        self._phase_tables: dict[tuple[int, int], Array] = {}
        self._rel_keys = [(v, j) for v, j in followers]
        self._has_root = bool(self.roots)
        self._root_is_leader = np.array([r == j for r, j in zip(self.roots, self.leaders)], dtype=bool)
        self._root_far = np.flatnonzero(~self._root_is_leader) if self._has_root else np.zeros(0, dtype=np.intp)
        self._root_keys = [(self.vehicles[i], self.roots[i]) for i in self._root_far.tolist()]
        self._diag = _diagnostic_maps(st, N * m)
        # state limits (flotilla.control.mpc.state_limits): the same rows in every member's
        # problem, −G U + E σ ≥ S x − h with one slack per step (fixed at 0 unless the member's
        # measured state is outside the bound), solved together by the row batch
        self._limits = st.limits
        self._row_qp: BatchedRowQP | None = None
        self._alone: LimitedQP | None = None
        #: members' solves by kind (state limits): batched hard, soft, alone (the batch did not converge)
        self.limit_counts = {"hard": 0, "soft": 0, "alone": 0}
        if st.limits is not None:
            lim, nu = st.limits, N * m
            ns = lim.slacks
            P = np.zeros((nu + ns, nu + ns))
            P[:nu, :nu] = st.problem.H
            P[nu:, nu:] = SLACK_WEIGHT * np.eye(ns)
            self._row_qp = BatchedRowQP(P)  # members whose measured state is outside: with slacks
            self._shared = SharedRows(np.hstack([-lim.G, lim.slack_matrix()]))
            self._row_qp_hard = BatchedRowQP(st.problem.H)  # the others: the rows alone, hard
            self._shared_hard = SharedRows(-lim.G)
            assert settings.limits is not None
            self._alone = LimitedQP(st.problem.H, st.lb0, st.ub0, lim, "daqp", settings.limits.penalty)
            self._limit_penalty = settings.limits.penalty

    # -- the array interface (flotilla.control.blocks) -------------------------------------
    def block_request(self) -> BlockRequest:
        """What each member's own controller measures, in its order (see :meth:`measurements`)."""
        kind = "relative" if self.s.model == "relative" else "absolute_pair"
        extra: list[tuple[str, tuple[str | None, ...]]] = []
        if self._has_root:
            far = set(self._root_far.tolist())
            extra.append(("relative", tuple(r if i in far else None for i, r in enumerate(self.roots))))
        extra += [("relative", col) for col in self._succ_cols]
        if self.layout.headway:
            extra.append(("absolute", self.vehicles))
        if self._limits is not None:
            extra.append(("absolute", self.vehicles))  # the state limits' own state (the last columns)
        return BlockRequest(kind, self.vehicles, self.leaders, (self._N, self._m), tuple(extra))

    def block_links(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """Predecessor links, root links (roots that are not the predecessor), successor links."""
        far = self._root_far.tolist()
        receivers = [*self.vehicles, *(self.vehicles[i] for i in far)]
        senders = [*self.leaders, *(self.roots[i] for i in far)]
        for col in self._succ_cols:
            receivers += self.vehicles
            senders += col
        return tuple(receivers), tuple(senders)

    def plan_block(self, t: float, rows: Index, measured: Array, assumed: Array) -> Plan:
        """Plan for members ``rows`` from arrays (see :class:`~flotilla.control.blocks.BlockController`)."""
        t_start = time.perf_counter()
        lay, n, nz, nr = self.layout, self._n, self._nz, self._nr
        b, Nm = len(rows), self._N * self._m
        A = assumed.reshape(assumed.shape[0], Nm)
        own = None
        if self._limits is not None:
            own, measured = measured[:, -n:], measured[:, :-n]

        def fill(Q: Array, assumed_now: Array, sel: slice | Index) -> None:
            if not self.terms:
                Q[:, :nz] = measured
                Q[:, nz : nz + nr] = self._offsets(t)[sel]
                Q[:, nz + nr :] = A
                return
            pred = measured[:, :n]
            Q[:, lay.z0("predecessor")] = pred
            Q[:, lay.r("predecessor")] = self._offsets(t)[sel]
            Q[:, lay.w("predecessor")] = A[:b]
            col, off = n, b
            if self._has_root:
                rl = self._root_is_leader[sel]
                far = np.flatnonzero(~rl)
                zl, wl = lay.z0("leader"), lay.w("leader")
                Q[:, zl] = measured[:, col : col + n]
                Q[rl, zl] = pred[rl]
                Q[:, lay.r("leader")] = self._offsets(t, 1)[sel]
                Q[:, wl] = A[:b]
                Q[far, wl] = A[off : off + far.size]
                col, off = col + n, off + far.size
            for k, term in enumerate(self._succ_terms):
                Q[:, lay.z0(term)] = measured[:, col : col + n]
                Q[:, lay.r(term)] = -self._offsets(t, 2 + k)[sel]
                Q[:, lay.w(term)] = A[off : off + b]
                col, off = col + n, off + b
            if "move" in lay.terms:
                Q[:, lay.z0("move")] = 0.0
                Q[:, lay.w("move")] = assumed_now
            if lay.headway:
                Q[:, lay.own_state] = measured[:, col : col + n]
                col += n
            assert off == A.shape[0] and col == measured.shape[1], "block rows do not match the links"

        return self._plan_rows(t, rows, fill, t_start, own)

    # -- the dict interface (any Fleet) -----------------------------------------------------
    def measurements(self) -> tuple[MeasurementRequest, ...]:
        if self.s.model == "relative":
            out = [MeasurementRequest("relative", v, j) for v, j in self._rel_keys]
            out += [MeasurementRequest("relative", v, r) for v, r in self._root_keys]
            out += [MeasurementRequest("relative", v, c) for v, cs in zip(self.vehicles, self.successors) for c in cs]
            if self.layout.headway or self._limits is not None:
                out += [MeasurementRequest("absolute", v) for v in self.vehicles]
            return tuple(out)
        out = []
        for v, j in self._rel_keys:
            out += [MeasurementRequest("absolute", v), MeasurementRequest("absolute", j)]
        return tuple(out)

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        """Plan for every member from an observation and an inbox (the arrays filled from dicts)."""
        t_start = time.perf_counter()
        req = self.block_request()
        rel, ab = observation.relative, observation.absolute
        if req.kind == "relative":
            parts = [np.asarray([rel[key] for key in self._rel_keys])]
        else:
            parts = [np.asarray([ab[v] for v in self.vehicles]), np.asarray([ab[j] for j in self.leaders])]
        zero = np.zeros(self._n)
        for kind, targets in req.extra:
            if kind == "relative":
                parts.append(np.asarray([zero if c is None else rel[(v, c)] for v, c in zip(self.vehicles, targets)]))
            else:
                parts.append(np.asarray([zero if c is None else ab[c] for c in targets]))
        measured = np.hstack(parts)
        N, m = self._N, self._m
        _, senders = self.block_links()
        cache: dict[str, Array] = {}
        for j in dict.fromkeys(senders):
            cache[j] = inbox.assumed_controls(j, t, N, m)
        assumed = np.asarray([cache[j] for j in senders]).reshape(len(senders), N, m)
        plan = self.plan_block(t, self._all, measured, assumed)
        assert plan.block is not None
        msgs = plan.block.messages()  # one message object per vehicle
        spent = time.perf_counter() - t_start
        return replace(plan, messages=msgs, block=None, solve_time=spent)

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

    def _offsets(self, t: float, which: int = 0) -> Array:
        """Reference offsets at ``t`` of every member: 0 to its predecessor, 1 to its root,
        ``2 + k`` its ``k``-th successor's to it (one table per phase)."""
        sched = self.place_offsets if which == 1 else self.offsets
        assert sched is not None
        k = sched.phase_at(t)
        table = self._phase_tables.get((which, k))
        if table is None:
            names = self.vehicles if which < 2 else self._succ_cols[which - 2]
            table = np.array([sched.offsets[k][v] for v in names], float)
            self._phase_tables[(which, k)] = table
        return table

    def _plan_rows(
        self, t: float, rows: Index, fill: Callable[[Array, Array, slice | Index], None], t_start: float,
        own: Array | None = None,
    ) -> Plan:
        """Plan for members ``rows``; ``fill(Q, assumed_now, sel)`` writes their parameter rows."""
        tm = self.structure
        B, N, m = len(rows), self._N, self._m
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
                same = shift == s
                if s <= 0:
                    a[same] = old[same]
                elif s < N:
                    a[same, : N - s] = old[same, s:]
            self._assumed[sk] = a
            self._warm_ok[sk[shift > 0]] = False
            self._t0[sk] = t
        assumed_now = self._assumed[sel].reshape(B, N * m)
        Q = self._Q if whole else np.empty((B, self._Q.shape[1]))
        fill(Q, assumed_now, sel)
        f = Q @ tm.F.T
        lb0, ub0 = tm.lb0[None, :], tm.ub0[None, :]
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
        if self._limits is not None:
            assert own is not None
            # the guess: the shifted plan, at the bounds where the last plan's (shifted) were active
            guess = np.where(warm[:, None] & self._up[sel], ub, assumed_now)
            guess = np.where(warm[:, None] & self._lo[sel], lb, guess)
            sol = self._solve_limited(f, lb, ub, own, guess)
        elif warm.all():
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
            eN = U @ tm.EN_U.T + Q @ tm.EN_p.T
            pad = eN[:, tm.pad_rows] @ tm.terminal.K.T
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
        costs, stage, enorm = self._diagnostics(U, Q)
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

    def _solve_limited(self, f: Array, lb: Array, ub: Array, own: Array, guess: Array) -> Any:
        """Every member's problem with the state limits, in one row batch (see ``__init__``).

        Members whose measured state is outside the bound get their slacks; a member the batch
        did not converge on (e.g. no input keeps the bound within its compatibility box) is
        solved alone (:class:`~flotilla.control.mpc.state_limits.LimitedQP`: hard, else soft).
        """
        lim, alone = self._limits, self._alone
        assert lim is not None and self._row_qp is not None and alone is not None
        B, nu = f.shape
        outside = lim.outside_batch(own)
        low = -lim.upper_batch(own)
        start = np.minimum(np.maximum(guess, lb), ub)
        x = np.empty((B, nu))
        converged = np.ones(B, dtype=bool)
        iters = 0
        hard = np.flatnonzero(~outside)
        if hard.size:  # the rows alone (the common case: no slack variables at all)
            whole = hard.size == B
            pick = (lambda a: a) if whole else (lambda a: a[hard])
            got = self._row_qp_hard.solve(
                pick(f), pick(lb), pick(ub), self._shared_hard, pick(low), pick(start), rows_at_guess=True
            )
            x[hard] = got.x
            converged[hard] = got.converged
            iters = got.iterations
        soft = np.flatnonzero(outside)
        if soft.size:  # one slack per step, ρ σ + ½ w σ²
            ns = lim.slacks
            q = np.zeros((soft.size, nu + ns))
            q[:, :nu] = f[soft]
            q[:, nu:] = self._limit_penalty
            lbx = np.zeros((soft.size, nu + ns))
            ubx = np.full((soft.size, nu + ns), np.inf)
            lbx[:, :nu], ubx[:, :nu] = lb[soft], ub[soft]
            x0 = np.zeros((soft.size, nu + ns))
            x0[:, :nu] = start[soft]
            got = self._row_qp.solve(q, lbx, ubx, self._shared, low[soft], x0, rows_at_guess=True)
            x[soft] = got.x[:, :nu]
            converged[soft] = got.converged
            iters = max(iters, got.iterations)
        bad = np.flatnonzero(~converged)
        status = np.full(B, SolveStatus.OPTIMAL, dtype=object)
        for i in bad:
            s1 = alone.solve(f[i], lb[i], ub[i], own[i])
            status[i] = s1.status
            x[i] = s1.x if s1.status.ok else guess[i]
        self.limit_counts["alone"] += int(bad.size)
        self.limit_counts["soft"] += int((outside & converged).sum())
        self.limit_counts["hard"] += int((~outside & converged).sum())
        return _LimitedBatch(x, status, iters, sum(not status[i].ok for i in bad))

    def _diagnostics(self, U: Array, Q: Array) -> tuple[float, float, float]:
        """The group's total cost and first-interval cost, and its largest predicted error norm.

        Both sums come from one Gram matrix of ``z = (U, q)`` (see :func:`_diagnostic_maps`),
        accumulated over chunks of members that stay in cache (a product of 100,000 rows
        allocates and faults in more memory than it computes).
        """
        C, C0, W = self._diag
        nu = U.shape[1]
        ne = W.shape[1] // (self._N + 1)
        G = np.zeros(C.shape)
        e2 = 0.0
        Z = np.empty((min(U.shape[0], DIAG_CHUNK), C.shape[0]))
        for s in range(0, U.shape[0], DIAG_CHUNK):
            u = U[s : s + DIAG_CHUNK]
            z = Z[: u.shape[0]]
            z[:, :nu] = u
            z[:, nu:] = Q[s : s + DIAG_CHUNK]
            G += z.T @ z
            E = z @ W
            E *= E
            e2 = max(e2, float(E.reshape(-1, ne).sum(axis=1).max()))
        return float((C * G).sum()), float((C0 * G).sum()), float(np.sqrt(e2))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({len(self.vehicles)} followers, model={self.s.model!r})"



class _LimitedBatch:
    """A row batch's answer in the shape of :class:`~flotilla.solvers.batched_box.BatchSolution`."""

    def __init__(self, x: Array, status: np.ndarray, iterations: int, fallbacks: int) -> None:
        self.x = x
        self.status = status
        self.iterations = iterations
        self.fallbacks = fallbacks


def _diagnostic_maps(st: DRHCStructure, nu: int) -> tuple[Array, Array, Array]:
    """Cost, first-stage cost and error maps of ``z = (U, q)``.

    With ``p = T q``: a member's cost ``½ U'HU + f'U + p'Kp`` (``f = F q``) is ``z'Cz``,
    its first interval's cost is ``z'C₀z``, and its predicted errors are ``z W``. The
    group's totals are then ``Σ C ∘ (Z'Z)``: one Gram matrix of the stacked ``z`` instead
    of one quadratic form per member.
    """
    pr = st.problem
    nq = st.T.shape[1]
    M = np.zeros((nu + nq, nu + st.T.shape[0]))  # (U, q) -> (U, p)
    M[:nu, :nu] = np.eye(nu)
    M[nu:, nu:] = st.T.T
    C = np.zeros((nu + nq, nu + nq))
    C[:nu, :nu] = 0.5 * pr.H
    C[:nu, nu:] = 0.5 * st.F
    C[nu:, :nu] = 0.5 * st.F.T
    K = st.T.T @ pr.K @ st.T
    C[nu:, nu:] = 0.5 * (K + K.T)
    Ms = M[:, st.h0_idx]
    C0 = Ms @ st.h0 @ Ms.T
    C0 = 0.5 * (C0 + C0.T)
    W = M @ pr.E.T
    return C, C0, W


def make_batch(
    followers: Sequence[tuple[str, str]],
    base: LinearModel,
    settings: DRHCSettings,
    offsets: OffsetSchedule,
    threads: int = 2,
    **kwargs: Any,
) -> BatchedDRHC:
    """The batch of these followers (:class:`BatchedDRHC`, for every scheme)."""
    return BatchedDRHC(followers, base, settings, offsets, threads, **kwargs)


__all__ = ["BatchedDRHC", "batchable", "make_batch"]
