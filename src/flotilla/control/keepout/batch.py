"""The keep-out local problems of a fleet, solved in one batch.

Every vehicle of an :class:`~flotilla.control.drhc.fleet.AvoidingFleet` with keep-out rows
has the local problem of :func:`~flotilla.control.keepout.rows.solve_with_rows`::

    minimize    ½ UᵀHU + fᵀU + ρ Σ_g s_g + ½ w Σ_g s_g²
    subject to  lb ≤ U ≤ ub,  s ≥ 0,  A U + s_{g(r)} ≥ lower      (soft: exact ℓ1 slacks)

(hard: no slacks). The vehicles share ``H``; their rows and slack groups differ. Padded to
the batch's largest number of slack groups (a padding slack is fixed at 0) and rows (a
padding row has ``lower = −inf``), all of them become one
:class:`~flotilla.solvers.batched_rows.BatchedRowQP` solve, started from each vehicle's
assumed input (its shifted previous plan, with zero slacks). A problem the batch did not
converge on, a mixed-integer one (``exact``), or one whose Hessian differs from the
batch's, is solved alone by :func:`~flotilla.control.keepout.rows.solve_with_rows` (DAQP):
:class:`RowBatchSolver` counts these.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix

from flotilla.control.keepout.rows import SLACK_WEIGHT, RowRequest, RowSolution, solve_with_rows
from flotilla.models.base import Array
from flotilla.solvers.base import SolveStatus
from flotilla.solvers.batched_box import BatchedBoxQP
from flotilla.solvers.batched_rows import BatchedRowQP, BatchRowSolution, StackedRows

#: rows per block of the margins (:meth:`PositionRows.margins_of`)
BLOCK = 32768


class RowBatchSolver:
    """Solve many :data:`~flotilla.control.keepout.rows.RowRequest` together (see the module).

    Parameters
    ----------
    max_iter : int
        Active-set iterations of the batch before a problem is solved alone.
    tol : float
        Primal and dual tolerance of the batch.
    """

    def __init__(self, max_iter: int = 20, tol: float = 1e-9) -> None:
        self.max_iter = max_iter
        self.tol = tol
        self._qps: dict[tuple[int, int], tuple[Array, BatchedRowQP]] = {}
        self._boxes: dict[int, tuple[Array, BatchedBoxQP]] = {}
        #: hard rows (``corridor``) by constraint generation: first the rows within
        #: this of their bound at the guess (in the rows' units: m for keep-out), then any
        #: violated row, at most ``lazy_rounds`` solves
        self.lazy_margin = 0.05
        self.lazy_rounds = 8
        #: who solves the problems by constraint generation (``corridor``): each by DAQP ("daqp", the
        #: faster for their many rows: docs/avoidance.md) or the batch ("batched")
        self.hard = "daqp"
        self.daqp_tol = 1e-9
        #: problems solved in the batch, alone because the batch did not converge, alone by kind
        self.counts = {"batched": 0, "unconverged": 0, "alone": 0, "iterations": 0}
        self._scratch = np.empty(0)

    def _buffer(self, n: int) -> Array:
        """A scratch array of at least ``n`` floats, kept between calls (grown when short)."""
        if self._scratch.shape[0] < n:
            self._scratch = np.empty(int(1.25 * n) + 1024)
        return self._scratch

    def _box(self, H: Array) -> BatchedBoxQP:
        got = self._boxes.get(id(H))
        if got is not None and got[0] is H:
            return got[1]
        box = BatchedBoxQP(H, threads=1)
        self._boxes[id(H)] = (H, box)
        return box

    def _qp(self, H: Array, slacks: int) -> BatchedRowQP:
        key = (id(H), slacks)
        got = self._qps.get(key)
        if got is not None and got[0] is H:
            return got[1]
        nu = H.shape[0]
        P = np.zeros((nu + slacks, nu + slacks))
        P[:nu, :nu] = H
        P[nu:, nu:] = SLACK_WEIGHT * np.eye(slacks)
        qp = BatchedRowQP(P, self.max_iter, self.tol)
        self._qps[key] = (H, qp)
        return qp

    def solve(self, requests: Sequence[RowRequest], guesses: Sequence[Array]) -> list[RowSolution]:
        """Solutions in the order of ``requests``; ``guesses[i]`` is a point near problem ``i``'s ``U``."""
        out: list[RowSolution | None] = [None] * len(requests)
        batch: list[int] = []
        H0 = requests[0][0] if requests else None
        for i, (H, _, _, _, rows, s, _) in enumerate(requests):
            if s.mode in ("soft", "hard", "corridor") and not rows.binary and H is H0 and rows.count and not rows.limit_soft:
                batch.append(i)
            else:
                out[i] = solve_with_rows(*requests[i])
                self.counts["alone"] += 1
        if batch:
            self._solve_batch(requests, guesses, batch, out)
        assert all(o is not None for o in out)
        return out  # type: ignore[return-value]

    def _solve_batch(
        self, requests: Sequence[RowRequest], guesses: Sequence[Array], batch: list[int],
        out: list[RowSolution | None],
    ) -> None:
        # one batch per mode (hard problems and corridors have no slacks)
        for mode in ("soft", "hard", "corridor"):
            idx = [i for i in batch if requests[i][5].mode == mode]
            if idx:
                self._solve_mode(requests, guesses, idx, out, mode == "soft", mode == "corridor")

    def _solve_mode(
        self, requests: Sequence[RowRequest], guesses: Sequence[Array], idx: list[int],
        out: list[RowSolution | None], soft: bool, generate: bool = False,
    ) -> None:
        H = requests[idx[0]][0]
        rows = [requests[i][4] for i in idx]
        counts = np.array([r.count for r in rows], dtype=np.intp)
        groups = [
            np.concatenate([
                r.groups if r.groups is not None and r.groups.shape[0] == r.keepout else np.arange(r.keepout),
                np.full(r.limits, -1),  # hard state limits (flotilla.control.mpc.state_limits)
            ])
            for r in rows
        ]
        flat = FlatRows(
            np.vstack([r.A for r in rows]),
            np.concatenate([r.lower for r in rows]),
            np.repeat(np.arange(len(idx)), counts),
            np.concatenate(groups).astype(np.intp),
            counts,
        )
        got = self.solve_flat(
            H,
            np.asarray([requests[i][1] for i in idx]),
            np.asarray([requests[i][2] for i in idx]),
            np.asarray([requests[i][3] for i in idx]),
            flat,
            np.asarray([guesses[i] for i in idx]),
            soft,
            np.array([requests[i][5].penalty for i in idx]),
            generate,
        )
        for b, i in enumerate(idx):
            if not got.converged[b]:
                out[i] = solve_with_rows(*requests[i])
                self.counts["unconverged"] += 1
                continue
            out[i] = RowSolution(got.x[b].copy(), SolveStatus.OPTIMAL, float(got.cost[b]), got.iterations, float(got.slack[b]))
            self.counts["batched"] += 1

    def _solve_lazy(
        self, H: Array, q: Array, lb: Array, ub: Array, rows: FlatRows | PositionRows | LimitedPositionRows, x0: Array
    ) -> tuple[Array, NDArray[np.bool_], int]:
        """Hard rows by constraint generation: the batch sees only the rows that can bind.

        The first solve takes the rows within :attr:`lazy_margin` of their bound at the guess
        (the shifted plans: most of a corridor's rows are far from binding); then every row is
        checked at the solutions, and the problems whose solution violates one solve again
        with those rows added, from their solution. A solution of the rows it saw that
        satisfies all of them is the optimum with all (the KKT conditions hold with zero
        multipliers on the rest): the same optimum as one solve with every row.
        """
        B = q.shape[0]
        qp = self._qp(H, 0)
        own = rows.owner
        margin = rows.margins(x0)
        keep = margin <= self.lazy_margin
        x = x0.copy()
        conv = np.zeros(B, dtype=bool)
        todo = np.arange(B, dtype=np.intp)
        iters = 0
        for _ in range(self.lazy_rounds):
            C, low = _pack(rows, keep, todo, B)
            # from the guess (it satisfies every row), its binding rows in the first working set
            sol = qp.solve(q[todo], lb[todo], ub[todo], C, low, x0[todo], rows_at_guess=True)
            iters += sol.iterations
            x[todo] = sol.x
            conv[todo] = sol.converged
            r = rows.margins(x)
            bad = (r < -self.tol) & ~keep & conv[own]
            if not bad.any():
                return x, conv, iters
            todo = np.unique(own[bad])
            # the violated rows, and of those problems every row near binding at the new point
            again = np.zeros(B, dtype=bool)
            again[todo] = True
            keep |= bad | (again[own] & (r <= self.lazy_margin))
            conv[todo] = False
        return x, conv, iters

    def _solve_daqp(
        self, H: Array, q: Array, lb: Array, ub: Array, rows: FlatRows | PositionRows | LimitedPositionRows, x0: Array
    ) -> tuple[Array, NDArray[np.bool_], int]:
        """Hard rows by constraint generation (as :meth:`_solve_lazy`), each problem by DAQP.

        The rows' margins are checked for all problems at once; each problem's QP with the rows
        it needs goes to DAQP (``primal_tol`` 1e-9), a few microseconds of set-up each.
        """
        import daqp

        B, nu = q.shape
        own = rows.owner
        # the margins of every row, into one buffer kept from call to call (each use done before the next)
        buf = self._buffer(own.shape[0])
        margin = rows.margins(x0, out=buf)
        keep = margin <= self.lazy_margin
        x = x0.copy()
        conv = np.zeros(B, dtype=bool)
        # round 0: without rows, all at once (the box QP batch); a problem whose box optimum
        # satisfies its rows is solved (the rows' multipliers are zero)
        box = self._box(H)
        lo, up = np.ascontiguousarray(lb), np.ascontiguousarray(ub)
        warm_up, warm_lo = BatchedBoxQP.active_sets(np.clip(x0, lo, up), lo, up)
        got = box.solve(np.ascontiguousarray(q), lo, up, warm_up, warm_lo)
        ok_box = np.array([st.ok for st in got.status], dtype=bool)
        r = rows.margins(got.x, out=buf)
        viol = r < -self.tol
        hit = np.zeros(B, dtype=bool)
        hit[own[viol]] = True
        done = ok_box & ~hit
        x[done] = got.x[done]
        conv[done] = True
        keep |= viol
        todo = np.flatnonzero(~done).astype(np.intp)
        iters = got.iterations
        Hc = np.ascontiguousarray(H)
        bu0 = np.minimum(ub, 1e30)
        bl0 = np.maximum(lb, -1e30)
        sense = np.zeros(nu + (int(rows.counts.max()) if B else 0), dtype=np.intc)
        tol = self.daqp_tol
        for _ in range(self.lazy_rounds):
            if todo.size == 0:
                return x, conv, iters
            mine = np.zeros(B, dtype=bool)
            mine[todo] = True
            sub = np.flatnonzero(mine[own])  # the rows of these problems (only theirs can change)
            kidx = sub[keep[sub]]
            kidx = kidx[np.argsort(own[kidx], kind="stable")]  # problem by problem (rows need not be)
            A_all, low_all = rows.take(kidx)  # the rows these problems see, mapped onto the inputs
            # each problem's bounds as DAQP takes them, (its simple bounds, its rows), one after the other
            at = np.searchsorted(own[kidx], todo)
            m = np.searchsorted(own[kidx], todo, side="right") - at
            start = np.arange(todo.shape[0]) * nu + at
            upper = np.full(todo.shape[0] * nu + kidx.shape[0], 1e30)
            lower = np.empty(upper.shape[0])
            simple = (start[:, None] + np.arange(nu)[None, :]).reshape(-1)
            upper[simple] = bu0[todo].reshape(-1)
            lower[simple] = bl0[todo].reshape(-1)
            lower[np.repeat(start + nu - at, m) + np.arange(kidx.shape[0])] = low_all
            for b, a, mb, c in zip(todo.tolist(), at.tolist(), m.tolist(), start.tolist(), strict=True):
                e = c + nu + mb
                xb, _, flag, info = daqp.solve(
                    Hc, q[b], A_all[a : a + mb], upper[c:e], lower[c:e], sense[: nu + mb], primal_tol=tol,
                )
                ok = flag in (1, 2)
                conv[b] = ok
                if ok:
                    x[b] = xb
                iters = max(iters, int(info.get("iterations", 0)))
            r = rows.margins_of(x, sub, out=buf)
            bad = (r < -self.tol - tol) & ~keep[sub] & conv[own[sub]]
            if not bad.any():
                return x, conv, iters
            todo = np.unique(own[sub[bad]])
            again = np.zeros(B, dtype=bool)
            again[todo] = True
            keep[sub[bad | (again[own[sub]] & (r <= self.lazy_margin))]] = True
            conv[todo] = False
        return x, conv, iters

    def solve_flat(
        self, H: Array, f: Array, lb: Array, ub: Array, rows: FlatRows | PositionRows | LimitedPositionRows, guesses: Array, soft: bool,
        penalty: Array | float, generate: bool = False,
    ) -> FlatSolution:
        """Solve ``B`` problems with the Hessian ``H`` whose rows come as one :class:`FlatRows`.

        Parameters
        ----------
        H : ndarray, shape (n_u, n_u)
        f, lb, ub, guesses : ndarray, shape (B, n_u)
        rows : FlatRows
            Every problem's rows (each problem at least one).
        soft : bool
            Exact ℓ1 slacks, one per row group (else hard rows); a row of group ``−1`` is
            hard either way (a state limit: its slack is a column fixed at 0).
        penalty : float or ndarray, shape (B,)
            ρ of each problem's slacks.
        generate : bool
            Hard rows by constraint generation (:meth:`_solve_daqp` or :meth:`_solve_lazy`, as
            :attr:`hard` says; corridors: most of their rows are far from binding), else all
            rows in one batch.

        Returns
        -------
        FlatSolution
            Problems not converged are the caller's to solve alone (their ``x`` is the last
            iterate); this does not count them.
        """
        nu = H.shape[0]
        B = f.shape[0]
        own, cnt = rows.owner, rows.counts
        ng = np.zeros(B, dtype=np.intp)
        G = 0
        if soft:  # the slack groups (hard rows and corridors have none)
            grp = rows.groups
            if own.size:
                np.maximum.at(ng, own, grp + 1)
            G = int(ng.max()) if B else 0
            hard = grp < 0
            if hard.any():
                grp = np.where(hard, G, grp)  # one more column, beyond every problem's groups: fixed at 0
                G += 1
        R = int(cnt.max()) if B else 0
        n = nu + G
        q = np.zeros((B, n))
        q[:, :nu] = f
        lbx = np.zeros((B, n))
        ubx = np.zeros((B, n))
        lbx[:, :nu], ubx[:, :nu] = lb, ub
        x0 = np.zeros((B, n))
        x0[:, :nu] = np.minimum(np.maximum(guesses, lb), ub)
        if soft:
            q[:, nu:] = np.asarray(penalty, float).reshape(-1, 1) if np.ndim(penalty) else penalty
            ubx[:, nu:] = np.where(np.arange(G)[None, :] < ng[:, None], np.inf, 0.0)
        if generate and not soft and own.size:
            lazy = self._solve_daqp if self.hard == "daqp" else self._solve_lazy
            xs, conv, its = lazy(H, q, lbx, ubx, rows, x0)
            sol = BatchRowSolution(xs, np.zeros((B, 0)), conv, its, 0.0)
        else:
            start = np.concatenate([[0], np.cumsum(cnt)[:-1]]) if B else np.zeros(0, dtype=np.intp)
            pos = np.arange(own.shape[0]) - start[own]
            low = np.full((B, R), -np.inf)
            low[own, pos] = rows.lower
            C = StackedRows(rows.A, own, pos, nu + grp if soft else None, B, R)
            sol = self._qp(H, G).solve(q, lbx, ubx, C, low, x0)
        self.counts["iterations"] += sol.iterations
        x = sol.x[:, :nu]
        cost = 0.5 * np.einsum("bi,ij,bj->b", x, H, x) + (f * x).sum(axis=1)
        slack = np.where(np.arange(G)[None, :] < ng[:, None], sol.x[:, nu:], 0.0).sum(axis=1) if soft else np.zeros(B)
        return FlatSolution(x, sol.converged, cost, slack, sol.iterations)


