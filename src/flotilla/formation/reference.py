"""Leader references and formation schedules (phases in time).

A reference returns the desired full state of a double- or single-integrator
leader: positions, and velocities where the model has them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


class Reference(Protocol):
    """A desired trajectory of positions (and velocities) in time."""

    def sample(self, t0: float, dt: float, n: int, preview: bool = True) -> Array:
        """Desired positions and velocities at ``t0 + k dt``, ``k = 0..n-1``.

        Parameters
        ----------
        t0 : float
            Start time, s.
        dt : float
            Spacing, s.
        n : int
            Number of samples.
        preview : bool
            If False, the reference in force at ``t0`` is extrapolated over the
            whole window (a controller that does not know future phases).

        Returns
        -------
        ndarray, shape (n, 2 * dimension)
            Positions then velocities.
        """
        ...


@dataclass(frozen=True)
class PiecewiseLinearReference:
    """Positions linear in time between knots: constant-velocity phases or waypoints.

    Parameters
    ----------
    times : ndarray, shape (k,)
        Strictly increasing knot times, s. The first knot is the start.
    positions : ndarray, shape (k, dimension)
        Positions at the knots, m.
    final_velocity : ndarray, shape (dimension,)
        Velocity after the last knot, m/s (zero for waypoints that stop).

    Examples
    --------
    >>> r = PiecewiseLinearReference.from_velocity_phases([10.0], [0.0, 3.0], [[1.0], [3.0]])
    >>> r.sample(2.0, 1.0, 3)[:, 0].tolist()
    [12.0, 13.0, 16.0]
    """

    times: Array
    positions: Array
    final_velocity: Array

    @classmethod
    def from_velocity_phases(
        cls,
        start: Sequence[float],
        phase_starts: Sequence[float],
        velocities: Sequence[Sequence[float]],
    ) -> PiecewiseLinearReference:
        """Constant velocity ``velocities[k]`` from ``phase_starts[k]`` on, starting at ``start``."""
        t = np.asarray(phase_starts, float)
        v = np.asarray(velocities, float).reshape(len(t), -1)
        p = np.empty_like(v)
        p[0] = np.asarray(start, float)
        for k in range(1, len(t)):
            p[k] = p[k - 1] + v[k - 1] * (t[k] - t[k - 1])
        return cls(t, p, v[-1].copy())

    @classmethod
    def from_waypoints(cls, times: Sequence[float], positions: Sequence[Sequence[float]]) -> PiecewiseLinearReference:
        """Straight lines between waypoints ``(times[k], positions[k])``; at rest after the last."""
        t = np.asarray(times, float)
        p = np.asarray(positions, float).reshape(len(t), -1)
        return cls(t, p, np.zeros(p.shape[1]))

    @property
    def dimension(self) -> int:
        return int(self.positions.shape[1])

    def _velocity_table(self) -> Array:
        dt = np.diff(self.times)
        v = np.diff(self.positions, axis=0) / dt[:, None] if len(dt) else np.empty((0, self.dimension))
        return np.vstack([v, self.final_velocity[None, :]])

    def sample(self, t0: float, dt: float, n: int, preview: bool = True) -> Array:
        ts = t0 + dt * np.arange(n)
        vel = self._velocity_table()
        if preview:
            k = np.clip(np.searchsorted(self.times, ts, side="right") - 1, 0, None)
        else:
            k0 = max(int(np.searchsorted(self.times, t0, side="right")) - 1, 0)
            k = np.full(n, k0)
        pos = self.positions[k] + vel[k] * (ts - self.times[k])[:, None]
        return np.hstack([pos, vel[k]])


@dataclass(frozen=True)
class FunctionReference:
    """A reference given as a Python function of time (Python API only).

    Parameters
    ----------
    fn : callable
        ``fn(t) -> (position, velocity)``, each of shape (dimension,).
    """

    fn: Callable[[float], tuple[Sequence[float], Sequence[float]]]

    def sample(self, t0: float, dt: float, n: int, preview: bool = True) -> Array:
        rows = []
        p0, v0 = (np.asarray(a, float) for a in self.fn(t0))
        for k in range(n):
            t = t0 + k * dt
            if preview:
                p, v = (np.asarray(a, float) for a in self.fn(t))
            else:
                p, v = p0 + v0 * (t - t0), v0
            rows.append(np.concatenate([p, v]))
        return np.asarray(rows)


@dataclass(frozen=True)
class OffsetSchedule:
    """Desired relative positions ``q_i − q_leader(i)`` that change at phase starts.

    Parameters
    ----------
    starts : tuple of float
        Phase start times, s, increasing; the first is the run's start.
    offsets : tuple of mapping
        ``offsets[k][i]``: desired ``q_i − q_leader(i)`` (m) of follower ``i`` in phase ``k``.
    """

    starts: tuple[float, ...]
    offsets: tuple[Mapping[str, Array], ...] = field(default_factory=tuple)

    def phase_at(self, t: float) -> int:
        """Index of the phase in force at time ``t``."""
        return max(int(np.searchsorted(np.asarray(self.starts), t, side="right")) - 1, 0)

    def offset(self, vehicle: str, t: float) -> Array:
        """Desired relative position of ``vehicle`` to its leader at time ``t``, m."""
        return self.offsets[self.phase_at(t)][vehicle]

    def sample(self, vehicle: str, t0: float, dt: float, n: int, preview: bool = True) -> Array:
        """Desired relative positions at ``t0 + k dt``, shape (n, dimension)."""
        if not preview:
            return np.tile(self.offset(vehicle, t0), (n, 1))
        ts = t0 + dt * np.arange(n)
        k = np.clip(np.searchsorted(np.asarray(self.starts), ts, side="right") - 1, 0, None)
        table = np.asarray([o[vehicle] for o in self.offsets])
        return table[k]
