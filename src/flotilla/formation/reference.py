"""Leader references and formation schedules (phases in time).

A reference returns the desired full state of a double- or single-integrator
leader: positions, and velocities where the model has them.
"""

from __future__ import annotations

import bisect
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


class Reference(Protocol):
    """A desired trajectory of positions (and velocities) in time."""

    def state(self, t: float) -> Array:
        """Desired positions then velocities at time ``t``, shape (2 * dimension,)."""
        ...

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

    def __post_init__(self) -> None:
        dt = np.diff(self.times)
        d = self.positions.shape[1]
        v = np.diff(self.positions, axis=0) / dt[:, None] if len(dt) else np.empty((0, d))
        object.__setattr__(self, "_vel", np.vstack([v, self.final_velocity[None, :]]))
        object.__setattr__(self, "_knots", tuple(float(t) for t in self.times))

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
    def from_waypoints(
        cls, times: ArrayLike, positions: ArrayLike
    ) -> PiecewiseLinearReference:
        """Straight lines between waypoints ``(times[k], positions[k])``; at rest after the last."""
        t = np.asarray(times, float)
        p = np.asarray(positions, float).reshape(len(t), -1)
        return cls(t, p, np.zeros(p.shape[1]))

    @property
    def dimension(self) -> int:
        return int(self.positions.shape[1])

    def state(self, t: float) -> Array:
        """Desired positions then velocities at ``t``, shape (2 * dimension,)."""
        k = max(bisect.bisect_right(self._knots, t + 1e-12) - 1, 0)  # type: ignore[attr-defined]
        v = self._vel[k]  # type: ignore[attr-defined]
        return np.concatenate((self.positions[k] + v * (t - self._knots[k]), v))  # type: ignore[attr-defined]

    def sample(self, t0: float, dt: float, n: int, preview: bool = True) -> Array:
        """Desired states at ``t0 + k dt``, shape (n, 2 * dimension); see :meth:`Reference.sample`."""
        vel: Array = self._vel  # type: ignore[attr-defined]
        k0 = max(bisect.bisect_right(self._knots, t0 + 1e-12) - 1, 0)  # type: ignore[attr-defined]
        ts = t0 + dt * np.arange(n)
        if preview and k0 < len(self._knots) - 1 and ts[-1] >= self._knots[k0 + 1]:  # type: ignore[attr-defined]
            k = np.clip(np.searchsorted(self.times, ts + 1e-12, side="right") - 1, 0, None)
            pos = self.positions[k] + vel[k] * (ts - self.times[k])[:, None]
            return np.hstack([pos, vel[k]])
        out = np.empty((n, 2 * self.positions.shape[1]))
        d = self.positions.shape[1]
        out[:, :d] = self.positions[k0] + np.outer(ts - self.times[k0], vel[k0])
        out[:, d:] = vel[k0]
        return out


@dataclass(frozen=True)
class FunctionReference:
    """A reference given as a Python function of time (Python API only).

    Parameters
    ----------
    fn : callable
        ``fn(t) -> (position, velocity)``, each of shape (dimension,).
    """

    fn: Callable[[float], tuple[Sequence[float], Sequence[float]]]

    def state(self, t: float) -> Array:
        """Desired positions then velocities at ``t``, shape (2 * dimension,)."""
        p, v = self.fn(t)
        return np.concatenate([np.asarray(p, float), np.asarray(v, float)])

    def sample(self, t0: float, dt: float, n: int, preview: bool = True) -> Array:
        """Desired states at ``t0 + k dt``, shape (n, 2 * dimension); see :meth:`Reference.sample`."""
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
        return max(bisect.bisect_right(self.starts, t + 1e-12) - 1, 0)

    def offset(self, vehicle: str, t: float) -> Array:
        """Desired relative position of ``vehicle`` to its leader at time ``t``, m."""
        return self.offsets[self.phase_at(t)][vehicle]

    def sample(self, vehicle: str, t0: float, dt: float, n: int, preview: bool = True) -> Array:
        """Desired relative positions at ``t0 + k dt``, shape (n, dimension)."""
        k0 = self.phase_at(t0)
        if (
            not preview
            or k0 == len(self.starts) - 1
            or t0 + dt * (n - 1) < self.starts[k0 + 1] - 1e-12
        ):
            return np.broadcast_to(self.offsets[k0][vehicle], (n, len(self.offsets[k0][vehicle])))
        ts = t0 + dt * np.arange(n)
        k = np.clip(np.searchsorted(np.asarray(self.starts), ts + 1e-12, side="right") - 1, 0, None)
        table = np.asarray([o[vehicle] for o in self.offsets])
        return table[k]