def _pack(rows: FlatRows | PositionRows | LimitedPositionRows, keep: NDArray[np.bool_], problems: NDArray[np.intp], B: int) -> tuple[StackedRows, Array]:
    """The rows ``keep`` of the problems ``problems`` (of ``B``), as a batch of ``len(problems)``."""
    back = np.full(B, -1, dtype=np.intp)
    back[problems] = np.arange(problems.shape[0])
    sel = np.flatnonzero(keep & (back[rows.owner] >= 0))
    sel = sel[np.argsort(back[rows.owner[sel]], kind="stable")]  # problem by problem
    own = back[rows.owner[sel]]
    cnt = np.bincount(own, minlength=problems.shape[0])
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]]) if problems.size else np.zeros(0, dtype=np.intp)
    pos = np.arange(own.shape[0]) - start[own]
    R = max(int(cnt.max()) if problems.size else 0, 1)  # one padding row at least (never active)
    A, lower = rows.take(sel)
    low = np.full((problems.shape[0], R), -np.inf)
    low[own, pos] = lower
    return StackedRows(A, own, pos, None, problems.shape[0], R), low


@dataclass(frozen=True)
class FlatRows:
    """The rows of many local problems, stacked.

    Attributes
    ----------
    A : ndarray, shape (R, n_u)
    lower : ndarray, shape (R,)
        ``A U ≥ lower``.
    owner : ndarray of int, shape (R,)
        The problem of each row (non-decreasing: each problem's rows together, in order).
    groups : ndarray of int, shape (R,)
        Slack group of each row within its problem.
    counts : ndarray of int, shape (B,)
        Rows per problem.
    """

    A: Array
    lower: Array
    owner: NDArray[np.intp]
    groups: NDArray[np.intp]
    counts: NDArray[np.intp]

    def margins(self, x: Array, out: Array | None = None) -> Array:
        """``A U − lower`` of every row at the problems' points ``x`` (B, n_u) (``out``: unused here)."""
        got: Array = np.einsum("ij,ij->i", self.A, x[self.owner]) - self.lower
        return got

    def margins_of(self, x: Array, rows: NDArray[np.intp], out: Array | None = None) -> Array:
        """:meth:`margins` of the rows ``rows`` only (the same arithmetic per row)."""
        got: Array = np.einsum("ij,ij->i", self.A[rows], x[self.owner[rows]]) - self.lower[rows]
        return got

    def take(self, rows: NDArray[np.intp]) -> tuple[Array, Array]:
        """``A`` and ``lower`` of the rows ``rows``."""
        return self.A[rows], self.lower[rows]

    def problems(self, back: NDArray[np.intp], counts: NDArray[np.intp], keep: NDArray[np.bool_] | None) -> FlatRows:
        """The rows of some problems, renumbered by ``back`` (old index to new), their ``counts``;
        ``keep``: the rows of those problems (None: every row)."""
        if keep is None:
            return FlatRows(self.A, self.lower, back[self.owner], self.groups, counts)
        return FlatRows(self.A[keep], self.lower[keep], back[self.owner[keep]], self.groups[keep], counts)


