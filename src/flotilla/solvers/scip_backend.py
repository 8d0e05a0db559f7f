"""SCIP through PySCIPOpt: a general MIQP backend (branch and cut), the second opinion.

The QP is passed as a mixed-integer program with one convex quadratic constraint: the
objective ``½ xᵀ H x + fᵀ x`` becomes ``t + fᵀ x`` with ``t ≥ ½ xᵀ H x``. A binary row
``A_r x ∈ {lower_r, upper_r}`` becomes ``A_r x = lower_r + (upper_r − lower_r) β_r`` with a
binary ``β_r``, and a binary variable ``x_j ∈ {lb_j, ub_j}`` gets
``x_j = lb_j + (ub_j − lb_j) β_j``. The model is built once in :meth:`SCIPSolver.setup`; an update changes
the sides of the rows, the bounds and the objective in place (after freeing SCIP's
transformed problem), as the shared interface requires.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from flotilla.solvers.base import QP, Array, QPSolver, Solution, SolveStatus

_STATUS = {
    "optimal": SolveStatus.OPTIMAL,
    "infeasible": SolveStatus.INFEASIBLE,
    "unbounded": SolveStatus.UNBOUNDED,
    "inforunbd": SolveStatus.INFEASIBLE,
    "timelimit": SolveStatus.MAX_ITER,
    "nodelimit": SolveStatus.MAX_ITER,
    "totalnodelimit": SolveStatus.MAX_ITER,
    "stallnodelimit": SolveStatus.MAX_ITER,
    "gaplimit": SolveStatus.INACCURATE,
    "sollimit": SolveStatus.INACCURATE,
    "bestsollimit": SolveStatus.INACCURATE,
    "memlimit": SolveStatus.ERROR,
    "userinterrupt": SolveStatus.ERROR,
}

#: SCIP parameters set unless overridden: an exact optimum, tight feasibility, quiet.
DEFAULTS: dict[str, Any] = {
    "limits/gap": 0.0,
    "limits/absgap": 1e-10,
    "numerics/feastol": 1e-9,
    "numerics/dualfeastol": 1e-7,
    "display/verblevel": 0,
}


def _side(v: float) -> float | None:
    return None if not np.isfinite(v) or abs(v) >= 1e20 else float(v)


class SCIPSolver(QPSolver):
    """MIQP (and QP) through a reused ``pyscipopt.Model``.

    Parameters
    ----------
    **settings
        SCIP parameters by name, e.g. ``{"limits/time": 10.0}`` passed as
        ``SCIPSolver(**{"limits/time": 10.0})`` (see :data:`DEFAULTS`); ``threads`` is
        not used.
    """

    name = "scip"
    supports_binary = True

    def __init__(self, **settings: Any) -> None:
        super().__init__(**settings)
        import pyscipopt

        self._scip = pyscipopt

    def _setup(self, qp: QP) -> None:
        scip = self._scip
        m = scip.Model()
        m.hideOutput()
        for k, v in {**DEFAULTS, **self.settings}.items():
            m.setParam(k, v)
        n = qp.n
        H = np.asarray(qp.H.toarray() if hasattr(qp.H, "toarray") else qp.H, float)
        A = (
            np.zeros((0, n))
            if qp.A is None
            else np.asarray(qp.A.toarray() if hasattr(qp.A, "toarray") else qp.A, float)
        )
        x = [
            m.addVar(f"x{i}", vtype="C", lb=_side(qp.lb[i]), ub=_side(qp.ub[i]), obj=float(qp.f[i]))
            for i in range(n)
        ]
        t = m.addVar("t", vtype="C", lb=None, ub=None, obj=1.0)
        quad = scip.quicksum(
            0.5 * H[i, j] * x[i] * x[j] for i in range(n) for j in range(n) if H[i, j] != 0.0
        )
        m.addCons(quad <= t, name="epigraph")
        binary = np.zeros(A.shape[0], bool) if qp.binary is None else np.asarray(qp.binary, bool)
        lower = np.full(A.shape[0], -np.inf) if qp.lower is None else np.asarray(qp.lower, float)
        upper = np.full(A.shape[0], np.inf) if qp.upper is None else np.asarray(qp.upper, float)
        rows: list[Any] = []
        betas: dict[int, Any] = {}
        for r in range(A.shape[0]):
            expr = scip.quicksum(float(A[r, i]) * x[i] for i in np.flatnonzero(A[r]))
            if binary[r]:
                b = m.addVar(f"b{r}", vtype="B")
                betas[r] = b
                lo, up = float(lower[r]), float(upper[r])
                rows.append(
                    m.addCons(expr - (up - lo) * b == lo, name=f"r{r}", modifiable=False)
                )
            else:
                rows.append(m.addCons(expr >= 0.0, name=f"r{r}"))
        # a binary variable x_j ∈ {lb_j, ub_j}: x_j − (ub_j − lb_j) β_j = lb_j
        bvars = (
            np.zeros(n, bool) if qp.binary_vars is None else np.asarray(qp.binary_vars, bool)
        )
        self._bvar: dict[int, tuple[Any, Any]] = {}
        for j in np.flatnonzero(bvars):
            b = m.addVar(f"bv{j}", vtype="B")
            cons = m.addCons(x[j] - b == 0.0, name=f"bv{j}")
            self._bvar[int(j)] = (cons, b)
        self._m, self._x, self._t, self._rows, self._betas = m, x, t, rows, betas
        self._binary = binary
        self._set_sides(qp)
        self._set_binary_vars(qp)

    def _set_binary_vars(self, qp: QP) -> None:
        m = self._m
        for j, (cons, b) in self._bvar.items():
            lo, up = float(qp.lb[j]), float(qp.ub[j])
            m.chgCoefLinear(cons, b, -(up - lo))
            m.chgLhs(cons, lo)
            m.chgRhs(cons, lo)

    def _set_sides(self, qp: QP) -> None:
        m = self._m
        if qp.A is None:
            return
        assert qp.lower is not None and qp.upper is not None
        for r, cons in enumerate(self._rows):
            lo, up = float(qp.lower[r]), float(qp.upper[r])
            if self._binary[r]:
                # A_r x − (up − lo) β = lo
                m.chgCoefLinear(cons, self._betas[r], -(up - lo))
                m.chgLhs(cons, lo)
                m.chgRhs(cons, lo)
            else:
                m.chgLhs(cons, _side(lo))
                m.chgRhs(cons, _side(up))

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
        m = self._m
        m.freeTransform()
        if f is not None:
            lin = self._scip.quicksum(float(qp.f[i]) * v for i, v in enumerate(self._x))
            m.setObjective(self._t + lin, "minimize")
        if lb is not None or ub is not None:
            for i, v in enumerate(self._x):
                m.chgVarLb(v, _side(qp.lb[i]))
                m.chgVarUb(v, _side(qp.ub[i]))
            self._set_binary_vars(qp)
        if lower is not None or upper is not None:
            self._set_sides(qp)

    def solve(self) -> Solution:
        qp = self._require()
        m = self._m
        t0 = time.perf_counter()
        m.optimize()
        elapsed = time.perf_counter() - t0
        status = _STATUS.get(str(m.getStatus()), SolveStatus.ERROR)
        if status.ok and m.getNSols() > 0:
            x = np.array([m.getVal(v) for v in self._x], float)
            cost = qp.objective(x)
        else:
            if status.ok:
                status = SolveStatus.ERROR
            x = np.full(qp.n, np.nan)
            cost = float("nan")
        iters = int(m.getNNodes())
        m.freeTransform()
        return Solution(x, status, cost, elapsed, iters)

    def __repr__(self) -> str:
        return f"SCIPSolver(n={self.qp.n if self.qp else '?'})"


__all__ = ["SCIPSolver"]
