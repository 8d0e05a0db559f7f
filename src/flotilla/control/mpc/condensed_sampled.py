"""Condensed QP of a sampled-cost linear MPC with a control horizon (move blocking).

For discrete dynamics ``z_{j+1} = Ad z_j + Bd u_j`` the cost over a prediction
horizon ``p`` with a control horizon ``c ≤ p`` is (Kamel & Zhang 2015)::

    J = Σ_{j=1..p} z_jᵀ Q z_j + Σ_{j=0..c−1} u_jᵀ R u_j        (u_j = u_{c−1} for j ≥ c)

optionally with a terminal weight ``P`` in place of ``Q`` on ``z_p``. With
``U = (u_0, …, u_{c−1})`` the predicted states are ``Z = Φ z_0 + Γ U`` and

    J = ½ Uᵀ H U + (F z_0)ᵀ U + z_0ᵀ K z_0

Everything but ``F z_0`` is built once; per update a controller forms one
matrix-vector product and hands the vector to a QP backend set up once
(:func:`flotilla.solvers.make_solver`).
"""

from __future__ import annotations

import numpy as np

from flotilla.models.base import Array


def move_blocking(p: int, c: int, m: int) -> Array:
    """The map from ``c`` free inputs to ``p`` held ones (``u_j = u_{min(j, c−1)}``).

    Returns
    -------
    ndarray, shape (p m, c m)

    Examples
    --------
    >>> move_blocking(3, 2, 1).tolist()
    [[1.0, 0.0], [0.0, 1.0], [0.0, 1.0]]
    """
    if not 1 <= c <= p:
        raise ValueError(f"need 1 <= c <= p, got c = {c}, p = {p}")
    M = np.zeros((p * m, c * m))
    for j in range(p):
        k = min(j, c - 1)
        M[j * m : (j + 1) * m, k * m : (k + 1) * m] = np.eye(m)
    return M


class SampledCondensedProblem:
    """The condensed quadratic form of a sampled-cost MPC (see the module docstring).

    Parameters
    ----------
    Ad : ndarray, shape (n, n)
    Bd : ndarray, shape (n, m)
    Q : ndarray, shape (n, n)
        Weight on each predicted state ``z_1 … z_p`` (``z_1 … z_{p−1}`` with ``P``).
    R : ndarray, shape (m, m)
        Weight on each free input ``u_0 … u_{c−1}``.
    p : int
        Prediction horizon (steps).
    c : int
        Control horizon (steps), ``1 ≤ c ≤ p``.
    P : ndarray, shape (n, n), optional
        Terminal weight on ``z_p`` (replaces ``Q`` there).

    Attributes
    ----------
    H : ndarray, shape (c m, c m)
    F : ndarray, shape (c m, n)
        ``f = F z_0``.
    K : ndarray, shape (n, n)
        Constant term ``z_0ᵀ K z_0``.
    Phi : ndarray, shape (p n, n)
    Gamma : ndarray, shape (p n, c m)
        ``(z_1, …, z_p) = Phi z_0 + Gamma U``.
    """

    def __init__(
        self,
        Ad: Array,
        Bd: Array,
        Q: Array,
        R: Array,
        p: int,
        c: int,
        P: Array | None = None,
    ) -> None:
        Ad, Bd = np.asarray(Ad, float), np.asarray(Bd, float)
        n, m = Bd.shape
        self.n, self.m, self.p, self.c = n, m, int(p), int(c)
        Mb = move_blocking(self.p, self.c, m)
        Phi = np.zeros((p * n, n))
        G = np.zeros((p * n, p * m))
        Ak = np.eye(n)
        powers = [Ak]
        for j in range(p):
            Ak = Ad @ Ak
            powers.append(Ak)
            Phi[j * n : (j + 1) * n] = Ak
        for i in range(p):
            for j in range(i + 1):
                G[i * n : (i + 1) * n, j * m : (j + 1) * m] = powers[i - j] @ Bd
        self.Phi = Phi
        self.Gamma = G @ Mb
        Qbar = np.zeros((p * n, p * n))
        for j in range(p):
            W = P if (P is not None and j == p - 1) else Q
            Qbar[j * n : (j + 1) * n, j * n : (j + 1) * n] = W
        Rbar = np.kron(np.eye(self.c), np.asarray(R, float))
        H = 2.0 * (self.Gamma.T @ Qbar @ self.Gamma + Rbar)
        self.H = 0.5 * (H + H.T)
        self.F = 2.0 * self.Gamma.T @ Qbar @ Phi
        self.K = Phi.T @ Qbar @ Phi
        self.Q, self.R = np.asarray(Q, float), np.asarray(R, float)
        self.P = None if P is None else np.asarray(P, float)
        self.Ad, self.Bd = Ad, Bd

    @property
    def nu(self) -> int:
        """Number of decision variables ``c m``."""
        return self.c * self.m

    def cost(self, U: Array, z0: Array) -> float:
        """``J`` of inputs ``U`` (flat, ``c m``) from ``z0``."""
        U, z0 = np.asarray(U, float), np.asarray(z0, float)
        return float(0.5 * U @ (self.H @ U) + (self.F @ z0) @ U + z0 @ (self.K @ z0))

    def states(self, U: Array, z0: Array) -> Array:
        """Predicted ``z_0 … z_p``, shape (p + 1, n)."""
        z = self.Phi @ np.asarray(z0, float) + self.Gamma @ np.asarray(U, float)
        return np.vstack([np.asarray(z0, float)[None, :], z.reshape(self.p, self.n)])

    def terminal_map(self) -> tuple[Array, Array]:
        """``(Φ_p, Γ_p)`` with ``z_p = Φ_p z_0 + Γ_p U``."""
        n = self.n
        return self.Phi[-n:].copy(), self.Gamma[-n:].copy()


__all__ = ["SampledCondensedProblem", "move_blocking"]
