"""DAQP: dual active-set solver for small dense QPs (the default for condensed MPC)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from flotilla.solvers.base import QP, Array, QPSolver, Solution, SolveStatus

_STATUS = {
    1: SolveStatus.OPTIMAL,
    2: SolveStatus.OPTIMAL,  # soft-optimal
    -1: SolveStatus.INFEASIBLE,
    -2: SolveStatus.NUMERICAL,  # cycling
    -3: SolveStatus.UNBOUNDED,
    -4: SolveStatus.MAX_ITER,
    -5: SolveStatus.NUMERICAL,  # non-convex
    -6: SolveStatus.INFEASIBLE,  # initial active set overdetermined
    -7: SolveStatus.ERROR,
}


class DAQPSolver(QPSolver):
    """Dense QP through a reused ``daqp.Model`` workspace.

    Simple bounds are passed as DAQP's simple bounds (the first ``n`` entries of
    its bound vectors), general rows after them. Binary rows (``QP.binary``) and binary
    variables (``QP.binary_vars``) use DAQP's built-in branch and bound.

    Parameters
    ----------
    **settings
        DAQP settings, e.g. ``primal_tol=1e-9``, ``iter_limit=1000``.
    """

    name = "daqp"
    supports_binary = True

    def __init__(self, **settings: Any) -> None:
        super().__init__(**settings)
        import daqp

        self._daqp = daqp

    def _setup(self, qp: QP) -> None:
        n = qp.n
        H = np.ascontiguousarray(
            np.asarray(qp.H.toarray() if hasattr(qp.H, "toarray") else qp.H, float)
        )
        A = (
            np.zeros((0, n))
            if qp.A is None
            else np.asarray(qp.A.toarray() if hasattr(qp.A, "toarray") else qp.A, float)
        )
        self._m = A.shape[0]
        self._bu = np.empty(n + self._m)
        self._bl = np.empty(n + self._m)
        self._fill_bounds(qp)
        sense = np.zeros(n + self._m, dtype=np.intc)
        if qp.binary is not None:
            sense[n:][qp.binary] = 16
        if qp.binary_vars is not None:
            sense[:n][qp.binary_vars] = 16
        self._model = self._daqp.Model()
        flag, _ = self._model.setup(
            H, np.asarray(qp.f, float), np.ascontiguousarray(A), self._bu, self._bl, sense
        )
        # DAQP refuses at set-up a problem it can already see is infeasible (lb > ub)
        self._setup_status = _STATUS.get(int(flag), SolveStatus.ERROR) if flag < 0 else None
        if self.settings:
            self._model.settings = {**self._model.settings, **self.settings}

    def _fill_bounds(self, qp: QP) -> None:
        n = qp.n
        np.minimum(qp.ub, 1e30, out=self._bu[:n])
        np.maximum(qp.lb, -1e30, out=self._bl[:n])
        if self._m:
            assert qp.upper is not None and qp.lower is not None
            np.minimum(qp.upper, 1e30, out=self._bu[n:])
            np.maximum(qp.lower, -1e30, out=self._bl[n:])

    def _update(
        self,
        f: Array | None,
        lb: Array | None,
        ub: Array | None,
        lower: Array | None,
        upper: Array | None,
        soc_changed: bool,
    ) -> None:
        qp = self._require()
        if lb is not None or ub is not None or lower is not None or upper is not None:
            self._fill_bounds(qp)
            self._model.update(f=f, bupper=self._bu, blower=self._bl)
        elif f is not None:
            self._model.update(f=f)

    def solve(self) -> Solution:
        qp = self._require()
        if self._setup_status is not None:
            return Solution(np.full(qp.n, np.nan), self._setup_status, float("nan"), 0.0, 0)
        t0 = time.perf_counter()
        x, fval, flag, info = self._model.solve()
        elapsed = time.perf_counter() - t0
        status = _STATUS.get(int(flag), SolveStatus.ERROR)
        x = np.array(x, dtype=float)
        if status.ok and not np.isfinite(x).all():
            status = SolveStatus.NUMERICAL
        cost = float(fval) if status.ok else float("nan")
        return Solution(x, status, cost, elapsed, int(info.get("iterations", 0)))

    def __repr__(self) -> str:
        return f"DAQPSolver(n={self.qp.n if self.qp else '?'})"


def solve_qp(qp: QP, **settings: Any) -> Solution:
    """One-shot dense solve (set up and solve)."""
    s = DAQPSolver(**settings)
    s.setup(qp)
    return s.solve()
