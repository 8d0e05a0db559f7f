"""Static feedback linearization of the unicycle at an offset point (Fukushima, Kon & Matsuno 2005).

The output is a point a distance ``d`` ahead of the wheel axle,
``z = (x + d cos θ, y + d sin θ)``. Its velocity contains both inputs::

    ż = G(θ) (v, ω),    G(θ) = [[cos θ, −d sin θ],
                                 [sin θ,  d cos θ]] = R(θ) diag(1, d),   det G = d

so for ``d ≠ 0`` the map is invertible everywhere and, unlike the dynamic compensator of
:mod:`flotilla.models.feedback_linearization` (which stays beside this module, unchanged),
needs no extra state and has no singularity. With a reference ``z^r(t)`` and the error
``e = z − z^r``, the input

    (v, ω) = G(θ)⁻¹ (ż^r − λ e + w)

gives the linear error dynamics ``ė = −λ e + w`` per axis; ``w`` is the new input that the
MPC of the Fukushima family chooses. Held constant over an interval ``h``, the exact
zero-order-hold model of the error is ``e⁺ = a e + b w`` with ``a = e^{−λh}``,
``b = (1 − a)/λ`` (:func:`error_model`).

The sampled-data inverse
------------------------
The plant of the simulator holds ``(v, ω)`` constant over each update interval. With
constant inputs the axle moves on a circular arc and so does the offset point, and the
constant ``(v, ω)`` that moves the offset point from where it is to a given point in time
``h`` has a closed form (:meth:`OffsetPoint.hold_inputs`). In the body frame, with
``q`` the target relative to the axle and ``φ = ω h`` the turn over the interval::

    tan(φ / 2) = q_y / (q_x + d),    v h sinc(φ / 2) = (q_x − d) cos(φ / 2) + q_y sin(φ / 2)

(the solution with ``|φ| < π``). It is exact for any ``h`` and tends to ``G(θ)⁻¹ ż`` as
``h → 0``; applied to the predicted samples of ``ė = −λe + w`` it makes the unicycle pass
exactly through them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from flotilla.models.base import Array


def offset_matrix(theta: float, d: float) -> Array:
    """``G(θ)`` with ``ż = G (v, ω)``, shape (2, 2)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -d * s], [s, d * c]])


def error_model(lam: float, h: float) -> tuple[float, float]:
    """Exact zero-order hold of ``ė = −λ e + w`` over ``h`` seconds: ``e⁺ = a e + b w``.

    Parameters
    ----------
    lam : float
        λ ≥ 0, 1/s.
    h : float
        Interval, s.

    Returns
    -------
    a : float
        ``e^{−λh}``.
    b : float
        ``(1 − a)/λ`` s (``h`` when λ = 0).

    Examples
    --------
    >>> [round(c, 6) for c in error_model(0.3, 0.1)]
    [0.970446, 0.098515]
    """
    if lam < 0 or h <= 0:
        raise ValueError(f"need lam >= 0 and h > 0, got lam={lam}, h={h}")
    a = math.exp(-lam * h)
    b = h if lam == 0 else -math.expm1(-lam * h) / lam
    return a, b


def _sinc(x: float) -> float:
    """``sin(x)/x`` (1 at 0)."""
    if abs(x) < 1e-4:
        return 1.0 - x * x / 6.0
    return math.sin(x) / x


@dataclass(frozen=True)
class OffsetPoint:
    """The offset-point linearization of a unicycle ``(x, y, θ)`` driven by ``(v, ω)``.

    Parameters
    ----------
    d : float
        Offset of the point ahead of the axle, m (non-zero; negative: behind it).

    Examples
    --------
    >>> op = OffsetPoint(0.15)
    >>> op.point(np.array([1.0, 2.0, 0.0])).tolist()
    [1.15, 2.0]
    >>> [round(c, 12) for c in op.inputs(0.0, 0.3, 0.015)]
    [0.3, 0.1]
    """

    d: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.d) and self.d != 0.0):
            raise ValueError(f"the offset d must be finite and non-zero, got {self.d}")

    def point(self, pose: Any) -> Array:
        """Offset point ``z`` of pose(s) ``(x, y, θ)``, shape (..., 2), m."""
        p = np.asarray(pose, float)
        th = p[..., 2]
        return np.stack([p[..., 0] + self.d * np.cos(th), p[..., 1] + self.d * np.sin(th)], axis=-1)

    def G(self, theta: float) -> Array:
        """``G(θ)``, shape (2, 2)."""
        return offset_matrix(theta, self.d)

    def velocity(self, theta: float, v: float, omega: float) -> tuple[float, float]:
        """``ż = G(θ)(v, ω)``, m/s."""
        c, s = math.cos(theta), math.sin(theta)
        return c * v - self.d * s * omega, s * v + self.d * c * omega

    def inputs(self, theta: float, zx_dot: float, zy_dot: float) -> tuple[float, float]:
        """``(v, ω) = G(θ)⁻¹ ż``: the inputs that give the offset point velocity ``ż``."""
        c, s = math.cos(theta), math.sin(theta)
        return c * zx_dot + s * zy_dot, (c * zy_dot - s * zx_dot) / self.d

    def linearizing_inputs(
        self,
        pose: Any,
        z_ref: Any,
        z_ref_dot: Any,
        lam: float,
        w: Any,
    ) -> tuple[float, float]:
        """The paper's input ``(v, ω) = G(θ)⁻¹ (ż^r − λ e + w)``, ``e = z − z^r``.

        Parameters
        ----------
        pose : array_like, shape (3,)
            ``(x, y, θ)``.
        z_ref, z_ref_dot : array_like, shape (2,)
            Reference of the offset point (m) and its velocity (m/s).
        lam : float
            λ, 1/s.
        w : array_like, shape (2,)
            The new input, m/s.
        """
        x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
        ex = x + self.d * math.cos(th) - float(z_ref[0])
        ey = y + self.d * math.sin(th) - float(z_ref[1])
        return self.inputs(
            th,
            float(z_ref_dot[0]) - lam * ex + float(w[0]),
            float(z_ref_dot[1]) - lam * ey + float(w[1]),
        )

    def hold_inputs(self, pose: Any, target: Any, h: float) -> tuple[float, float]:
        """Constant ``(v, ω)`` that move the offset point from ``pose`` to ``target`` in ``h``.

        Exact for the unicycle (see the module docstring); the turn over the interval is
        the one with ``|ω h| < π``.

        Parameters
        ----------
        pose : array_like, shape (3,)
        target : array_like, shape (2,)
            Where the offset point must be after ``h``, m.
        h : float
            s, > 0.
        """
        x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
        c, s = math.cos(th), math.sin(th)
        dx, dy = float(target[0]) - x, float(target[1]) - y
        qx, qy = c * dx + s * dy, -s * dx + c * dy
        half = math.atan2(qy, qx + self.d)
        if half > 0.5 * math.pi:
            half -= math.pi
        elif half <= -0.5 * math.pi:
            half += math.pi
        ch, sh = math.cos(half), math.sin(half)
        chord = (qx - self.d) * ch + qy * sh
        return chord / (h * _sinc(half)), 2.0 * half / h

    @staticmethod
    def arc(pose: Any, v: float, omega: float, h: float) -> Array:
        """The pose after ``h`` seconds at constant ``(v, ω)`` (exact), shape (3,)."""
        x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
        half = 0.5 * omega * h
        chord = v * h * _sinc(half)
        return np.array(
            [x + chord * math.cos(th + half), y + chord * math.sin(th + half), th + omega * h]
        )


__all__ = ["OffsetPoint", "error_model", "offset_matrix"]
