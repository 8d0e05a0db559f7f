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

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from flotilla.models.base import Array
from flotilla.models.discretize import zoh_cost


@dataclass(frozen=True)
class TerminalIngredients:
    """Terminal feedback ``u = K e`` and the Riccati weight ``P``.

    Parameters
    ----------
    K : ndarray, shape (m, n)
    P_riccati : ndarray, shape (n, n)
        Infinite-horizon cost-to-go of the ZOH problem under ``K``.
    Ad, Bd : ndarray
        ZOH matrices of the error dynamics.
    """

    K: Array
    P_riccati: Array
    Ad: Array
    Bd: Array


def terminal_ingredients(A: Array, B: Array, Q: Array, R: Array, dt: float) -> TerminalIngredients:
    """Discrete LQR of the exactly discretized error dynamics ``e' = A e + B u``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    Q : ndarray, shape (n, n)
    R : ndarray, shape (m, m)
    dt : float
        Hold interval, s.
    """
    Ad, Bd, Qd, Md, Rd = zoh_cost(A, B, Q, R, dt)
    P = solve_discrete_are(Ad, Bd, Qd, Rd, s=Md)
    P = 0.5 * (P + P.T)
    K = -np.linalg.solve(Rd + Bd.T @ P @ Bd, Bd.T @ P @ Ad + Md.T)
    return TerminalIngredients(K, P, Ad, Bd)


def lyapunov_residual(
    ti: TerminalIngredients, A: Array, B: Array, Q: Array, R: Array, dt: float
) -> Array:
    """Residual of the discrete Lyapunov equation for ``(K, P)``; zero for the Riccati ``P``."""
    _, _, Qd, Md, Rd = zoh_cost(A, B, Q, R, dt)
    Acl = ti.Ad + ti.Bd @ ti.K
    stage = Qd + Md @ ti.K + ti.K.T @ Md.T + ti.K.T @ Rd @ ti.K
    return Acl.T @ ti.P_riccati @ Acl - ti.P_riccati + stage
