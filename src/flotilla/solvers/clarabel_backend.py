"""Clarabel: interior point for QPs with second-order cones (terminal ellipsoids)."""

from __future__ import annotations

import time
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from flotilla.solvers.base import QP, QPSolver, Solution, SolveStatus


class ClarabelSolver(QPSolver):
    """QP + SOC through Clarabel's conic form ``A x + s = b, s ∈ K``.

    Infinite simple or linear bounds are dropped from the cone data; the
    problem is rebuilt on each solve after an update (Clarabel's set-up is cheap
    at the sizes of a local problem, and this keeps the cone pattern right when
    bounds change between finite and infinite).

    Parameters
    ----------
    **settings
        Clarabel settings, e.g. ``tol_gap_abs=1e-10``.
    """

    name = "clarabel"
    supports_soc = True

    _DEFAULTS: ClassVar[dict[str, Any]] = {
        "verbose": False,
        "tol_gap_abs": 1e-10,
        "tol_gap_rel": 1e-10,
        "tol_feas": 1e-10,
    }

    def __init__(self, **settings: Any) -> None:
        super().__init__(**{**self._DEFAULTS, **settings})
        import clarabel

        self._clarabel = clarabel
        self._status = {
            clarabel.SolverStatus.Solved: SolveStatus.OPTIMAL,
            clarabel.SolverStatus.AlmostSolved: SolveStatus.INACCURATE,
            clarabel.SolverStatus.PrimalInfeasible: SolveStatus.INFEASIBLE,
            clarabel.SolverStatus.AlmostPrimalInfeasible: SolveStatus.INFEASIBLE,
            clarabel.SolverStatus.DualInfeasible: SolveStatus.UNBOUNDED,
            clarabel.SolverStatus.AlmostDualInfeasible: SolveStatus.UNBOUNDED,
            clarabel.SolverStatus.MaxIterations: SolveStatus.MAX_ITER,
            clarabel.SolverStatus.MaxTime: SolveStatus.MAX_ITER,
            clarabel.SolverStatus.NumericalError: SolveStatus.NUMERICAL,
            clarabel.SolverStatus.InsufficientProgress: SolveStatus.NUMERICAL,
        }

    def _setup(self, qp: QP) -> None:
        self._dirty = True

    def _build(self, qp: QP) -> Any:
        cl = self._clarabel
        n = qp.n
        eye = sp.identity(n, format="csr")
        rows: list[Any] = []
        b: list[np.ndarray] = []
        cones: list[Any] = []
        A = None if qp.A is None else sp.csr_matrix(qp.A)
        parts = [(eye, qp.lb, qp.ub)]
        if A is not None:
            assert qp.lower is not None and qp.upper is not None
            parts.append((A, qp.lower, qp.upper))
        for M, lo, hi in parts:
            lo = np.asarray(lo, float)
            hi = np.asarray(hi, float)
            eq = np.isfinite(lo) & np.isfinite(hi) & (hi - lo <= 1e-12)
            up = np.isfinite(hi) & ~eq
            dn = np.isfinite(lo) & ~eq
            if eq.any():
                rows.append(M[eq])
                b.append(hi[eq])
                cones.append(cl.ZeroConeT(int(eq.sum())))
            if up.any():
                rows.append(M[up])
                b.append(hi[up])
                cones.append(cl.NonnegativeConeT(int(up.sum())))
            if dn.any():
                rows.append(-M[dn])
                b.append(-lo[dn])
                cones.append(cl.NonnegativeConeT(int(dn.sum())))
        for c in qp.soc:
            k = c.F.shape[0]
            rows.append(sp.vstack([sp.csr_matrix((1, n)), -sp.csr_matrix(c.F)]))
            b.append(np.concatenate([[c.r], c.g]))
            cones.append(cl.SecondOrderConeT(k + 1))
        Acl = sp.vstack(rows, format="csc") if rows else sp.csc_matrix((0, n))
        bcl = np.concatenate(b) if b else np.empty(0)
        P = sp.triu(sp.csc_matrix(qp.H), format="csc")
        settings = cl.DefaultSettings()
        for key, value in self.settings.items():
            setattr(settings, key, value)
        return cl.DefaultSolver(P, np.asarray(qp.f, float), Acl, bcl, cones, settings)

    def solve(self) -> Solution:
        qp = self._require()
        t0 = time.perf_counter()
        solver = self._build(qp)
        sol = solver.solve()
        elapsed = time.perf_counter() - t0
        status = self._status.get(sol.status, SolveStatus.ERROR)
        x = np.array(sol.x, dtype=float)
        cost = qp.objective(x) if status.ok else float("nan")
        return Solution(x, status, cost, elapsed, int(sol.iterations))
