"""The local mixed-integer QP of one Fukushima follower, set up once and updated per solve: :class:`LocalMIQP`.

See :mod:`flotilla.control.fukushima.controller` for the problem and its encodings.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from flotilla.control.fukushima.settings import FukushimaSettings
from flotilla.models.base import Array
from flotilla.models.offset_point import error_model
from flotilla.solvers.base import QP, QPSolver, SolveStatus, make_solver, solver_defaults

#: per disjunct m: (sign s_m, axis c_m); the row is s_m Δ_c(k) ≥ ψ
_DISJUNCTS = ((1.0, 0), (-1.0, 0), (1.0, 1), (-1.0, 1))
#: ``encoding = "log"``: row m is relaxed by Ψ (coef_m · (b₁, b₂) + const_m)
_LOG_COEF = np.array([[1.0, 1.0], [-1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
_LOG_CONST = np.array([0.0, 1.0, 1.0, 2.0])


@dataclass(frozen=True)
class MIQPSolution:
    """One solve of :class:`LocalMIQP`.

    Parameters
    ----------
    w : ndarray, shape (N, 2)
        Optimal inputs (NaN when not ``status.ok``), m/s.
    status : SolveStatus
    cost : float
        ``δ Σ_k w_kᵀ R w_k`` (= ``∫ wᵀ R w``), without the binaries' ε.
    time : float
        Backend wall time, s.
    iterations : int
        Backend's count (DAQP: active-set iterations over the tree; SCIP: nodes;
        enumerate: QPs solved).
    binaries : ndarray
        The binaries' values.
    """

    w: Array
    status: SolveStatus
    cost: float
    time: float
    iterations: int
    binaries: Array


class LocalMIQP:
    """The local problem of one follower against ``n_others`` others, built once.

    Parameters
    ----------
    settings : FukushimaSettings
    n_others : int
        Number of other followers (0, or with ``collision = False``: a plain QP).

    Notes
    -----
    Variables ``x = (w_0x, w_0y, …, w_{N−1,y}, binaries)``; rows (in this order): the
    path bound (2N), the terminal bound (2), the big-M rows (4 per step and other
    follower, step-major) and, for ``encoding = "paper"``, one ``Σ k ≤ 3`` row per step
    and other follower. The binaries are variables with bounds [0, 1] marked in
    ``QP.binary_vars`` (DAQP branches on simple bounds far more robustly than on rows).
    """

    def __init__(self, settings: FukushimaSettings, n_others: int) -> None:
        s = settings
        self.settings = s
        N = s.horizon
        self.N = N
        self.J = n_others if s.collision else 0
        self.a, self.b = error_model(s.lam, s.update_period)
        a, b = self.a, self.b
        self.group = 4 if s.encoding == "paper" else 2
        nw = 2 * N
        nb = N * self.J * self.group
        n = nw + nb
        self.nw, self.nb, self.n = nw, nb, n
        # e(k) = a^k e0 + Γ[k−1] w_c, k = 1..N, per axis
        self.phi = a ** np.arange(1, N + 1)
        Gam = np.zeros((N, N))
        for k in range(1, N + 1):
            for j in range(k):
                Gam[k - 1, j] = a ** (k - 1 - j) * b
        E = np.zeros((N, 2, n))  # E[k−1, c] @ x = e_c(k) − a^k e0_c
        for c in range(2):
            E[:, c, c:nw:2] = Gam
        self.E = E
        rows: list[Array] = [E.reshape(2 * N, n), E[N - 1]]
        n_col = 4 * N * self.J
        C = np.zeros((N, self.J, 4, n))
        for k in range(N):
            for j in range(self.J):
                base = nw + (k * self.J + j) * self.group
                for m, (sgn, c) in enumerate(_DISJUNCTS):
                    C[k, j, m] = sgn * E[k, c]
                    if s.encoding == "paper":
                        C[k, j, m, base + m] = s.big_m
                    else:
                        C[k, j, m, base : base + 2] = s.big_m * _LOG_COEF[m]
        rows.append(C.reshape(n_col, n))
        n_sum = N * self.J if s.encoding == "paper" else 0
        S = np.zeros((n_sum, n))
        for g in range(n_sum):
            S[g, nw + 4 * g : nw + 4 * g + 4] = 1.0
        rows.append(S)
        A = np.vstack(rows)
        self.m = A.shape[0]
        self._sl = {
            "path": slice(0, 2 * N),
            "terminal": slice(2 * N, 2 * N + 2),
            "collision": slice(2 * N + 2, 2 * N + 2 + n_col),
            "sum": slice(2 * N + 2 + n_col, self.m),
        }
        lower = np.full(self.m, -np.inf)
        upper = np.full(self.m, np.inf)
        upper[self._sl["sum"]] = 3.0
        binary_vars = np.zeros(n, dtype=bool)
        binary_vars[nw:] = True
        H = np.zeros((n, n))
        Rd = 2.0 * s.update_period * np.asarray(s.R, float)
        for k in range(N):
            H[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = Rd
        H[nw:, nw:] = 2.0 * s.binary_weight * np.eye(nb)
        wm = math.inf if s.w_max is None else float(s.w_max)
        lb = np.concatenate([np.full(nw, -wm), np.zeros(nb)])
        ub = np.concatenate([np.full(nw, wm), np.ones(nb)])
        self.qp = QP(
            H, np.zeros(n), lb, ub, A, lower, upper, binary_vars=binary_vars if nb else None
        )
        self._lower = lower
        self._upper = upper
        # constant part of the collision rows' lower bounds: ψ − Ψ const_m
        const = np.full(4, s.psi)
        if s.encoding == "log":
            const = s.psi - s.big_m * _LOG_CONST
        self._col_const = const
        self._sign = np.array([d[0] for d in _DISJUNCTS])
        self._axis = np.array([d[1] for d in _DISJUNCTS])
        name = s.solver
        self.solver: QPSolver = make_solver(name, **{**solver_defaults(name), **s.solver_settings})
        self.solver.setup(self.qp)

    def bounds(
        self, e0: Array, z_ref: Array, others: Sequence[Array | None]
    ) -> tuple[Array, Array]:
        """Row bounds for one update.

        Parameters
        ----------
        e0 : ndarray, shape (2,)
            Measured error of the offset point, m.
        z_ref : ndarray, shape (N, 2)
            Reference of the offset point at ``t_1 … t_N``, m.
        others : sequence of (ndarray, shape (N, 2)) or None
            Each other follower's predicted offset point at ``t_1 … t_N`` (None: unknown,
            its rows are dropped).

        Returns
        -------
        lower, upper : ndarray, shape (m,)
        """
        s = self.settings
        N = self.N
        free = self.phi[:, None] * np.asarray(e0, float)[None, :]  # (N, 2)
        lower, upper = self._lower, self._upper
        lower[self._sl["path"]] = (-s.eta - free).ravel()
        upper[self._sl["path"]] = (s.eta - free).ravel()
        eT = s.eta_terminal
        lower[self._sl["terminal"]] = -eT - free[N - 1]
        upper[self._sl["terminal"]] = eT - free[N - 1]
        if self.J:
            low = np.empty((N, self.J, 4))
            zf = np.asarray(z_ref, float) + free  # z_i(k) − Γ w
            for j, zj in enumerate(others):
                if zj is None:
                    low[:, j, :] = -np.inf
                    continue
                delta = zf - np.asarray(zj, float)  # (N, 2)
                low[:, j, :] = self._col_const - self._sign * delta[:, self._axis]
            lower[self._sl["collision"]] = low.ravel()
        return lower, upper

    def solve(self, e0: Array, z_ref: Array, others: Sequence[Array | None]) -> MIQPSolution:
        """Update the bounds and solve (see :meth:`bounds` for the arguments)."""
        lower, upper = self.bounds(e0, z_ref, others)
        self.solver.update(lower=lower, upper=upper)
        sol = self.solver.solve()
        return self._solution(sol)

    def _solution(self, sol: Any) -> MIQPSolution:
        nw = self.nw
        if not sol.status.ok:
            return MIQPSolution(
                np.full((self.N, 2), np.nan), sol.status, math.nan, sol.time, sol.iterations,
                np.full(self.nb, np.nan),
            )  # fmt: skip
        w = np.asarray(sol.x[:nw], float).reshape(self.N, 2)
        R = np.asarray(self.settings.R, float)
        cost = float(self.settings.update_period * np.einsum("ki,ij,kj->", w, R, w))
        return MIQPSolution(w, sol.status, cost, sol.time, sol.iterations, sol.x[nw:].copy())

    def predict(self, e0: Array, w: Array) -> Array:
        """Errors ``e(t_1) … e(t_N)`` under ``w`` (N, 2), shape (N, 2)."""
        x = np.zeros(self.n)
        x[: self.nw] = np.asarray(w, float).ravel()
        return self.phi[:, None] * np.asarray(e0, float)[None, :] + self.E[:, :, :] @ x


__all__ = ["LocalMIQP", "MIQPSolution"]
