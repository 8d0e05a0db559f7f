"""Discretization and integration: the one place where continuous time becomes discrete.

Linear models are discretized exactly under a zero-order hold (matrix exponential),
and so is the integral of a quadratic running cost (Van Loan, 1978). Nonlinear
models are integrated with classical RK4.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

Array = NDArray[np.float64]


def zoh(A: Array, B: Array, dt: float) -> tuple[Array, Array]:
    """Exact zero-order-hold discretization of ``x' = A x + B u``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    dt : float
        Sample time, seconds.

    Returns
    -------
    Ad : ndarray, shape (n, n)
        ``expm(A dt)``.
    Bd : ndarray, shape (n, m)
        ``∫_0^dt expm(A s) ds B``.

    Examples
    --------
    >>> import numpy as np
    >>> Ad, Bd = zoh(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), 0.5)
    >>> Ad.round(6).tolist(), Bd.round(6).ravel().tolist()
    ([[1.0, 0.5], [0.0, 1.0]], [0.125, 0.5])
    """
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A * dt
    M[:n, n:] = B * dt
    E = expm(M)
    return E[:n, :n].copy(), E[:n, n:].copy()


def zoh_cost(
    A: Array, B: Array, Q: Array, R: Array, dt: float
) -> tuple[Array, Array, Array, Array, Array]:
    """Exact discretization of dynamics and of a quadratic running cost under a ZOH.

    For ``x' = A x + B u`` with ``u`` constant over ``[0, dt]``,
    ``∫_0^dt x(s)ᵀ Q x(s) + uᵀ R u ds = x0ᵀ Qd x0 + 2 x0ᵀ Md u + uᵀ Rd u``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    Q : ndarray, shape (n, n)
        State weight (symmetric, positive semidefinite).
    R : ndarray, shape (m, m)
        Input weight (symmetric, positive semidefinite).
    dt : float
        Sample time, seconds.

    Returns
    -------
    Ad, Bd : ndarray
        As :func:`zoh`.
    Qd : ndarray, shape (n, n)
    Md : ndarray, shape (n, m)
    Rd : ndarray, shape (m, m)

    Notes
    -----
    Van Loan, "Computing integrals involving the matrix exponential", IEEE TAC 23(3), 1978:
    with ``F = [[-Acᵀ, W], [0, Ac]] dt`` and ``Ac = [[A, B], [0, 0]]``, ``W = diag(Q, R)``,
    ``expm(F) = [[., F12], [0, F22]]`` and the integral is ``F22ᵀ F12``.
    """
    n, m = B.shape
    k = n + m
    Ac = np.zeros((k, k))
    Ac[:n, :n] = A
    Ac[:n, n:] = B
    W = np.zeros((k, k))
    W[:n, :n] = Q
    W[n:, n:] = R
    F = np.zeros((2 * k, 2 * k))
    F[:k, :k] = -Ac.T * dt
    F[:k, k:] = W * dt
    F[k:, k:] = Ac * dt
    E = expm(F)
    Phi = E[k:, k:]
    G = Phi.T @ E[:k, k:]
    G = 0.5 * (G + G.T)
    return (
        Phi[:n, :n].copy(),
        Phi[:n, n:].copy(),
        G[:n, :n].copy(),
        G[:n, n:].copy(),
        G[n:, n:].copy(),
    )


def rk4_step(
    f: Callable[[Array, Array], Array], x: Array, u: Array, dt: float, substeps: int = 1
) -> Array:
    """Integrate ``x' = f(x, u)`` over ``dt`` with ``u`` held constant, by classical RK4.

    Parameters
    ----------
    f : callable
        ``f(x, u) -> x'``; may be vectorized over leading axes of ``x`` and ``u``.
    x : ndarray, shape (..., n)
    u : ndarray, shape (..., m)
    dt : float
        Interval, seconds.
    substeps : int
        Number of equal RK4 steps in ``dt``.

    Returns
    -------
    ndarray, shape (..., n)
    """
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def euler(A: Array, B: Array, dt: float) -> tuple[Array, Array]:
    """Forward-Euler discretization of ``x' = A x + B u``: ``(I + A dt, B dt)``.

    The approximation some papers use (e.g. Kamel & Zhang 2015); :func:`zoh` is exact.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    dt : float
        Sample time, seconds.

    Examples
    --------
    >>> import numpy as np
    >>> Ad, Bd = euler(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), 0.5)
    >>> Ad.tolist(), Bd.ravel().tolist()
    ([[1.0, 0.5], [0.0, 1.0]], [0.0, 0.5])
    """
    A = np.asarray(A, float)
    return np.eye(A.shape[0]) + A * dt, np.asarray(B, float) * dt
