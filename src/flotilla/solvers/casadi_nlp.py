"""CasADi + IPOPT: a parametric NLP, built once, solved per update with new parameters."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from flotilla.solvers.base import Array, Solution, SolveStatus

_SUCCESS = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}


class CasadiNLP:
    """``min_x J(x, p)  s.t.  lbx ≤ x ≤ ubx,  lbg ≤ g(x, p) ≤ ubg`` with IPOPT.

    Parameters
    ----------
    x : casadi.SX or MX
        Decision vector.
    p : casadi.SX or MX
        Parameter vector (changes per update).
    objective : casadi expression
    constraints : casadi expression, optional
    tol : float
        IPOPT's convergence tolerance.
    """

    def __init__(
        self, x: Any, p: Any, objective: Any, constraints: Any = None, tol: float = 1e-10
    ) -> None:
        import casadi as ca

        g = constraints if constraints is not None else ca.SX(0, 1)
        self.n = int(x.shape[0])
        self.ng = int(g.shape[0])
        opts: dict[str, Any] = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.tol": tol,
            "ipopt.acceptable_tol": tol * 10,
        }
        self._solver = ca.nlpsol(
            "flotilla_nlp", "ipopt", {"x": x, "p": p, "f": objective, "g": g}, opts
        )

    def solve(
        self,
        p: Array,
        x0: Array,
        lbx: Array,
        ubx: Array,
        lbg: Array | None = None,
        ubg: Array | None = None,
    ) -> Solution:
        """Solve for parameters ``p`` from the initial guess ``x0``."""
        lbg = np.full(self.ng, -np.inf) if lbg is None else lbg
        ubg = np.full(self.ng, np.inf) if ubg is None else ubg
        t0 = time.perf_counter()
        res = self._solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        elapsed = time.perf_counter() - t0
        stats = self._solver.stats()
        ret = str(stats.get("return_status", ""))
        if ret in _SUCCESS:
            status = SolveStatus.OPTIMAL
        elif "Infeasible" in ret:
            status = SolveStatus.INFEASIBLE
        elif "Maximum" in ret:
            status = SolveStatus.MAX_ITER
        else:
            status = SolveStatus.NUMERICAL
        x = np.asarray(res["x"], float).ravel()
        return Solution(x, status, float(res["f"]), elapsed, int(stats.get("iter_count", 0)))
