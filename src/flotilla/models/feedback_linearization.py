"""Input-output feedback linearization of the unicycle with a dynamic compensator.

The output is the position ``z = (x, y)``. Its first derivative
``ż = v (cos θ, sin θ)`` does not contain ω, so the decoupling matrix is singular;
putting the speed in a compensator state, ``ξ = v`` with ``ξ' = a``, and
differentiating once more gives (Kamel & Zhang, ICIA 2015; De Luca, Oriolo &
Vendittelli 2001)::

    z̈ = M(θ, ξ) (a, ω),    M(θ, ξ) = [[cos θ, −ξ sin θ],
                                        [sin θ,  ξ cos θ]],    det M = ξ

so ``(a, ω) = M⁻¹ u`` turns the unicycle into the double integrator ``z̈ = u`` on
each axis, while ``ξ ≠ 0``. The compensator state ξ belongs to the controller, not
to the vehicle model: :class:`DynamicCompensator` holds the algebra and the hold
rule, a controller holds ξ. (A later offset-point linearization, static and
nonsingular for an offset ``d ≠ 0``, sits beside this one.)

The singularity guard
---------------------
At ``ξ = 0`` the robot stands still and the lateral component of ``u`` cannot be
produced. When ``|ξ| < xi_min`` the compensator divides by ``±xi_min`` instead of
ξ (the sign of ξ, or the reference's driving direction when ξ is exactly 0)::

    a = cos θ u_x + sin θ u_y                    (no division: exact)
    ω = (−sin θ u_x + cos θ u_y) / (±xi_min)     (|ω| ≤ ‖u‖ / xi_min)

so a robot at rest turns towards the commanded acceleration while ``a`` speeds it
up along its heading; as soon as ``|ξ| ≥ xi_min`` the linearization is exact again.
Inside the guard band the realized ``z̈`` has the commanded longitudinal part and a
lateral part scaled by ``ξ / (±xi_min)``; nothing ever divides by a number smaller
than ``xi_min``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from flotilla.models.base import Array, VehicleModel


def decoupling_matrix(theta: float, xi: float) -> Array:
    """``M(θ, ξ)`` with ``z̈ = M (a, ω)``, shape (2, 2)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -xi * s], [s, xi * c]])


@dataclass(frozen=True)
class DynamicCompensator:
    """The dynamic-extension linearization ``(a, ω) = M(θ, ξ)⁻¹ u`` with a guard.

    Parameters
    ----------
    xi_min : float
        Guard band of the singularity, m/s (> 0): when ``|ξ| < xi_min`` the division
        uses ``±xi_min`` (see the module docstring).
    v_max : float
        Bound on the compensator state and on the applied speed, m/s (``inf``: none).
    """

    xi_min: float = 0.05
    v_max: float = math.inf

    def __post_init__(self) -> None:
        if not (self.xi_min > 0 and math.isfinite(self.xi_min)):
            raise ValueError(f"xi_min must be positive and finite, got {self.xi_min}")
        if not self.v_max > 0:
            raise ValueError(f"v_max must be positive, got {self.v_max}")

    def inputs(
        self, theta: float, xi: float, ux: float, uy: float, direction: float = 1.0
    ) -> tuple[float, float, bool]:
        """The linearizing input for the commanded output acceleration ``u``.

        Parameters
        ----------
        theta : float
            Heading, rad.
        xi : float
            Compensator state (speed), m/s.
        ux, uy : float
            Commanded ``z̈``, m/s².
        direction : float
            +1 (forward) or −1 (reverse): the sign used when ``ξ`` is exactly 0.

        Returns
        -------
        a : float
            ``ξ'``, m/s².
        omega : float
            Turn rate, rad/s.
        guarded : bool
            True when ``|ξ| < xi_min`` and the guard replaced ξ in the division.
        """
        c, s = math.cos(theta), math.sin(theta)
        a = c * ux + s * uy
        lateral = c * uy - s * ux
        guarded = not abs(xi) >= self.xi_min  # also catches NaN
        if guarded:
            sign = (
                (1.0 if xi > 0 else -1.0)
                if xi != 0 and xi == xi
                else (1.0 if direction >= 0 else -1.0)
            )
            return a, lateral / (sign * self.xi_min), True
        return a, lateral / xi, False

    def hold(self, xi: float, a: float, dt: float, direction: float = 0.0) -> tuple[float, float]:
        """Speed to hold over an interval ``dt`` and the compensator state after it.

        The applied speed is the interval's mean of the ramp ``ξ + a s``,
        ``v = ξ + a dt / 2``, so a robot driving straight covers exactly the distance
        of the compensated model; ``ξ⁺ = ξ + a dt``. Both are clipped to ``±v_max``
        (the clip of ξ⁺ is the anti-windup of the compensator).

        Parameters
        ----------
        xi, a : float
            Compensator state (m/s) and its rate (m/s²).
        dt : float
            Interval, s.
        direction : float
            0: either sign of ξ; +1: ξ kept ≥ 0 (forward only); −1: ξ kept ≤ 0 (reverse
            only). A locked robot whose command points behind it stops at ξ = 0, where
            the guard turns it round, instead of backing up.

        Returns
        -------
        v : float
            Speed to apply on the interval, m/s.
        xi_next : float
            ξ at the end of the interval, m/s.
        """
        vm = self.v_max
        lo = 0.0 if direction > 0 else -vm
        hi = 0.0 if direction < 0 else vm
        xn = xi + a * dt
        v = xi + 0.5 * a * dt
        return (min(max(v, lo), hi), min(max(xn, lo), hi))

    @staticmethod
    def output_velocity(theta: float, xi: float) -> tuple[float, float]:
        """``ż = ξ (cos θ, sin θ)``, m/s."""
        return xi * math.cos(theta), xi * math.sin(theta)


class CompensatedUnicycle(VehicleModel):
    """The unicycle with its dynamic compensator as one model (for analysis and tests).

    State ``(x, y, θ, ξ)``, inputs ``(a, ω)``: ``x' = ξ cos θ, y' = ξ sin θ, θ' = ω,
    ξ' = a``. Its output ``z = (x, y)`` satisfies ``z̈ = M(θ, ξ)(a, ω)``.

    Examples
    --------
    >>> import numpy as np
    >>> CompensatedUnicycle().f(np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.5, 0.2])).tolist()
    [1.0, 0.0, 0.2, 0.5]
    """

    state_names = ("x", "y", "theta", "xi")
    input_names = ("a", "omega")
    position_indices = (0, 1)
    velocity_indices = ()
    linear = False

    def f(self, x: Array, u: Array) -> Array:
        x = np.asarray(x, float)
        u = np.asarray(u, float)
        out = np.empty(np.broadcast_shapes(x.shape, (*u.shape[:-1], 4)))
        out[..., 0] = x[..., 3] * np.cos(x[..., 2])
        out[..., 1] = x[..., 3] * np.sin(x[..., 2])
        out[..., 2] = u[..., 1]
        out[..., 3] = u[..., 0]
        return out

    def f_casadi(self, x: Any, u: Any) -> Any:
        import casadi as ca

        return ca.vertcat(x[3] * ca.cos(x[2]), x[3] * ca.sin(x[2]), u[1], u[0])


__all__ = ["CompensatedUnicycle", "DynamicCompensator", "decoupling_matrix"]
