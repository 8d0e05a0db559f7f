"""OSQP: ADMM for sparse QPs (the centralized problem)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from flotilla.solvers.base import QP, Array, QPSolver, Solution, SolveStatus

#: OSQP status text -> SolveStatus (the centralized MPC reads it too)
STATUS = {
    "solved": SolveStatus.OPTIMAL,
    "solved inaccurate": SolveStatus.INACCURATE,
    "primal infeasible": SolveStatus.INFEASIBLE,
    "primal infeasible inaccurate": SolveStatus.INFEASIBLE,
    "dual infeasible": SolveStatus.UNBOUNDED,
    "dual infeasible inaccurate": SolveStatus.UNBOUNDED,
    "maximum iterations reached": SolveStatus.MAX_ITER,
    "run time limit reached": SolveStatus.MAX_ITER,
    "problem non convex": SolveStatus.NUMERICAL,
}

#: OSQP settings unless told otherwise (tight tolerances, no polishing): :class:`OSQPSolver`'s and
#: :class:`OSQPWorkspace`'s
DEFAULTS: dict[str, Any] = {
    "verbose": False,
    "eps_abs": 1e-9,
    "eps_rel": 1e-9,
    "polishing": False,
    "max_iter": 200000,
}


class OSQPSolver(QPSolver):
    """Sparse QP; simple bounds become identity rows stacked on ``A``.

    Parameters
    ----------
    **settings
        OSQP settings; defaults are tight (``eps_abs = eps_rel = 1e-9``, polishing on)
        so that OSQP agrees with the active-set solvers in tests.
    """

    name = "osqp"

    def __init__(self, **settings: Any) -> None:
        super().__init__(**{**DEFAULTS, **settings})
        import osqp

        self._osqp = osqp

    def _setup(self, qp: QP) -> None:
        n = qp.n
        P = sp.triu(sp.csc_matrix(qp.H), format="csc")
        blocks = [sp.identity(n, format="csc")]
        if qp.A is not None:
            blocks.append(sp.csc_matrix(qp.A))
        self._A = sp.vstack(blocks, format="csc")
        self._solver = self._osqp.OSQP()
        self._solver.setup(
            P, np.asarray(qp.f, float), self._A, self._lower(qp), self._upper(qp), **self.settings
        )
        self._warm: Array | None = None

    @staticmethod
    def _lower(qp: QP) -> Array:
        return np.concatenate([qp.lb, qp.lower if qp.lower is not None else np.empty(0)])

    @staticmethod
    def _upper(qp: QP) -> Array:
        return np.concatenate([qp.ub, qp.upper if qp.upper is not None else np.empty(0)])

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
        kwargs: dict[str, Array] = {}
        if f is not None:
            kwargs["q"] = np.asarray(f, float)
        if lb is not None or ub is not None or lower is not None or upper is not None:
            kwargs["l"] = self._lower(qp)
            kwargs["u"] = self._upper(qp)
        if kwargs:
            self._solver.update(**kwargs)

    def solve(self) -> Solution:
        qp = self._require()
        t0 = time.perf_counter()
        res = self._solver.solve(raise_error=False)
        elapsed = time.perf_counter() - t0
        status = STATUS.get(str(res.info.status), SolveStatus.ERROR)
        x = np.array(res.x, dtype=float) if res.x is not None else np.full(qp.n, np.nan)
        if status.ok and not np.all(np.isfinite(x)):
            status = SolveStatus.NUMERICAL
        cost = qp.objective(x) if status.ok else float("nan")
        return Solution(x, status, cost, elapsed, int(res.info.iter))


class OSQPWorkspace:
    """One OSQP workspace on a problem already in OSQP's own form, for callers that update its matrices.

    ``min ½ yᵀ P y + qᵀ y`` s.t. ``l ≤ A y ≤ u``, with ``P`` the upper triangle (CSC) and the
    bounds already among the rows of ``A``: the sparse centralized MPC builds these once and
    per update changes ``q``, ``l``, ``u`` (and ``A``'s values). :class:`OSQPSolver` is the
    :class:`~flotilla.solvers.base.QPSolver` for a :class:`~flotilla.solvers.base.QP`.

    Parameters
    ----------
    P, q, A, l, u
        OSQP's problem data.
    **settings
        OSQP settings (the caller's; see :data:`DEFAULTS`).
    """

    def __init__(self, P: Any, q: Array, A: Any, l: Array, u: Array, **settings: Any) -> None:
        import osqp

        self._solver = osqp.OSQP()
        self._solver.setup(P, q, A, l, u, **settings)

    def update(self, **data: Any) -> None:
        """New problem data (OSQP's ``update``: ``q``, ``l``, ``u``, ``Px``, ``Ax``)."""
        self._solver.update(**data)

    def warm_start(self, x: Array) -> None:
        """Start the next solve from the primal point ``x``."""
        self._solver.warm_start(x=x)

    def solve(self) -> tuple[Array | None, SolveStatus, int]:
        """Solve: the primal solution (None when OSQP gives none), its status and OSQP's iterations."""
        res = self._solver.solve(raise_error=False)
        status = STATUS.get(str(res.info.status), SolveStatus.ERROR)
        x = None if res.x is None else np.asarray(res.x)
        return x, status, int(res.info.iter)
