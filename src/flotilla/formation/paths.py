"""Planar reference paths in time with exact derivatives, and the unicycle feedforward.

Every path gives the position ``p(t) = (x, y)`` and its first two derivatives in
closed form (splines: the derivatives of the piecewise cubic), two ways:

- :meth:`Path.at` for one time, with plain floats (the controllers' hot path);
- :meth:`Path.evaluate` for an array of times, with NumPy (figures, errors, tests).

The feedforward of a unicycle on the path (Kamel & Zhang 2015) follows from the
derivatives (:func:`feedforward`)::

    v_r = ±√(ẋ² + ẏ²),   ω_r = (ẋ ÿ − ẏ ẍ) / (ẋ² + ẏ²),   θ_r = atan2(ẏ, ẋ) + kπ

with ``+`` and ``k = 0`` for forward driving, ``−`` and ``k = 1`` for reverse.
"""

from __future__ import annotations

import bisect
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from flotilla.models.base import Array

#: ``(x, y, ẋ, ẏ, ẍ, ÿ)`` at one time (m, m/s, m/s²)
PathPoint = tuple[float, float, float, float, float, float]


class Path(ABC):
    """A reference position in the plane as a function of time (s)."""

    @abstractmethod
    def at(self, t: float) -> PathPoint:
        """``(x, y, ẋ, ẏ, ẍ, ÿ)`` at time ``t``."""

    @abstractmethod
    def evaluate(self, t: Array) -> Array:
        """Positions, velocities and accelerations at times ``t``.

        Parameters
        ----------
        t : ndarray, shape (n,)
            Times, s.

        Returns
        -------
        ndarray, shape (n, 3, 2)
            ``[:, 0]`` positions (m), ``[:, 1]`` velocities (m/s), ``[:, 2]``
            accelerations (m/s²).
        """

    def pose(self, t: Array, reverse: bool = False) -> Array:
        """Reference poses ``(x_r, y_r, θ_r)`` at times ``t``, shape (n, 3)."""
        e = self.evaluate(np.asarray(t, float).reshape(-1))
        th, _, _ = feedforward_array(e[:, 1], e[:, 2], reverse)
        return np.column_stack([e[:, 0], th])


@dataclass(frozen=True)
class FigureEight(Path):
    """``x = c_x + a_x sin(w t + φ)``, ``y = c_y + a_y sin(2 (w t + φ))``, ``w = 2π / period``.

    Parameters
    ----------
    center : sequence of 2 floats
        m.
    amplitude : sequence of 2 floats
        ``(a_x, a_y)``, m.
    period : float
        Time of one loop, s.
    phase : float
        φ, rad.

    Examples
    --------
    >>> p = FigureEight((1.1, 0.9), (0.7, 0.7), 30.0)
    >>> [round(c, 6) for c in p.at(0.0)[:4]]
    [1.1, 0.9, 0.146608, 0.293215]
    """

    center: Sequence[float]
    amplitude: Sequence[float]
    period: float
    phase: float = 0.0

    def __post_init__(self) -> None:
        if not self.period > 0:
            raise ValueError(f"period must be positive, got {self.period}")

    def at(self, t: float) -> PathPoint:
        w = 2.0 * math.pi / self.period
        s = w * t + self.phase
        ax, ay = self.amplitude
        s1, c1 = math.sin(s), math.cos(s)
        s2, c2 = math.sin(2.0 * s), math.cos(2.0 * s)
        return (
            self.center[0] + ax * s1,
            self.center[1] + ay * s2,
            ax * w * c1,
            2.0 * ay * w * c2,
            -ax * w * w * s1,
            -4.0 * ay * w * w * s2,
        )

    def evaluate(self, t: Array) -> Array:
        t = np.asarray(t, float)
        w = 2.0 * np.pi / self.period
        s = w * t + self.phase
        ax, ay = self.amplitude
        out = np.empty((t.size, 3, 2))
        out[:, 0, 0] = self.center[0] + ax * np.sin(s)
        out[:, 0, 1] = self.center[1] + ay * np.sin(2 * s)
        out[:, 1, 0] = ax * w * np.cos(s)
        out[:, 1, 1] = 2 * ay * w * np.cos(2 * s)
        out[:, 2, 0] = -ax * w * w * np.sin(s)
        out[:, 2, 1] = -4 * ay * w * w * np.sin(2 * s)
        return out