@dataclass(frozen=True)
class PositionRows:
    """Rows ``nᵀ p_k ≥ b`` on positions ``p_k = PU[k] U + C[owner, k]``, mapped onto the inputs on demand.

    A fleet's corridors have a few hundred rows per vehicle of which a few bind: the batch's
    constraint generation checks them all in position space (a dot product over ``d`` per row)
    and maps onto the inputs only those it passes to a solver. The interface of
    :class:`FlatRows` (``A`` materializes every row).

    Attributes
    ----------
    normals : ndarray, shape (R, d)
    b : ndarray, shape (R,)
    steps : ndarray of int, shape (R,)
        The sample of each row (an index into ``PU``).
    owner, groups, counts
        As :class:`FlatRows`, but a problem's rows need not be together: each problem's rows are
        its rows in index order (the solvers here gather them; a fleet's corridors put every
        problem's stop-input rows after all the others, without copying those).
    PU : ndarray, shape (K, d, n_u)
        Shared by every problem.
    C : ndarray, shape (B, K, d)
        Each problem's positions with zero input.
    """

    normals: Array
    b: Array
    steps: NDArray[np.intp]
    owner: NDArray[np.intp]
    groups: NDArray[np.intp]
    counts: NDArray[np.intp]
    PU: Array
    C: Array

    @property
    def A(self) -> Array:
        return self.take(np.arange(self.b.shape[0]))[0]

    @property
    def lower(self) -> Array:
        return self.take(np.arange(self.b.shape[0]))[1]

    def margins(self, x: Array, out: Array | None = None) -> Array:
        """``nᵀ p_k − b`` of every row at the problems' inputs ``x`` (B, n_u) (into ``out``'s start if given)."""
        return self.margins_of(x, None, out=out)

    def positions(self, x: Array) -> Array:
        """Every problem's positions ``p_k = PU[k] U + C[b, k]`` at the inputs ``x``, by component: (d, B K)."""
        P = np.einsum("kdu,bu->bkd", self.PU, x) + self.C
        return np.ascontiguousarray(P.reshape(-1, P.shape[2]).T)

    def margins_of(
        self, x: Array, rows: NDArray[np.intp] | None, P: Array | None = None, out: Array | None = None
    ) -> Array:
        """:meth:`margins` of the rows ``rows`` (None: all), ``P`` the :meth:`positions` at ``x`` if known.

        The same arithmetic per row as one product ``nᵀ p_k`` over the components, whatever rows
        are asked for (so the same bits). ``out``: written into its start and that part returned
        (a buffer the caller keeps: a fresh array of a fleet's rows is page-faulted in every time).
        """
        if P is None:
            P = self.positions(x)
        total = self.b.shape[0] if rows is None else rows.shape[0]
        out = np.empty(total) if out is None else out[:total]
        tmp = np.empty(min(total, BLOCK))
        d = P.shape[0]
        for a in range(0, total, BLOCK):  # in blocks: the temporaries stay small (no page faults)
            e = min(a + BLOCK, total)
            sl = slice(a, e) if rows is None else rows[a:e]
            at = self._at[sl]
            nT = self._normals_T[:, sl]
            o, tm = out[a:e], tmp[: e - a]
            np.multiply(nT[0], P[0].take(at), out=o)
            for i in range(1, d):
                np.multiply(nT[i], P[i].take(at), out=tm)
                o += tm
            o -= self.b[sl]
        return out

    @cached_property
    def _at(self) -> NDArray[np.intp]:
        """Each row's place among the problems' positions (row-major ``(owner, step)``)."""
        return self.owner * self.PU.shape[0] + self.steps

    @cached_property
    def _normals_T(self) -> Array:
        return np.ascontiguousarray(self.normals.T)

    def take(self, rows: NDArray[np.intp]) -> tuple[Array, Array]:
        """``A`` and ``lower`` of the rows ``rows`` (as :func:`~flotilla.control.keepout.rows.rows_on_inputs`).

        ``A = W PU`` with ``W`` the sparse ``(rows, K d)`` matrix of each row's normal at its
        sample's columns: per row ``Σ_c n_c PU[k, c]`` summed from zero, component by component,
        as ``einsum("rd,rdu->ru", n, PU[k])`` sums (the same bits; no ``(rows, d, n_u)`` gather).
        """
        n = self.normals.take(rows, axis=0)
        k = self.steps.take(rows)
        r, d = n.shape
        K = self.PU.shape[0]
        W = csr_matrix(
            (n.reshape(-1), (k[:, None] * d + np.arange(d)[None, :]).reshape(-1), np.arange(0, r * d + 1, d)),
            shape=(r, K * d),
        )
        A = np.asarray(W @ self.PU.reshape(K * d, -1))
        Cf = self.C.reshape(-1, self.C.shape[2])
        return A, self.b.take(rows) - _dot(n, Cf.take(self._at.take(rows), axis=0))

    def on_inputs(self) -> FlatRows:
        """Every row mapped onto the inputs."""
        A, lower = self.take(np.arange(self.b.shape[0]))
        return FlatRows(A, lower, self.owner, self.groups, self.counts)

    def problems(
        self, back: NDArray[np.intp], counts: NDArray[np.intp], keep: NDArray[np.bool_] | None
    ) -> PositionRows:
        """As :meth:`FlatRows.problems` (``C`` of the problems kept)."""
        if keep is None and _same_problems(back, counts, self.counts):
            return self
        sel = np.flatnonzero(back >= 0)
        C = self.C[sel[np.argsort(back[sel])]]
        if keep is None:
            return PositionRows(self.normals, self.b, self.steps, back[self.owner], self.groups, counts, self.PU, C)
        return PositionRows(
            self.normals[keep], self.b[keep], self.steps[keep], back[self.owner[keep]], self.groups[keep], counts,
            self.PU, C,
        )


