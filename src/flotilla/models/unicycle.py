"""The unicycle (differential-drive robot at the kinematic level).

State ``(x, y, theta)`` (m, m, rad), inputs ``(v, omega)`` (m/s, rad/s)::

    x' = v cos θ,    y' = v sin θ,    θ' = ω

The model is a plain :class:`~flotilla.models.base.VehicleModel`: it holds no
controller state and no integrator (the plant integrates it with the shared RK4 of
:mod:`flotilla.models.discretize`). Input limits are a property of the vehicle,
offered through :meth:`Unicycle.saturate`; controllers apply them to what they
command.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from flotilla.models.base import Array, VehicleModel


class Unicycle(VehicleModel):
    """Kinematic unicycle ``(x, y, θ)`` driven by ``(v, ω)``.

    Parameters
    ----------
    v_max : float
        Bound on the forward speed, ``|v| ≤ v_max`` (m/s); ``inf`` for none.
    omega_max : float
        Bound on the turn rate, ``|ω| ≤ omega_max`` (rad/s); ``inf`` for none.

    Examples
    --------
    >>> import numpy as np
    >>> Unicycle().f(np.array([0.0, 0.0, np.pi / 2]), np.array([2.0, 0.5])).round(12).tolist()
    [0.0, 2.0, 0.5]
    """

    state_names = ("x", "y", "theta")
    input_names = ("v", "omega")
    position_indices = (0, 1)
    velocity_indices = ()
    heading_index = 2
    linear = False

    def __init__(self, v_max: float = math.inf, omega_max: float = math.inf) -> None:
        if not v_max > 0 or not omega_max > 0:
            raise ValueError("v_max and omega_max must be positive (inf for no bound)")
        self.v_max = float(v_max)
        self.omega_max = float(omega_max)

    def f(self, x: Array, u: Array) -> Array:
        x = np.asarray(x, float)
        u = np.asarray(u, float)
        th = x[..., 2]
        v = u[..., 0]
        out = np.empty(np.broadcast_shapes(x.shape, (*u.shape[:-1], 3)))
        out[..., 0] = v * np.cos(th)
        out[..., 1] = v * np.sin(th)
        out[..., 2] = u[..., 1]
        return out

    def f_casadi(self, x: Any, u: Any) -> Any:
        import casadi as ca

        return ca.vertcat(u[0] * ca.cos(x[2]), u[0] * ca.sin(x[2]), u[1])

    def linearize(self, x: Array, u: Array) -> tuple[Array, Array]:
        """Exact Jacobians ``(∂f/∂x, ∂f/∂u)`` at ``(x, u)``."""
        th, v = float(x[2]), float(u[0])
        c, s = math.cos(th), math.sin(th)
        A = np.array([[0.0, 0.0, -v * s], [0.0, 0.0, v * c], [0.0, 0.0, 0.0]])
        B = np.array([[c, 0.0], [s, 0.0], [0.0, 1.0]])
        return A, B

    @property
    def bounded(self) -> bool:
        """True when either input has a finite bound."""
        return math.isfinite(self.v_max) or math.isfinite(self.omega_max)

    def saturate(self, v: float, omega: float) -> tuple[float, float]:
        """Clip ``(v, ω)`` to the input limits."""
        vm, wm = self.v_max, self.omega_max
        return (
            vm if v > vm else -vm if v < -vm else v,
            wm if omega > wm else -wm if omega < -wm else omega,
        )

    def __repr__(self) -> str:
        return f"Unicycle(v_max={self.v_max}, omega_max={self.omega_max})"


def wrap_angle(a: Any) -> Any:
    """Angle(s) wrapped to ``[-π, π)``, rad."""
    return (np.asarray(a, float) + np.pi) % (2 * np.pi) - np.pi


__all__ = ["Unicycle", "wrap_angle"]