@dataclass(frozen=True)
class Ellipse(Path):
    """``x = c_x + a cos(ω t + φ)``, ``y = c_y + b sin(ω t + φ)`` (axes along x and y).

    Parameters
    ----------
    center : sequence of 2 floats
        m.
    radii : sequence of 2 floats
        Semi-axes ``(a, b)`` along x and y, m.
    rate : float
        ω, rad/s; positive runs counter-clockwise.
    phase : float
        φ, rad: the angle at t = 0.
    """

    center: Sequence[float]
    radii: Sequence[float]
    rate: float
    phase: float = 0.0

    def at(self, t: float) -> PathPoint:
        w = self.rate
        s = w * t + self.phase
        a, b = self.radii
        sn, cs = math.sin(s), math.cos(s)
        return (
            self.center[0] + a * cs,
            self.center[1] + b * sn,
            -a * w * sn,
            b * w * cs,
            -a * w * w * cs,
            -b * w * w * sn,
        )

    def evaluate(self, t: Array) -> Array:
        t = np.asarray(t, float)
        w = self.rate
        s = w * t + self.phase
        a, b = self.radii
        out = np.empty((t.size, 3, 2))
        out[:, 0, 0] = self.center[0] + a * np.cos(s)
        out[:, 0, 1] = self.center[1] + b * np.sin(s)
        out[:, 1, 0] = -a * w * np.sin(s)
        out[:, 1, 1] = b * w * np.cos(s)
        out[:, 2, 0] = -a * w * w * np.cos(s)
        out[:, 2, 1] = -b * w * w * np.sin(s)
        return out


def Circle(center: Sequence[float], radius: float, rate: float, phase: float = 0.0) -> Ellipse:
    """A circle: an :class:`Ellipse` with equal semi-axes.

    Examples
    --------
    >>> c = Circle((0.0, 0.0), 1.0, 0.25)
    >>> [round(v, 6) for v in c.at(0.0)]
    [1.0, 0.0, -0.0, 0.25, -0.0625, -0.0]
    """
    return Ellipse(center, (radius, radius), rate, phase)


@dataclass(frozen=True)
class Line(Path):
    """``p = start + velocity t``: a straight line at constant velocity.

    Parameters
    ----------
    start : sequence of 2 floats
        Position at t = 0, m.
    velocity : sequence of 2 floats
        m/s.
    """

    start: Sequence[float]
    velocity: Sequence[float]

    def at(self, t: float) -> PathPoint:
        vx, vy = self.velocity
        return (self.start[0] + vx * t, self.start[1] + vy * t, vx, vy, 0.0, 0.0)

    def evaluate(self, t: Array) -> Array:
        t = np.asarray(t, float)
        out = np.zeros((t.size, 3, 2))
        out[:, 0] = np.asarray(self.start, float) + np.outer(t, np.asarray(self.velocity, float))
        out[:, 1] = np.asarray(self.velocity, float)
        return out