@dataclass(frozen=True)
class LimitedPositionRows:
    """:class:`PositionRows` and the state limits of the same problems, ``−G U ≥ −upper_b``, on the inputs.

    The limit rows are the same ``G`` for every problem (:mod:`flotilla.control.mpc.state_limits`),
    so their margins are one matrix product and a row is mapped only when a solver needs it, as
    the position rows are. Rows are numbered: the position rows, then the limit rows ``(owner,
    row)`` listed in ``limit_owner``, ``limit_row`` (the rows are not sorted by problem: the
    solvers here group them). Interface of :class:`FlatRows`.
    """

    position: PositionRows
    G: Array
    upper: Array
    limit_owner: NDArray[np.intp]
    limit_row: NDArray[np.intp]

    @cached_property
    def owner(self) -> NDArray[np.intp]:
        return np.concatenate([self.position.owner, self.limit_owner])

    @cached_property
    def groups(self) -> NDArray[np.intp]:
        return np.concatenate([self.position.groups, np.full(self.limit_owner.shape[0], -1, dtype=np.intp)])

    @cached_property
    def counts(self) -> NDArray[np.intp]:
        B = self.position.counts.shape[0]
        return self.position.counts + np.bincount(self.limit_owner, minlength=B).astype(np.intp)

    @property
    def A(self) -> Array:
        return self.take(np.arange(self.owner.shape[0]))[0]

    @property
    def lower(self) -> Array:
        return self.take(np.arange(self.owner.shape[0]))[1]

    def margins(self, x: Array, out: Array | None = None) -> Array:
        """``A U − lower`` of every row at the problems' inputs ``x`` (B, n_u) (``out``: as :meth:`PositionRows.margins_of`)."""
        R = self.position.b.shape[0]
        total = R + self.limit_owner.shape[0]
        out = np.empty(total) if out is None else out[:total]
        self.position.margins(x, out=out[:R])
        out[R:] = (self.upper - x @ self.G.T).reshape(-1).take(self._at)
        return out

    def margins_of(self, x: Array, rows: NDArray[np.intp], out: Array | None = None) -> Array:
        """:meth:`margins` of the rows ``rows`` (increasing) only, the same arithmetic per row."""
        R = self.position.b.shape[0]
        cut = int(np.searchsorted(rows, R))
        out = np.empty(rows.shape[0]) if out is None else out[: rows.shape[0]]
        self.position.margins_of(x, rows[:cut], out=out[:cut])
        out[cut:] = (self.upper - x @ self.G.T).reshape(-1).take(self._at[rows[cut:] - R])
        return out

    @cached_property
    def _at(self) -> NDArray[np.intp]:
        """Each limit row's place in the ``(B, rows of G)`` matrix of the bounds."""
        return self.limit_owner * self.G.shape[0] + self.limit_row

    def take(self, rows: NDArray[np.intp]) -> tuple[Array, Array]:
        """``A`` and ``lower`` of the rows ``rows``."""
        R = self.position.b.shape[0]
        rows = np.asarray(rows, dtype=np.intp)
        lim = rows >= R
        pos = np.flatnonzero(~lim)
        li = np.flatnonzero(lim)
        A = np.empty((rows.shape[0], self.G.shape[1]))
        lower = np.empty(rows.shape[0])
        if pos.size:
            A[pos], lower[pos] = self.position.take(rows.take(pos))
        if li.size:
            r = rows.take(li) - R
            A[li] = -self._G_rows.take(self.limit_row.take(r), axis=0)
            lower[li] = -self.upper.reshape(-1).take(self._at.take(r))
        return A, lower

    @cached_property
    def _G_rows(self) -> Array:
        return np.ascontiguousarray(self.G)

    def problems(
        self, back: NDArray[np.intp], counts: NDArray[np.intp], keep: NDArray[np.bool_] | None
    ) -> LimitedPositionRows:
        """As :meth:`FlatRows.problems` (``keep`` over every row, position rows first)."""
        if keep is None and _same_problems(back, counts, self.counts):
            return self
        R = self.position.b.shape[0]
        kp = None if keep is None else keep[:R]
        kl = np.ones(self.limit_owner.shape[0], dtype=bool) if keep is None else keep[R:]
        lim_counts = np.bincount(back[self.limit_owner[kl]], minlength=counts.shape[0]).astype(np.intp)
        pos = self.position.problems(back, counts - lim_counts, kp)
        sel = np.flatnonzero(back >= 0)
        upper = self.upper[sel[np.argsort(back[sel])]]
        return LimitedPositionRows(pos, self.G, upper, back[self.limit_owner[kl]], self.limit_row[kl])

    def of_problem(self, i: int) -> tuple[NDArray[np.intp], int, NDArray[np.intp]]:
        """Problem ``i``'s rows (its position rows, then its limit rows), how many are limits, and which."""
        R = self.position.b.shape[0]
        mine = np.flatnonzero(self.limit_owner == i)
        return np.concatenate([np.flatnonzero(self.position.owner == i), R + mine]), int(mine.shape[0]), self.limit_row[mine]


