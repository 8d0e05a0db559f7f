"""Terminal ingredients: the terminal feedback K, the terminal weight P, and Ω(ε).

The paper states the conditions in continuous time,
``(A + BK)ᵀ P + P (A + BK) ≤ −(Q + Kᵀ R K)``. Our controllers hold inputs over each
update period δ, so the terminal feedback is the discrete LQR gain of the exactly
discretized problem (dynamics and running cost under the ZOH), and the consistent
terminal weight is its Riccati solution, which satisfies the discrete Lyapunov
equation of the closed loop with equality::

    (Ad + Bd K)ᵀ P (Ad + Bd K) − P = −(Qd + 2 Md K + Kᵀ Rd K)    (symmetrized)

``P = I`` as printed in the paper does not satisfy the condition for a double
integrator; both are offered (``terminal_cost = "paper"`` or ``"riccati"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from flotilla.models.base import Array
from flotilla.models.discretize import zoh_cost


@dataclass(frozen=True)
class TerminalIngredients:
    """Terminal feedback ``u = K e``, terminal weight ``P`` and the admissible level ``ε``.

    Parameters
    ----------
    K : ndarray, shape (m, n)
    P : ndarray, shape (n, n)
        The discrete Riccati solution: the infinite-horizon cost-to-go under ``K``.
    Ad, Bd : ndarray
        The discrete error dynamics ``e⁺ = Ad e + Bd u`` the LQR is of.
    epsilon : float
        ``Ω(ε) = {eᵀ P e ≤ ε}``, the largest level set on which every ``|K_i e| ≤ u_max``
        (``inf`` without a bound).
    """

    K: Array
    P: Array
    Ad: Array
    Bd: Array
    epsilon: float = math.inf

    @property
    def P_riccati(self) -> Array:
        """Same as :attr:`P` (its name before the DARE helpers were merged)."""
        return self.P


def discrete_terminal(
    Ad: Array,
    Bd: Array,
    Q: Array,
    R: Array,
    u_max: float | None = None,
    M: Array | None = None,
) -> TerminalIngredients:
    """The discrete LQR of ``e⁺ = Ad e + Bd u``, stage cost ``eᵀQe + 2eᵀMu + uᵀRu``: the one DARE of flotilla.

    Parameters
    ----------
    Ad : ndarray, shape (n, n)
    Bd : ndarray, shape (n, m)
    Q : ndarray, shape (n, n)
    R : ndarray, shape (m, m)
    u_max : float, optional
        Bound on every input component; sets :attr:`TerminalIngredients.epsilon`.
    M : ndarray, shape (n, m), optional
        Cross weight (zero by default).

    Examples
    --------
    >>> ti = discrete_terminal(np.eye(1), np.eye(1), np.eye(1), np.eye(1), u_max=1.0)
    >>> round(float(ti.P[0, 0]), 6), round(float(ti.K[0, 0]), 6)  # P = (1 + √5)/2, K = −P/(1 + P)
    (1.618034, -0.618034)
    """
    P = solve_discrete_are(Ad, Bd, Q, R, s=M)
    P = 0.5 * (P + P.T)
    cross = Bd.T @ P @ Ad if M is None else Bd.T @ P @ Ad + M.T
    K = -np.linalg.solve(R + Bd.T @ P @ Bd, cross)
    if u_max is None:
        eps = math.inf
    else:
        Pinv = np.linalg.inv(P)
        eps = float(min(u_max**2 / (k @ Pinv @ k) for k in K))
    return TerminalIngredients(K, P, Ad, Bd, eps)


def terminal_ingredients(
    A: Array, B: Array, Q: Array, R: Array, dt: float, u_max: float | None = None
) -> TerminalIngredients:
    """Discrete LQR of the exactly discretized error dynamics ``ė = A e + B u`` (input held over ``dt``).

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    Q : ndarray, shape (n, n)
    R : ndarray, shape (m, m)
    dt : float
        Hold interval, s.
    u_max : float, optional
        See :func:`discrete_terminal`.
    """
    Ad, Bd, Qd, Md, Rd = zoh_cost(A, B, Q, R, dt)
    return discrete_terminal(Ad, Bd, Qd, Rd, u_max, Md)


def lyapunov_residual(
    ti: TerminalIngredients, A: Array, B: Array, Q: Array, R: Array, dt: float
) -> Array:
    """Residual of the discrete Lyapunov equation for ``(K, P)``; zero for the Riccati ``P``."""
    _, _, Qd, Md, Rd = zoh_cost(A, B, Q, R, dt)
    Acl = ti.Ad + ti.Bd @ ti.K
    stage = Qd + Md @ ti.K + ti.K.T @ Md.T + ti.K.T @ Rd @ ti.K
    return Acl.T @ ti.P @ Acl - ti.P + stage