@dataclass(frozen=True)
class WaypointSpline(Path):
    """A cubic spline through timed waypoints, C² in time.

    Parameters
    ----------
    times : sequence of float
        Strictly increasing, s (at least 2).
    points : sequence of (x, y)
        Positions at ``times``, m.
    boundary : {"not-a-knot", "natural", "periodic"}
        End conditions (``periodic`` needs the first and last points equal).

    Notes
    -----
    Outside ``[times[0], times[-1]]`` the end cubics are extrapolated; scenarios keep
    runs inside the waypoint times.
    """

    times: Sequence[float]
    points: Sequence[Sequence[float]]
    boundary: str = "not-a-knot"
    _coef: Array = field(init=False, repr=False, compare=False)
    _knots: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        from scipy.interpolate import CubicSpline

        t = np.asarray(self.times, float)
        P = np.asarray(self.points, float)
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
            raise ValueError("a spline needs at least 2 strictly increasing times")
        if P.shape != (t.size, 2):
            raise ValueError(f"points must have shape ({t.size}, 2), got {P.shape}")
        bc = self.boundary
        if bc not in ("not-a-knot", "natural", "periodic"):
            raise ValueError(f"unknown boundary condition {bc!r}")
        if bc == "not-a-knot" and t.size < 4:
            bc = "natural"  # not-a-knot needs 4 points; with fewer, natural ends
        cs = CubicSpline(t, P, axis=0, bc_type=bc)
        object.__setattr__(self, "_spline", cs)
        # coefficients c[k, i, j]: power (3 - k) of (t - t_i) on interval i, axis j
        object.__setattr__(self, "_coef", np.ascontiguousarray(cs.c))
        object.__setattr__(self, "_knots", tuple(float(x) for x in t))
        object.__setattr__(
            self,
            "_rows",
            [[tuple(map(float, cs.c[:, i, j])) for j in range(2)] for i in range(t.size - 1)],
        )

    def at(self, t: float) -> PathPoint:
        knots = self._knots
        i = min(max(bisect.bisect_right(knots, t) - 1, 0), len(knots) - 2)
        h = t - knots[i]
        out = []
        for c3, c2, c1, c0 in self._rows[i]:  # type: ignore[attr-defined]
            out.append(
                (
                    ((c3 * h + c2) * h + c1) * h + c0,
                    (3.0 * c3 * h + 2.0 * c2) * h + c1,
                    6.0 * c3 * h + 2.0 * c2,
                )
            )
        (x, dx, ddx), (y, dy, ddy) = out
        return (x, y, dx, dy, ddx, ddy)

    def evaluate(self, t: Array) -> Array:
        t = np.asarray(t, float)
        cs = self._spline  # type: ignore[attr-defined]
        out = np.empty((t.size, 3, 2))
        for k in range(3):
            out[:, k] = cs(t, k)
        return out


def feedforward(
    dx: float, dy: float, ddx: float, ddy: float, reverse: bool = False
) -> tuple[float, float, float]:
    """Reference heading, speed and turn rate of a unicycle on a path.

    Parameters
    ----------
    dx, dy : float
        Path velocity, m/s.
    ddx, ddy : float
        Path acceleration, m/s².
    reverse : bool
        Drive the path backwards-facing (``v_r < 0``, ``θ_r`` turned by π).

    Returns
    -------
    theta_r : float
        rad, in ``(−π, π]``; 0 where the path stands still.
    v_r : float
        m/s.
    omega_r : float
        rad/s; 0 where the path stands still.

    Examples
    --------
    >>> [round(x, 6) for x in feedforward(0.0, 0.25, -0.0625, 0.0)]
    [1.570796, 0.25, 0.25]
    """
    s2 = dx * dx + dy * dy
    speed = math.sqrt(s2)
    omega = (dx * ddy - dy * ddx) / s2 if s2 > 0.0 else 0.0
    theta = math.atan2(dy, dx)
    if reverse:
        theta = theta - math.pi if theta > 0 else theta + math.pi
        return theta, -speed, omega
    return theta, speed, omega


def feedforward_array(vel: Array, acc: Array, reverse: bool = False) -> tuple[Array, Array, Array]:
    """:func:`feedforward` over arrays ``vel``, ``acc`` of shape (n, 2)."""
    dx, dy = vel[..., 0], vel[..., 1]
    s2 = dx * dx + dy * dy
    speed = np.sqrt(s2)
    safe = np.where(s2 > 0, s2, 1.0)
    omega = np.where(s2 > 0, (dx * acc[..., 1] - dy * acc[..., 0]) / safe, 0.0)
    theta = np.arctan2(dy, dx)
    if reverse:
        theta = np.where(theta > 0, theta - np.pi, theta + np.pi)
        return theta, -speed, omega
    return theta, speed, omega


__all__ = [
    "Circle",
    "Ellipse",
    "FigureEight",
    "Line",
    "Path",
    "PathPoint",
    "WaypointSpline",
    "feedforward",
    "feedforward_array",
]