def _same_problems(back: NDArray[np.intp], counts: NDArray[np.intp], have: NDArray[np.intp]) -> bool:
    """Whether ``problems(back, counts, None)`` renumbers nothing (every problem kept, in its place)."""
    return (
        back.shape[0] == have.shape[0] == counts.shape[0]
        and bool((back == np.arange(back.shape[0])).all())
        and bool((counts == have).all())
    )


def _dot(a: Array, b: Array) -> Array:
    out = a[..., 0] * b[..., 0]
    for i in range(1, a.shape[-1]):
        out = out + a[..., i] * b[..., i]
    return out


@dataclass(frozen=True)
class FlatSolution:
    """What :meth:`RowBatchSolver.solve_flat` found.

    Attributes
    ----------
    x : ndarray, shape (B, n_u)
    converged : ndarray of bool, shape (B,)
    cost : ndarray, shape (B,)
        ``½ UᵀHU + fᵀU`` (without the slacks' penalty).
    slack : ndarray, shape (B,)
        Σ s of each problem, m.
    iterations : int
        The batch's active-set iterations.
    """

    x: Array
    converged: NDArray[np.bool_]
    cost: Array
    slack: Array
    iterations: int


__all__ = ["FlatRows", "FlatSolution", "LimitedPositionRows", "PositionRows", "RowBatchSolver"]
