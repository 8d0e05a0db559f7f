"""The vehicle-model interface.

A model is a pure description of dynamics ``x' = f(x, u)``: it holds no state and
no integrator. Linear models also expose ``A`` and ``B`` (and so their exact
discretization); every model exposes a CasADi expression of ``f`` for the NLP path.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flotilla.models.discretize import zoh

Array = NDArray[np.float64]


class VehicleModel(ABC):
    """Continuous-time vehicle dynamics ``x' = f(x, u)``.

    Implementers set :attr:`state_names`, :attr:`input_names` and
    :attr:`position_indices`, and implement :meth:`f` (NumPy, vectorized over
    leading axes) and :meth:`f_casadi` (the same expression on CasADi symbols).
    """

    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    position_indices: tuple[int, ...]
    velocity_indices: tuple[int, ...] = ()
    linear: bool = False

    @property
    def n_x(self) -> int:
        """Number of states."""
        return len(self.state_names)

    @property
    def n_u(self) -> int:
        """Number of inputs."""
        return len(self.input_names)

    @property
    def dimension(self) -> int:
        """Number of spatial dimensions (1, 2 or 3)."""
        return len(self.position_indices)

    @abstractmethod
    def f(self, x: Array, u: Array) -> Array:
        """State derivative.

        Parameters
        ----------
        x : ndarray, shape (..., n_x)
        u : ndarray, shape (..., n_u)

        Returns
        -------
        ndarray, shape (..., n_x)
        """

    @abstractmethod
    def f_casadi(self, x: Any, u: Any) -> Any:
        """State derivative as a CasADi expression of symbols ``x`` (n_x) and ``u`` (n_u)."""

    def linearize(self, x: Array, u: Array) -> tuple[Array, Array]:
        """Jacobians ``(∂f/∂x, ∂f/∂u)`` at ``(x, u)`` by central differences.

        Linear models override this with their exact matrices.
        """
        x = np.asarray(x, float)
        u = np.asarray(u, float)
        h = 1e-6
        A = np.empty((self.n_x, self.n_x))
        B = np.empty((self.n_x, self.n_u))
        for i in range(self.n_x):
            e = np.zeros(self.n_x)
            e[i] = h
            A[:, i] = (self.f(x + e, u) - self.f(x - e, u)) / (2 * h)
        for i in range(self.n_u):
            e = np.zeros(self.n_u)
            e[i] = h
            B[:, i] = (self.f(x, u + e) - self.f(x, u - e)) / (2 * h)
        return A, B


class LinearModel(VehicleModel):
    """Linear time-invariant dynamics ``x' = A x + B u``.

    Parameters
    ----------
    A : ndarray, shape (n_x, n_x)
    B : ndarray, shape (n_x, n_u)
    state_names, input_names : tuple of str
    position_indices, velocity_indices : tuple of int
        Which states are positions (metres) and velocities (m/s).
    """

    linear = True

    def __init__(
        self,
        A: Array,
        B: Array,
        state_names: tuple[str, ...],
        input_names: tuple[str, ...],
        position_indices: tuple[int, ...],
        velocity_indices: tuple[int, ...] = (),
    ) -> None:
        self.A = np.asarray(A, float)
        self.B = np.asarray(B, float)
        self.state_names = tuple(state_names)
        self.input_names = tuple(input_names)
        self.position_indices = tuple(position_indices)
        self.velocity_indices = tuple(velocity_indices)
        if self.A.shape != (self.n_x, self.n_x) or self.B.shape != (self.n_x, self.n_u):
            raise ValueError("A and B do not match the state and input names")

    def f(self, x: Array, u: Array) -> Array:
        return np.asarray(x) @ self.A.T + np.asarray(u) @ self.B.T

    def f_casadi(self, x: Any, u: Any) -> Any:
        import casadi as ca

        return ca.mtimes(ca.DM(self.A), x) + ca.mtimes(ca.DM(self.B), u)

    def linearize(self, x: Array, u: Array) -> tuple[Array, Array]:
        return self.A.copy(), self.B.copy()

    def discretize(self, dt: float) -> tuple[Array, Array]:
        """Exact zero-order-hold matrices ``(Ad, Bd)`` for sample time ``dt`` (s)."""
        return zoh(self.A, self.B, dt)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n_x={self.n_x}, n_u={self.n_u})"
