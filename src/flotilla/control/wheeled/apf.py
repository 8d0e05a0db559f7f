"""Obstacle avoidance by artificial potential fields (Kamel & Zhang, CCECE 2015).

Each robot senses the obstacles within ``d_max`` (distance to their boundary) and
forms a repulsive magnitude

    F(d) = c (d_max − d)^s   for d < d_max,   0 otherwise,   c = F_max / (d_max − d_min)^s

so ``F(d_min) = F_max``; closer than ``d_min`` the force keeps growing (inside an
obstacle ``d`` counts as 0). Of all sensed obstacles, the closest one on the
robot's right and the closest one on its left give ``F_R`` and ``F_L`` (bearing
``β`` in the robot's frame; ``β ≤ 0`` is the right, so an obstacle dead ahead
turns the robot left). The corrections of the commanded ``(v, ω)`` are the outputs
of the environment's mechanical impedance ``Z(s) = I s² + B s + K`` read as a
second-order filter, ``Δ = g f / Z(s)``, driven by

    f_ω = F_R − F_L                          (turn away from the nearer side)
    f_v = −(F_R cos β_R + F_L cos β_L)       (the forces' component along the heading)

so the robot slows down for an obstacle ahead and is pushed on by one behind
(the sign of Δv is not given in the paper: this is our choice). The filter is
discretized exactly under the hold (:func:`flotilla.models.discretize.zoh`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from flotilla.models.base import Array
from flotilla.models.discretize import zoh
from flotilla.world import Box, Circle


@dataclass(frozen=True)
class APFSettings:
    """Parameters of the potential field and of the impedance filter.

    Parameters
    ----------
    d_max : float
        Sensing range, m.
    d_min : float
        Minimum acceptable distance, m (``0 ≤ d_min < d_max``), where ``F = F_max``.
    F_max : float
        Force at ``d_min`` (force units).
    s : int
        Exponent of the field (≥ 1).
    inertia, damping, stiffness : float
        ``I, B, K`` of ``Z(s) = I s² + B s + K``.
    gain_v : float
        ``Δv`` per unit of filtered force, m/s.
    gain_omega : float
        ``Δω`` per unit of filtered force, rad/s.
    """

    d_max: float = 2.5
    d_min: float = 1.2
    F_max: float = 2.5
    s: int = 3
    inertia: float = 0.15
    damping: float = 1.3
    stiffness: float = 1.2
    gain_v: float = 0.1
    gain_omega: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.d_min < self.d_max:
            raise ValueError(
                f"need 0 <= d_min < d_max, got d_min = {self.d_min}, d_max = {self.d_max}"
            )
        if not self.F_max > 0 or self.s < 1:
            raise ValueError("F_max must be positive and s a positive integer")
        if not (self.inertia > 0 and self.damping >= 0 and self.stiffness > 0):
            raise ValueError("the impedance needs I > 0, B >= 0, K > 0")

    @property
    def c(self) -> float:
        """``c = F_max / (d_max − d_min)^s``."""
        return self.F_max / (self.d_max - self.d_min) ** self.s


def repulsive_force(d: Any, settings: APFSettings) -> Any:
    """``F(d)`` of the module docstring, for scalars or arrays of distances (m)."""
    if isinstance(d, float | int):
        gap = settings.d_max - (d if d > 0.0 else 0.0)
        return settings.c * gap**settings.s if gap > 0.0 else 0.0
    dd = np.maximum(np.asarray(d, float), 0.0)
    gap = np.maximum(settings.d_max - dd, 0.0)
    out = settings.c * gap**settings.s
    return float(out) if np.ndim(out) == 0 else out


class ObstacleField:
    """Obstacles in a form that gives all distances and bearings in one vectorized pass.

    Parameters
    ----------
    obstacles : sequence of flotilla.world.Circle or flotilla.world.Box
    """

    def __init__(self, obstacles: Sequence[Any]) -> None:
        circles = [o for o in obstacles if isinstance(o, Circle)]
        boxes = [o for o in obstacles if isinstance(o, Box)]
        if len(circles) + len(boxes) != len(obstacles):
            raise TypeError("obstacles must be flotilla.world.Circle or Box")
        self.n = len(obstacles)
        self._cc = np.array([o.center for o in circles], float).reshape(-1, 2)
        self._cr = np.array([o.radius for o in circles], float)
        self._bc = np.array([o.center for o in boxes], float).reshape(-1, 2)
        self._bh = 0.5 * np.array([o.size for o in boxes], float).reshape(-1, 2)
        # plain floats for the per-update scan (a handful of obstacles: faster than NumPy)
        self._circles = [(float(c[0]), float(c[1]), float(r)) for c, r in zip(self._cc, self._cr)]
        self._boxes = [
            (float(c[0]), float(c[1]), float(h[0]), float(h[1])) for c, h in zip(self._bc, self._bh)
        ]

    def scan(self, x: float, y: float) -> list[tuple[float, float, float]]:
        """:meth:`distances` for one position, as ``(d, towards_x, towards_y)`` per obstacle."""
        out = []
        for cx, cy, r in self._circles:
            rx, ry = x - cx, y - cy
            n = math.hypot(rx, ry)
            d = n - r
            if d <= 0 or n == 0:
                out.append((d, cx - x, cy - y))
            else:
                k = r / n
                out.append((d, cx + k * rx - x, cy + k * ry - y))
        for cx, cy, hx, hy in self._boxes:
            rx, ry = x - cx, y - cy
            qx, qy = abs(rx) - hx, abs(ry) - hy
            d = math.hypot(max(qx, 0.0), max(qy, 0.0)) + min(max(qx, qy), 0.0)
            if d <= 0:
                out.append((d, cx - x, cy - y))
            else:
                px = cx + (hx if rx > hx else -hx if rx < -hx else rx)
                py = cy + (hy if ry > hy else -hy if ry < -hy else ry)
                out.append((d, px - x, py - y))
        return out

    def distances(self, p: Array) -> tuple[Array, Array]:
        """Signed distances to every boundary and the direction towards each obstacle.

        Parameters
        ----------
        p : ndarray, shape (2,)
            Robot position, m.

        Returns
        -------
        d : ndarray, shape (n,)
            Signed distance to each boundary (negative inside), m.
        towards : ndarray, shape (n, 2)
            Vector from ``p`` to the closest boundary point (outside), or to the
            obstacle's centre (inside), not normalized.
        """
        parts_d, parts_v = [], []
        if self._cr.size:
            rel = p - self._cc
            r = np.sqrt((rel * rel).sum(axis=1))
            parts_d.append(r - self._cr)
            safe = np.where(r > 0, r, 1.0)[:, None]
            closest = self._cc + self._cr[:, None] * rel / safe
            inside = (r - self._cr) <= 0
            parts_v.append(np.where(inside[:, None], self._cc - p, closest - p))
        if self._bh.size:
            rel = p - self._bc
            q = np.abs(rel) - self._bh
            outside = np.sqrt((np.maximum(q, 0.0) ** 2).sum(axis=1))
            d = outside + np.minimum(q.max(axis=1), 0.0)
            parts_d.append(d)
            closest = self._bc + np.clip(rel, -self._bh, self._bh)
            parts_v.append(np.where((d <= 0)[:, None], self._bc - p, closest - p))
        if not parts_d:
            return np.zeros(0), np.zeros((0, 2))
        return np.concatenate(parts_d), np.vstack(parts_v)


@dataclass(frozen=True)
class SideForces:
    """The two fictitious forces of one update.

    Parameters
    ----------
    F_R, F_L : float
        Magnitudes from the closest sensed obstacle on the right and on the left (0: none).
    beta_R, beta_L : float
        Their bearings in the robot's frame, rad (right ≤ 0 < left).
    d_R, d_L : float
        Their distances, m (``inf``: none).
    """

    F_R: float
    F_L: float
    beta_R: float
    beta_L: float
    d_R: float
    d_L: float

    @property
    def f_omega(self) -> float:
        """Forcing of the ``Δω`` filter, ``F_R − F_L``."""
        return self.F_R - self.F_L

    @property
    def f_v(self) -> float:
        """Forcing of the ``Δv`` filter, ``−(F_R cos β_R + F_L cos β_L)``."""
        return -(self.F_R * math.cos(self.beta_R) + self.F_L * math.cos(self.beta_L))


def side_forces(
    x: float, y: float, theta: float, field: ObstacleField, settings: APFSettings
) -> SideForces:
    """``F_R``, ``F_L`` of a robot at pose ``(x, y, θ)`` (module docstring)."""
    c, s = math.cos(theta), math.sin(theta)
    dmax = settings.d_max
    best = [(math.inf, 0.0), (math.inf, 0.0)]  # (d, β) on the right, on the left
    for d, tx, ty in field.scan(x, y):
        if d >= dmax:
            continue
        beta = math.atan2(-s * tx + c * ty, c * tx + s * ty)  # bearing in the robot's frame
        side = 0 if beta <= 0.0 else 1
        if d < best[side][0]:
            best[side] = (d, beta)
    (dR, bR), (dL, bL) = best
    FR = repulsive_force(dR, settings) if dR < math.inf else 0.0
    FL = repulsive_force(dL, settings) if dL < math.inf else 0.0
    return SideForces(float(FR), float(FL), bR, bL, dR, dL)


class ImpedanceFilter:
    """Two channels of ``Δ = g f / (I s² + B s + K)`` under a zero-order hold.

    Parameters
    ----------
    settings : APFSettings
    dt : float
        Hold interval, s.
    """

    def __init__(self, settings: APFSettings, dt: float) -> None:
        I, B, K = settings.inertia, settings.damping, settings.stiffness
        A = np.array([[0.0, 1.0], [-K / I, -B / I]])
        Bm = np.array([[0.0], [1.0 / I]])
        Ad, Bd = zoh(A, Bm, dt)
        self._a = tuple(map(float, Ad.ravel()))
        self._b = tuple(map(float, Bd.ravel()))
        self.gains = (settings.gain_v, settings.gain_omega)
        self.reset()

    def reset(self) -> None:
        """Zero the filter states."""
        self._state = [[0.0, 0.0], [0.0, 0.0]]

    def step(self, f_v: float, f_omega: float) -> tuple[float, float]:
        """Advance both channels over one interval with forcings held; return ``(Δv, Δω)``.

        The returned corrections are the filter outputs at the end of the interval.
        """
        a11, a12, a21, a22 = self._a
        b1, b2 = self._b
        out = []
        for ch, f in enumerate((f_v, f_omega)):
            y, yd = self._state[ch]
            y, yd = a11 * y + a12 * yd + b1 * f, a21 * y + a22 * yd + b2 * f
            self._state[ch] = [y, yd]
            out.append(self.gains[ch] * y)
        return out[0], out[1]


class PotentialFieldCorrection:
    """What a controller owns for obstacle avoidance: the field and its filter states.

    Parameters
    ----------
    obstacles : sequence of flotilla.world obstacles
    settings : APFSettings
    dt : float
        Update period (hold interval), s.
    """

    def __init__(self, obstacles: Sequence[Any], settings: APFSettings, dt: float) -> None:
        self.settings = settings
        self.field = ObstacleField(obstacles)
        self.filter = ImpedanceFilter(settings, dt)
        self.last: SideForces | None = None

    def reset(self) -> None:
        """Zero the filter states."""
        self.filter.reset()
        self.last = None

    def step(self, x: float, y: float, theta: float, direction: float = 1.0) -> tuple[float, float]:
        """Sense at pose ``(x, y, θ)``, advance the filter, return ``(Δv, Δω)``.

        ``direction`` is the sign of the robot's speed: a robot backing up senses
        right, left and ahead with respect to its direction of motion ``θ + π``, and
        its ``Δv`` brakes along that direction (``Δω`` keeps its sign: ω turns the
        direction of motion the same way forwards and backwards).
        """
        if direction < 0:
            sf = side_forces(x, y, theta + math.pi, self.field, self.settings)
            self.last = sf
            dv, dw = self.filter.step(-sf.f_v, sf.f_omega)
            return dv, dw
        sf = side_forces(x, y, theta, self.field, self.settings)
        self.last = sf
        return self.filter.step(sf.f_v, sf.f_omega)


__all__ = [
    "APFSettings",
    "ImpedanceFilter",
    "ObstacleField",
    "PotentialFieldCorrection",
    "SideForces",
    "repulsive_force",
    "side_forces",
]
