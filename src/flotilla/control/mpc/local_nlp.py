"""The same local problem as :mod:`flotilla.control.mpc.condensed`, as an NLP for CasADi/IPOPT.

Built from the vehicle model's CasADi expression and integrated with RK4 (the
dynamics and the running cost as a quadrature state), it does not share a line
of algebra with the condensed QP; for linear models the two must agree, which
is what the tests check. For nonlinear models it is the only path.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flotilla.control.mpc.prediction import PredictionModel
from flotilla.models.base import Array
from flotilla.solvers.base import Solution
from flotilla.solvers.casadi_nlp import CasadiNLP


class LocalNLP:
    """Parametric NLP of a local problem (see the module docstring).

    Parameters
    ----------
    pm : PredictionModel
    Q, R, P : ndarray
        Running error weight, input weight, terminal weight.
    dt : float
        Interval, s.
    N : int
        Intervals in the horizon.
    terminal_epsilon : float, optional
        If given, the terminal constraint ``‖e_N‖²_P ≤ ε``.
    substeps : int
        RK4 steps per interval.
    """

    def __init__(
        self,
        pm: PredictionModel,
        Q: Array,
        R: Array,
        P: Array,
        dt: float,
        N: int,
        terminal_epsilon: float | None = None,
        substeps: int = 20,
    ) -> None:
        import casadi as ca

        self.pm, self.N = pm, N
        nz, ne, m, mw = pm.nz, pm.ne, pm.m, pm.mw
        U = ca.SX.sym("U", N * m)
        z0 = ca.SX.sym("z0", nz)
        c = ca.SX.sym("c", (N + 1) * ne)
        w = ca.SX.sym("w", max(N * mw, 0))
        Cm, Qm, Rm, Pm = (ca.DM(np.asarray(a, float)) for a in (pm.C, Q, R, P))
        h = dt / substeps
        z = z0
        J: Any = 0
        for k in range(N):
            uk = U[k * m : (k + 1) * m]
            wk = w[k * mw : (k + 1) * mw] if mw else ca.SX(0, 1)
            ck = c[k * ne : (k + 1) * ne]

            def rhs(zz: Any, cc: Any, uk: Any = uk, wk: Any = wk) -> tuple[Any, Any, Any]:
                e = ca.mtimes(Cm, zz) - cc
                return (
                    pm.f_casadi(zz, uk, wk),
                    pm.ref_casadi(cc),
                    ca.mtimes([e.T, Qm, e]) + ca.mtimes([uk.T, Rm, uk]),
                )

            for _ in range(substeps):
                k1 = rhs(z, ck)
                k2 = rhs(z + 0.5 * h * k1[0], ck + 0.5 * h * k1[1])
                k3 = rhs(z + 0.5 * h * k2[0], ck + 0.5 * h * k2[1])
                k4 = rhs(z + h * k3[0], ck + h * k3[1])
                z = z + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
                ck = ck + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
                J = J + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        eN = ca.mtimes(Cm, z) - c[N * ne :]
        terminal = ca.mtimes([eN.T, Pm, eN])
        J = J + terminal
        g = terminal if terminal_epsilon is not None else None
        self._eps = terminal_epsilon
        p = ca.vertcat(z0, c, w)
        self._nlp = CasadiNLP(U, p, J, g)

    def solve(
        self, z0: Array, c: Array, w: Array | None, lb: Array, ub: Array, guess: Array | None = None
    ) -> Solution:
        """Solve for initial state ``z0``, references ``c`` (N+1, ne), neighbour inputs ``w`` (N, mw)."""
        parts = [np.ravel(z0), np.ravel(c)]
        if self.pm.mw:
            assert w is not None
            parts.append(np.ravel(w))
        p = np.concatenate(parts)
        x0 = np.zeros(self.N * self.pm.m) if guess is None else guess
        x0 = np.clip(x0, lb, ub)
        if self._eps is None:
            return self._nlp.solve(p, x0, lb, ub)
        return self._nlp.solve(p, x0, lb, ub, np.array([-np.inf]), np.array([self._eps]))
