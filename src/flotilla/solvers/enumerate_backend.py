"""Exhaustive enumeration of the binary rows of an MIQP: the test oracle.

A binary row ``r`` of :class:`~flotilla.solvers.base.QP` must end at one of its bounds,
``A_r x ∈ {lower_r, upper_r}``. Fixing every binary row to one of its bounds leaves a
convex QP; the MIQP optimum is the best of these QPs over all ``2^{n_b}`` choices. For the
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
        if 2 ** len(rows) > self.max_assignments:
            raise SolverError(
                f"enumerate: 2^{len(rows)} assignments exceed max_assignments = {self.max_assignments}"
            )
        self._rows = rows
        relaxed = QP(
            qp.H,
            qp.f,
            qp.lb,
            qp.ub,
            qp.A,
            None if qp.lower is None else np.array(qp.lower, float),
            None if qp.upper is None else np.array(qp.upper, float),
            qp.soc,
            None,
        )
        self._inner = make_solver(self.inner_name, **self.settings)
        self._inner.setup(relaxed)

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
        self._inner.update(
            f=f,
            lb=lb,
            ub=ub,
            lower=None if lower is None else np.array(qp.lower, float),
            upper=None if upper is None else np.array(qp.upper, float),
        )

    def solve(self) -> Solution:
        qp = self._require()
        t0 = time.perf_counter()
        rows = self._rows
        if rows.size == 0:
            sol = self._inner.solve()
            return Solution(sol.x, sol.status, sol.cost, time.perf_counter() - t0, 1)
        assert qp.lower is not None and qp.upper is not None
        lo0 = np.array(qp.lower, float)
        up0 = np.array(qp.upper, float)
        choices = []
        for r in rows:
            c = [v for v in (lo0[r], up0[r]) if np.isfinite(v)]
            choices.append(c)
        best: Solution | None = None
        solved = 0
        worst = SolveStatus.INFEASIBLE
        lo, up = lo0.copy(), up0.copy()
        for values in itertools.product(*choices):
            lo[rows] = values
            up[rows] = values
            self._inner.update(lower=lo, upper=up)
            sol = self._inner.solve()
            solved += 1
            if sol.status.ok:
                if best is None or sol.cost < best.cost - 1e-12:
                    best = sol
            elif sol.status is not SolveStatus.INFEASIBLE:
                worst = sol.status
        self._inner.update(lower=lo0, upper=up0)
        elapsed = time.perf_counter() - t0
        if best is None:
            return Solution(np.full(qp.n, np.nan), worst, float("nan"), elapsed, solved)
        return Solution(best.x, SolveStatus.OPTIMAL, best.cost, elapsed, solved)

    def __repr__(self) -> str:
        return f"EnumerateSolver(inner={self.inner_name!r}, binary_rows={len(getattr(self, '_rows', ()))})"


__all__ = ["EnumerateSolver"]
