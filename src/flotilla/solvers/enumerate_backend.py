"""Exhaustive enumeration of the binary rows of an MIQP: the test oracle.

A binary row ``r`` of :class:`~flotilla.solvers.base.QP` must end at one of its bounds,
``A_r x ∈ {lower_r, upper_r}``, and a binary variable at one of its simple bounds. Fixing
every binary row and variable to one of its bounds leaves a convex QP; the MIQP optimum is the best of these QPs over all ``2^{n_b}`` choices. For the
collision-avoidance problems of the Fukushima family every choice is a choice of which
half-plane (disjunct) of ``‖z_i − ẑ_j‖∞ ≥ ψ`` is enforced at each step, so for short
horizons this is the exhaustive enumeration of the disjunct choices. It is slow by design
(exponential) and independent of any branch and bound: a reference to test against.
"""

from __future__ import annotations

import itertools
import time
from typing import Any

import numpy as np

from flotilla.errors import SolverError
from flotilla.solvers.base import QP, Array, QPSolver, Solution, SolveStatus, make_solver


class EnumerateSolver(QPSolver):
    """Best of the convex QPs over every assignment of the binary rows to a bound.

    Parameters
    ----------
    inner : str
        The QP backend that solves each fixed assignment (default ``"daqp"``).
    max_assignments : int
        Refuse (``SolverError`` at set-up) problems with more assignments than this.
    **settings
        Passed to the inner backend.

    Notes
    -----
    ``iterations`` of the solution is the number of QPs solved; ``cost`` the best
    objective. Ties are broken by the first assignment in lexicographic order
    (lower bound before upper), so the result is deterministic.
    """

    name = "enumerate"
    supports_binary = True

    def __init__(
        self, inner: str = "daqp", max_assignments: int = 1 << 16, **settings: Any
    ) -> None:
        super().__init__(**settings)
        self.inner_name = inner
        self.max_assignments = int(max_assignments)

    def _setup(self, qp: QP) -> None:
        rows = (
            np.zeros(0, dtype=int) if qp.binary is None else np.flatnonzero(np.asarray(qp.binary))
        )
        bvars = (
            np.zeros(0, dtype=int)
            if qp.binary_vars is None
            else np.flatnonzero(np.asarray(qp.binary_vars))
        )
        n_b = len(rows) + len(bvars)
        if 2**n_b > self.max_assignments:
            raise SolverError(
                f"enumerate: 2^{n_b} assignments exceed max_assignments = {self.max_assignments}"
            )
        self._rows, self._vars = rows, bvars
        n = qp.n
        free = np.ones(n, bool)
        free[bvars] = False
        self._free = np.flatnonzero(free)
        H = np.asarray(qp.H.toarray() if hasattr(qp.H, "toarray") else qp.H, float)
        A = (
            np.zeros((0, n))
            if qp.A is None
            else np.asarray(qp.A.toarray() if hasattr(qp.A, "toarray") else qp.A, float)
        )
        f_, b_ = self._free, bvars
        self._H, self._A = H, A
        self._Hff, self._Hfb, self._Hbb = H[np.ix_(f_, f_)], H[np.ix_(f_, b_)], H[np.ix_(b_, b_)]
        Af = A[:, f_]
        # rows that only involve fixed binaries are checked directly, not given to the QP
        self._live = np.flatnonzero(np.abs(Af).sum(axis=1) > 0)
        self._dead = np.flatnonzero(np.abs(Af).sum(axis=1) == 0)
        self._Af, self._Ab = Af[self._live], A[:, b_]
        self._inner = make_solver(self.inner_name, **self.settings)
        self._inner_ready = False

    def _update(
        self,
        f: Array | None,
        lb: Array | None,
        ub: Array | None,
        lower: Array | None,
        upper: Array | None,
        soc_changed: bool,
    ) -> None:
        """Nothing to do: :meth:`solve` reads the problem's current vectors."""

    def _inner_solve(self, f: Array, lb: Array, ub: Array, lo: Array, up: Array) -> Solution:
        """Solve the QP in the free variables (set up once, then vectors only)."""
        if self._inner_ready:
            try:
                self._inner.update(f=f, lb=lb, ub=ub, lower=lo, upper=up)
                return self._inner.solve()
            except RuntimeError:  # a backend that refused an infeasible set-up cannot update
                pass
        self._inner.setup(QP(self._Hff, f, lb, ub, self._Af, lo, up))
        self._inner_ready = True
        return self._inner.solve()

    def solve(self) -> Solution:
        qp = self._require()
        t0 = time.perf_counter()
        rows, bvars, fr = self._rows, self._vars, self._free
        m = self._A.shape[0]
        lower0 = np.full(m, -np.inf) if qp.lower is None else np.asarray(qp.lower, float)
        upper0 = np.full(m, np.inf) if qp.upper is None else np.asarray(qp.upper, float)
        lb0, ub0 = np.asarray(qp.lb, float), np.asarray(qp.ub, float)
        f0 = np.asarray(qp.f, float)
        choices: list[list[float]] = []
        for r in rows:
            choices.append([v for v in (lower0[r], upper0[r]) if np.isfinite(v)])
        for j in bvars:
            choices.append([v for v in (lb0[j], ub0[j]) if np.isfinite(v)])
        best_x: Array | None = None
        best_cost = np.inf
        solved = 0
        worst = SolveStatus.INFEASIBLE
        nr = len(rows)
        lo, up = lower0.copy(), upper0.copy()
        for values in itertools.product(*choices):
            lo[rows] = values[:nr]
            up[rows] = values[:nr]
            b = np.asarray(values[nr:], float)
            shift = self._Ab @ b if bvars.size else np.zeros(m)
            tol = 1e-9 * (1.0 + np.abs(shift[self._dead]))
            if np.any(shift[self._dead] < lo[self._dead] - tol) or np.any(
                shift[self._dead] > up[self._dead] + tol
            ):
                continue  # a row of binaries only (e.g. Σ k ≤ 3) fails
            fl = f0[fr] + (self._Hfb @ b if bvars.size else 0.0)
            live = self._live
            sol = self._inner_solve(fl, lb0[fr], ub0[fr], lo[live] - shift[live], up[live] - shift[live])
            solved += 1
            if sol.status.ok:
                cost = sol.cost + (0.5 * b @ self._Hbb @ b + f0[bvars] @ b if bvars.size else 0.0)
                if cost < best_cost - 1e-12:
                    best_cost = cost
                    x = np.empty(qp.n)
                    x[fr] = sol.x
                    x[bvars] = b
                    best_x = x
            elif sol.status is not SolveStatus.INFEASIBLE:
                worst = sol.status
        elapsed = time.perf_counter() - t0
        if best_x is None:
            return Solution(np.full(qp.n, np.nan), worst, float("nan"), elapsed, solved)
        return Solution(best_x, SolveStatus.OPTIMAL, float(best_cost), elapsed, solved)

    def __repr__(self) -> str:
        n_b = len(getattr(self, "_rows", ())) + len(getattr(self, "_vars", ()))
        return f"EnumerateSolver(inner={self.inner_name!r}, binaries={n_b})"


__all__ = ["EnumerateSolver"]
