"""Many small QPs with one Hessian, box bounds and a few general rows each, solved together.

``minimize ½ xᵀ P x + q_bᵀ x  subject to  lb_b ≤ x ≤ ub_b,  C_b x ≥ l_b``  for b = 1..B.

The primal-dual active-set method of :mod:`flotilla.solvers.batched_box` (Hintermüller,
Ito & Kunisch 2002; a semismooth Newton method on the complementarity conditions),
extended to general rows: each iteration fixes the variables it predicts at a bound,
imposes the rows it predicts active as equalities, and solves every problem's KKT system

    [ P_ff  C_Wfᵀ ] [ x_f ]   [ −q_f − P_fF x_F ]
    [ C_Wf   0    ] [ −λ  ] = [ l_W − C_WF x_F  ]

for every problem at once (the working sets differ between problems: the rows are
gathered into a padded block; padding rows read ``−λ = 0``). Problems with the same free
variables share ``P_ff⁻¹`` (computed once and kept), so each needs only the Schur complement
of its working rows, ``C_Wf P_ff⁻¹ C_Wfᵀ`` (a few rows; none when no row is active: then the
step is one matrix product); with too many distinct free sets the whole KKT systems go to
one batched LAPACK call. The rows come dense, ``(B, R, n)``, or stacked without padding
(:class:`StackedRows`: a fleet's problems, whose row counts differ and whose slack columns
are mostly zero). Then

- a free variable outside a bound, or an inactive row violated by more than ``tol``,
  enters the working set;
- a fixed variable or an active row whose multiplier is below ``−tol`` leaves it.

A problem whose working set no longer changes satisfies the KKT conditions to ``tol``
(primal feasibility, dual feasibility, complementarity and stationarity, the latter up to
the linear solve), which for a positive definite ``P`` characterizes *the* optimum, the one
an active-set solver such as DAQP returns. Only the problems still changing are iterated
again. Starting from a good guess (the shifted previous plan of a receding-horizon
controller) most problems converge in one to three iterations. Problems not converged after
``max_iter`` iterations (the method is locally, not globally, convergent; it can cycle on
degenerate problems), or whose KKT system is singular, are reported: the caller solves
them one by one (:attr:`BatchRowSolution.converged`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flotilla.solvers.base import Array

Bool = NDArray[np.bool_]


@dataclass(frozen=True)
class BatchRowSolution:
    """Solutions of a batch of QPs with rows.

    Parameters
    ----------
    x : ndarray, shape (B, n)
    multipliers : ndarray, shape (B, R)
        λ ≥ 0 of the rows (0 for inactive rows).
    converged : ndarray of bool, shape (B,)
        False: not converged after ``max_iter`` iterations or a singular KKT system; ``x``
        is then the last iterate and must be re-solved by another method.
    iterations : int
        Largest number of iterations any problem needed.
    time : float
        Wall time, s.
    """

    x: Array
    multipliers: Array
    converged: Bool
    iterations: int
    time: float


@dataclass(frozen=True)
class StackedRows:
    """The general rows of a batch without padding: ``A_j u + s_{slack_j} ≥ lower`` per row ``j``.

    The rows of problem ``b`` are those with ``owner == b``, at places ``place`` of its row
    list (``lower`` of :meth:`BatchedRowQP.solve` is laid out by these places). Each row
    reads the first ``A.shape[1]`` variables and, optionally, one more with coefficient 1
    (an ℓ1 slack). Far less memory than the dense ``(B, R, n)`` block when the problems'
    row counts differ and most of ``n`` are slacks.

    Parameters
    ----------
    A : ndarray, shape (J, n_a)
    owner : ndarray of int, shape (J,)
        Non-decreasing.
    place : ndarray of int, shape (J,)
        ``0 .. count − 1`` within each problem, increasing.
    slack : ndarray of int, shape (J,), optional
        The variable with coefficient 1 in each row (None: none).
    B, R : int
        Problems, and the largest row count.
    """

    A: Array
    owner: NDArray[np.intp]
    place: NDArray[np.intp]
    slack: NDArray[np.intp] | None
    B: int
    R: int

    def __post_init__(self) -> None:
        index = np.full((self.B, self.R), -1, dtype=np.intp)
        index[self.owner, self.place] = np.arange(self.owner.shape[0])
        object.__setattr__(self, "_index", index)

    def residual(self, work: NDArray[np.intp] | None, x: Array) -> Array:
        """``C x`` of the problems ``work`` (None: all), shape (len(work), R); 0 on padding."""
        index: NDArray[np.intp] = self._index  # type: ignore[attr-defined]
        idx = index if work is None else index[work]
        valid = idx >= 0
        b = np.nonzero(valid)[0]  # row-major: with work None, the stacked rows in order
        na = self.A.shape[1]
        if work is None:
            val = np.einsum("ij,ij->i", self.A, x[b, :na])
            j = None
        else:
            j = idx[valid]
            val = np.einsum("ij,ij->i", self.A[j], x[b, :na])
        if self.slack is not None:
            val = val + x[b, self.slack if j is None else self.slack[j]]
        out = np.zeros(idx.shape)
        out[valid] = val
        return out

    def active(self, work: NDArray[np.intp] | None, order: NDArray[np.intp], mask: Bool, n: int) -> Array:
        """The rows ``order`` (masked by ``mask``) of the problems ``work``, dense: shape (len(work), k, n)."""
        index: NDArray[np.intp] = self._index  # type: ignore[attr-defined]
        idx = index if work is None else index[work]
        j = np.take_along_axis(idx, order, axis=1)
        m = mask & (j >= 0)
        out = np.zeros((*j.shape, n))
        jm = j[m]
        out[..., : self.A.shape[1]][m] = self.A[jm]
        if self.slack is not None:
            b_, k_ = np.nonzero(m)
            out[b_, k_, self.slack[jm]] = 1.0
        return out


@dataclass(frozen=True)
class SharedRows:
    """The same rows ``C`` (R, n) in every problem of a batch, ``C x ≥ l_b`` (only the bounds differ).

    E.g. the state limits of a fleet's local problems (:mod:`flotilla.control.mpc.state_limits`):
    no ``(B, R, n)`` block, the residuals are one matrix product.
    """

    C: Array

    @property
    def R(self) -> int:
        return int(self.C.shape[0])

    def residual(self, work: NDArray[np.intp] | None, x: Array) -> Array:
        """``C x`` of the problems whose iterates are ``x`` (len(work), n)."""
        out: Array = x @ self.C.T
        return out

    def active(self, work: NDArray[np.intp] | None, order: NDArray[np.intp], mask: Bool, n: int) -> Array:
        out: Array = self.C[order] * mask[:, :, None]
        return out


class _Dense:
    """Dense rows ``C`` (B, R, n), with the interface of :class:`StackedRows`."""

    def __init__(self, C: Array) -> None:
        self.C = C
        self.R = int(C.shape[1])

    def residual(self, work: NDArray[np.intp] | None, x: Array) -> Array:
        C = self.C if work is None else self.C[work]
        return np.einsum("brn,bn->br", C, x)

    def active(self, work: NDArray[np.intp] | None, order: NDArray[np.intp], mask: Bool, n: int) -> Array:
        C = self.C if work is None else self.C[work]
        out: Array = np.take_along_axis(C, order[:, :, None], axis=1) * mask[:, :, None]
        return out


class BatchedRowQP:
    """Solve ``B`` QPs with the Hessian ``P``, box bounds and general rows (see the module).

    Parameters
    ----------
    P : ndarray, shape (n, n)
        Symmetric positive definite.
    max_iter : int
        Active-set iterations before a problem is given up (reported not converged).
    tol : float
        Primal (row and bound violation) and dual (multiplier sign) tolerance.
    reg : float
        Regularization of the active rows in the KKT system (see :meth:`solve`).
    """

    def __init__(self, P: Array, max_iter: int = 25, tol: float = 1e-9, reg: float = 1e-14) -> None:
        self.P = np.ascontiguousarray(P, float)
        self.n = self.P.shape[0]
        self.Pinv = np.linalg.inv(self.P)
        self.max_iter = max_iter
        self.tol = tol
        self.reg = reg
        self.big = 1e4  # multipliers beyond this times max(1, abs(q)): a singular working set
        #: above this many distinct free sets in one iteration the KKT systems are solved whole
        self.pattern_limit = 64
        self._inverses: dict[int, Array] = {}

    def solve(
        self,
        q: Array,
        lb: Array,
        ub: Array,
        C: Array | StackedRows | SharedRows,
        lower: Array,
        guess: Array | None = None,
        guess_tol: float = 1e-6,
        rows_at_guess: bool = False,
    ) -> BatchRowSolution:
        """Solve the batch.

        Parameters
        ----------
        q : ndarray, shape (B, n)
        lb, ub : ndarray, shape (B, n)
            Bounds (``±inf`` allowed).
        C : ndarray, shape (B, R, n), StackedRows or SharedRows
            The rows, dense, stacked (each problem's rows, without padding) or shared (the
            same rows in every problem).
        lower : ndarray, shape (B, R)
            ``C x ≥ lower``; ``−inf`` marks a padding row (never active).
        guess : ndarray, shape (B, n), optional
            A point near the solutions: the first working set is the rows within
            ``guess_tol`` of (or beyond) their bound there and the variables at a bound.
            Default: the unconstrained minimizers (rows and bounds they violate).
        guess_tol : float
        rows_at_guess : bool
            Start with the rows within ``guess_tol`` of their bound at the guess in the working
            set too (not only the violated ones): a shifted plan whose rows were active (a
            speed bound held over many steps) then needs no iteration per row.
        """
        t0 = time.perf_counter()
        B, n = q.shape
        rows: StackedRows | SharedRows | _Dense = C if isinstance(C, StackedRows | SharedRows) else _Dense(C)
        R = rows.R
        tol = self.tol
        real = np.isfinite(lower)
        low = np.where(real, lower, 0.0)
        x0 = -q @ self.Pinv if guess is None else np.asarray(guess, float)
        gt = tol if guess is None else guess_tol
        r0 = rows.residual(None, x0) - low
        act = real & ((r0 < gt) if rows_at_guess and guess is not None else (r0 < -gt))
        at_lo = np.isfinite(lb) & (x0 <= lb + (0.0 if guess is None else gt))
        at_up = np.isfinite(ub) & (x0 >= ub - (0.0 if guess is None else gt)) & ~at_lo
        x = np.zeros((B, n))
        lam = np.zeros((B, R))
        converged = np.zeros(B, dtype=bool)
        work = np.arange(B)
        # the multipliers of the last regular iterate (nan: not in its working set)
        prev_row = np.where(act, 0.0, np.nan)
        prev_lo = np.where(at_lo, 0.0, np.nan)
        prev_up = np.where(at_up, 0.0, np.nan)
        iters = 0
        for it in range(1, self.max_iter + 1):
            iters = it
            Bw = work.shape[0]
            wsel = None if Bw == B else work
            if Bw == B:  # every problem still iterates: views, not copies (C is the big one)
                lw, qw = low, q
                lbw, ubw, realw = lb, ub, real
                aw, lo_w, up_w = act.copy(), at_lo.copy(), at_up.copy()
            else:
                lw, qw = low[work], q[work]
                lbw, ubw, realw = lb[work], ub[work], real[work]
                aw, lo_w, up_w = act[work], at_lo[work], at_up[work]
            fixed = lo_w | up_w
            free = ~fixed
            xF = np.where(up_w, ubw, np.where(lo_w, lbw, 0.0))
            k = int(aw.sum(axis=1).max()) if R else 0
            order = np.argsort(~aw, axis=1, kind="stable")[:, :k]
            mask = np.take_along_axis(aw, order, axis=1)
            Ca = rows.active(wsel, order, mask, n)
            la = np.where(mask, np.take_along_axis(lw, order, axis=1), 0.0)
            try:
                got = self._kkt_patterns(free, xF, qw, Ca, la, mask)
                if got is None:
                    got = self._kkt_dense(free, fixed, xF, qw, Ca, la, mask)
            except np.linalg.LinAlgError:
                break  # a singular KKT system somewhere: the rest is left unconverged
            xw, lw_act = got
            if not (np.all(np.isfinite(xw)) and np.all(np.isfinite(lw_act))):
                break
            lamw = np.zeros((Bw, R))
            if k:
                np.put_along_axis(lamw, order, lw_act, axis=1)
            # C_Wᵀλ from the active rows alone (the others' λ are 0: the same sum, a fraction of the work)
            g = xw @ self.P + qw - np.einsum("bkn,bk->bn", Ca, lw_act)
            r = rows.residual(wsel, xw) - lw
            scale = tol * np.maximum(1.0, np.abs(qw).max(axis=1, keepdims=True))
            # one change per problem and iteration: drop the working constraint with the most
            # negative multiplier, else add the most violated one (bounds and rows alike)
            mult = (np.where(aw, lamw, np.nan), np.where(lo_w, g, np.nan), np.where(up_w, -g, np.nan))
            neg = tuple(np.nan_to_num(m_, nan=0.0) for m_ in mult)
            viol = (
                np.where(realw & ~aw, -r, 0.0),
                np.where(free & np.isfinite(lbw), lbw - xw, 0.0),
                np.where(free & np.isfinite(ubw), xw - ubw, 0.0),
            )
            worst = np.column_stack([a.min(axis=1) if a.shape[1] else np.zeros(Bw) for a in neg])
            most = np.column_stack([a.max(axis=1) if a.shape[1] else np.zeros(Bw) for a in viol])
            size = np.column_stack([np.abs(a).max(axis=1) if a.shape[1] else np.zeros(Bw) for a in neg]).max(axis=1)
            # a constraint just added that depends on the working set (on the free variables)
            # makes the KKT system singular: the multipliers blow up along the dependency d.
            # As in Goldfarb & Idnani's dual method, drop the working constraint that limits
            # the step along d: least previous multiplier / (−d_j) over d_j < 0
            degen = size > self.big * (scale[:, 0] / tol)
            drop = (worst.min(axis=1) < -scale[:, 0]) & ~degen
            add = ~drop & ~degen & (most.max(axis=1) > tol)
            same = ~drop & ~add & ~degen
            sets = (aw.copy(), lo_w.copy(), up_w.copy())
            d_ = np.flatnonzero(drop)
            kind = worst[d_].argmin(axis=1)
            for kk in range(3):
                m_ = d_[kind == kk]
                sets[kk][m_, neg[kk][m_].argmin(axis=1)] = False
            a_ = np.flatnonzero(add)
            kind = most[a_].argmax(axis=1)
            for kk in range(3):
                m_ = a_[kind == kk]
                sets[kk][m_, viol[kk][m_].argmax(axis=1)] = True
            stuck = np.zeros(Bw, dtype=bool)
            g_ = np.flatnonzero(degen)
            if g_.size:
                wprev = (prev_row[work[g_]], prev_lo[work[g_]], prev_up[work[g_]])
                ratios = []
                for kk in range(3):
                    dk = neg[kk][g_] / size[g_, None]
                    pk = wprev[kk]
                    ok_ = (dk < -1e-9) & np.isfinite(pk)
                    ratios.append(np.where(ok_, np.maximum(np.nan_to_num(pk), 0.0) / np.where(ok_, -dk, 1.0), np.inf))
                best = np.column_stack([r_.min(axis=1) if r_.shape[1] else np.full(g_.size, np.inf) for r_ in ratios])
                kind = best.argmin(axis=1)
                stuck[g_] = ~np.isfinite(best.min(axis=1))
                for kk in range(3):
                    sel_ = np.isfinite(best.min(axis=1)) & (kind == kk)
                    m_ = g_[sel_]
                    sets[kk][m_, ratios[kk][sel_].argmin(axis=1)] = False
            fresh = ~degen
            wf = work[fresh]
            prev_row[wf], prev_lo[wf], prev_up[wf] = mult[0][fresh], mult[1][fresh], mult[2][fresh]
            new_act, new_lo, new_up = sets
            x[work] = xw
            lam[work] = lamw
            converged[work[same]] = True
            keep = ~same & ~stuck
            if not keep.any():
                break
            wk = work[keep]
            act[wk], at_lo[wk], at_up[wk] = new_act[keep], new_lo[keep], new_up[keep]
            work = wk
        return BatchRowSolution(x, lam, converged, iters, time.perf_counter() - t0)


    def _kkt_dense(
        self, free: Bool, fixed: Bool, xF: Array, qw: Array, Ca: Array, la: Array, mask: Bool
    ) -> tuple[Array, Array]:
        """Every problem's KKT system (see the module), assembled whole: ``(x, λ of the working rows)``."""
        Bw, n = free.shape
        k = Ca.shape[1]
        M = np.zeros((Bw, n + k, n + k))
        np.copyto(M[:, :n, :n], self.P, where=free[:, :, None] & free[:, None, :])
        M[:, :n, :n][:, np.eye(n, dtype=bool)] += fixed
        Cf = Ca * free[:, None, :]
        M[:, n:, :n] = Cf
        M[:, :n, n:] = Cf.transpose(0, 2, 1)
        diag = np.arange(n, n + k)
        # a tiny negative diagonal on the active rows keeps the system regular when the
        # working set is degenerate (dependent rows, a row on fixed variables only):
        # the rows then hold to ``reg · |λ|``
        M[:, diag, diag] = np.where(mask, -self.reg, -1.0)
        rhs = np.empty((Bw, n + k))
        rhs[:, :n] = np.where(free, -qw - xF @ self.P, xF)
        rhs[:, n:] = la - np.einsum("bkn,bn->bk", Ca, xF)
        sol = np.linalg.solve(M, rhs[..., None])[..., 0]
        return sol[:, :n], np.where(mask, -sol[:, n:], 0.0)

    def _kkt_patterns(
        self, free: Bool, xF: Array, qw: Array, Ca: Array, la: Array, mask: Bool
    ) -> tuple[Array, Array] | None:
        """The KKT systems through the Schur complement, problems grouped by their free variables.

        With ``P_ff⁻¹`` of a free set (computed once, kept), ``x_f = P_ff⁻¹ (r_f + C_Wfᵀ λ)`` and
        ``(C_Wf P_ff⁻¹ C_Wfᵀ + reg I) λ = l_W − C_WF x_F − C_Wf P_ff⁻¹ r_f``: one small system per
        problem (its working rows), and none when no row is active. The same solution as
        :meth:`_kkt_dense` up to rounding. None when the problems have more than
        :attr:`pattern_limit` free sets (the dense systems are then cheaper).
        """
        Bw, n = free.shape
        k = Ca.shape[1]
        if n > 62:
            return None
        key = free.astype(np.int64) @ (np.int64(1) << np.arange(n, dtype=np.int64))
        uniq, inv = np.unique(key, return_inverse=True)
        if uniq.shape[0] > self.pattern_limit:
            return None
        rhs = -qw - xF @ self.P
        x = xF.copy()
        lam = np.zeros((Bw, k))
        by = np.argsort(inv, kind="stable")
        cut = np.searchsorted(inv[by], np.arange(uniq.shape[0] + 1))
        for g in range(uniq.shape[0]):
            rows = by[cut[g] : cut[g + 1]]
            idx = np.flatnonzero(free[rows[0]])
            Pi = self._inverse(int(uniq[g]), idx)
            xf = rhs[rows][:, idx] @ Pi
            if k:
                m = mask[rows]
                C = Ca[rows]
                Cf = C[:, :, idx]
                CP = Cf @ Pi
                S = CP @ Cf.transpose(0, 2, 1)
                d = np.arange(k)
                S[:, d, d] += np.where(m, self.reg, 1.0)  # padding rows (all zero): λ = 0
                rl = la[rows] - np.einsum("bkn,bn->bk", C, xF[rows]) - np.einsum("bkn,bn->bk", Cf, xf)
                lg = np.linalg.solve(S, rl[..., None])[..., 0]
                xf = xf + np.einsum("bkn,bk->bn", CP, lg)
                lam[rows] = np.where(m, lg, 0.0)
            x[rows[:, None], idx[None, :]] = xf
        return x, lam

    def _inverse(self, key: int, idx: NDArray[np.intp]) -> Array:
        """``P_ff⁻¹`` of the free set ``idx`` (``key``: its bits), kept for later calls."""
        got = self._inverses.get(key)
        if got is None:
            if len(self._inverses) >= 1024:
                self._inverses.clear()
            got = np.linalg.inv(self.P[np.ix_(idx, idx)])
            self._inverses[key] = got
        return got

__all__ = ["BatchRowSolution", "BatchedRowQP", "SharedRows", "StackedRows"]
