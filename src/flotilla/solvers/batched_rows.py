"""Many small QPs with one Hessian, box bounds and a few general rows each, solved together.

``minimize ½ xᵀ P x + q_bᵀ x  subject to  lb_b ≤ x ≤ ub_b,  C_b x ≥ l_b``  for b = 1..B.

The primal-dual active-set method of :mod:`flotilla.solvers.batched_box` (Hintermüller,
Ito & Kunisch 2002; a semismooth Newton method on the complementarity conditions),
extended to general rows: each iteration fixes the variables it predicts at a bound,
imposes the rows it predicts active as equalities, and solves every problem's KKT system

    [ P_ff  C_Wfᵀ ] [ x_f ]   [ −q_f − P_fF x_F ]
    [ C_Wf   0    ] [ −λ  ] = [ l_W − C_WF x_F  ]

in one batched LAPACK call (the working sets differ between problems: the rows are
gathered into a padded block; padding rows read ``−λ = 0``). Then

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

    def solve(
        self,
        q: Array,
        lb: Array,
        ub: Array,
        C: Array,
        lower: Array,
        guess: Array | None = None,
        guess_tol: float = 1e-6,
    ) -> BatchRowSolution:
        """Solve the batch.

        Parameters
        ----------
        q : ndarray, shape (B, n)
        lb, ub : ndarray, shape (B, n)
            Bounds (``±inf`` allowed).
        C : ndarray, shape (B, R, n)
        lower : ndarray, shape (B, R)
            ``C x ≥ lower``; ``−inf`` marks a padding row (never active).
        guess : ndarray, shape (B, n), optional
            A point near the solutions: the first working set is the rows within
            ``guess_tol`` of (or beyond) their bound there and the variables at a bound.
            Default: the unconstrained minimizers (rows and bounds they violate).
        guess_tol : float
        """
        t0 = time.perf_counter()
        B, n = q.shape
        R = C.shape[1]
        tol = self.tol
        real = np.isfinite(lower)
        low = np.where(real, lower, 0.0)
        x0 = -q @ self.Pinv if guess is None else np.asarray(guess, float)
        gt = tol if guess is None else guess_tol
        r0 = np.einsum("brn,bn->br", C, x0) - low
        act = real & (r0 < -gt)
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
        eye_n = np.eye(n, dtype=bool)
        for it in range(1, self.max_iter + 1):
            iters = it
            Cw, lw, qw = C[work], low[work], q[work]
            lbw, ubw, realw = lb[work], ub[work], real[work]
            aw, lo_w, up_w = act[work], at_lo[work], at_up[work]
            Bw = work.shape[0]
            fixed = lo_w | up_w
            free = ~fixed
            xF = np.where(up_w, ubw, np.where(lo_w, lbw, 0.0))
            k = int(aw.sum(axis=1).max()) if R else 0
            order = np.argsort(~aw, axis=1, kind="stable")[:, :k]
            mask = np.take_along_axis(aw, order, axis=1)
            Ca = np.take_along_axis(Cw, order[:, :, None], axis=1) * mask[:, :, None]
            la = np.where(mask, np.take_along_axis(lw, order, axis=1), 0.0)
            M = np.zeros((Bw, n + k, n + k))
            M[:, :n, :n] = np.where(free[:, :, None] & free[:, None, :], self.P, 0.0)
            M[:, :n, :n][:, eye_n] += fixed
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
            try:
                sol = np.linalg.solve(M, rhs[..., None])[..., 0]
            except np.linalg.LinAlgError:
                break  # a singular KKT system somewhere: the rest is left unconverged
            if not np.all(np.isfinite(sol)):
                break
            xw = sol[:, :n]
            lw_act = np.where(mask, -sol[:, n:], 0.0)
            lamw = np.zeros((Bw, R))
            if k:
                np.put_along_axis(lamw, order, lw_act, axis=1)
            g = xw @ self.P + qw - np.einsum("brn,br->bn", Cw, lamw)
            r = np.einsum("brn,bn->br", Cw, xw) - lw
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


__all__ = ["BatchRowSolution", "BatchedRowQP"]
