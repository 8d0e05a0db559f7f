"""The world the vehicles move in: obstacles in the plane.

Distances are measured to an obstacle's boundary: positive outside, negative inside.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from flotilla.models.base import Array


class Obstacle(Protocol):
    """A closed planar obstacle."""

    def distance(self, p: Array) -> Array:
        """Signed distance from points ``p`` (..., 2) to the boundary, m (negative inside)."""
        ...

    def closest_point(self, p: Array) -> Array:
        """Closest boundary point to each of ``p`` (..., 2)."""
        ...


@dataclass(frozen=True)
class Circle:
    """A disc.

    Parameters
    ----------
    center : ndarray, shape (2,)
        m.
    radius : float
        m, > 0.

    Examples
    --------
    >>> import numpy as np
    >>> float(Circle(np.array([0.0, 0.0]), 1.0).distance(np.array([3.0, 4.0])))
    4.0
    """

    center: Array
    radius: float

    def distance(self, p: Array) -> Array:
        d = np.asarray(p, float) - self.center
        return np.sqrt((d * d).sum(axis=-1)) - self.radius

    def closest_point(self, p: Array) -> Array:
        d = np.asarray(p, float) - self.center
        n = np.sqrt((d * d).sum(axis=-1, keepdims=True))
        n = np.where(n == 0, 1.0, n)
        return self.center + self.radius * d / n


@dataclass(frozen=True)
class Box:
    """An axis-aligned rectangle (a square when both sides are equal).

    Parameters
    ----------
    center : ndarray, shape (2,)
        m.
    size : ndarray, shape (2,)
        Side lengths along x and y, m.

    Examples
    --------
    >>> import numpy as np
    >>> float(Box(np.array([0.0, 0.0]), np.array([2.0, 2.0])).distance(np.array([4.0, 5.0])))
    5.0
    """

    center: Array
    size: Array

    def distance(self, p: Array) -> Array:
        q = np.abs(np.asarray(p, float) - self.center) - 0.5 * self.size
        outside = np.sqrt((np.maximum(q, 0.0) ** 2).sum(axis=-1))
        inside = np.minimum(q.max(axis=-1), 0.0)
        return outside + inside

    def closest_point(self, p: Array) -> Array:
        p = np.asarray(p, float)
        h = 0.5 * self.size
        local = p - self.center
        clamped = np.clip(local, -h, h)
        inside = np.all(np.abs(local) < h, axis=-1)
        if np.any(inside):
            # push to the nearest side
            gap = h - np.abs(local)
            axis = np.argmin(gap, axis=-1)
            pushed = local.copy()
            idx = np.indices(axis.shape)
            sel = (*idx, axis) if axis.ndim else (axis,)
            pushed[sel] = np.sign(local[sel] + (local[sel] == 0)) * h[axis]
            clamped = np.where(inside[..., None], pushed, clamped)
        return self.center + clamped


def clearance(obstacles: tuple[Obstacle, ...] | list[Obstacle], p: Array) -> Array:
    """Smallest signed distance from points ``p`` (..., 2) to any obstacle (inf with none)."""
    if not obstacles:
        return np.full(np.asarray(p).shape[:-1], np.inf)
    return np.min(np.stack([o.distance(p) for o in obstacles]), axis=0)
