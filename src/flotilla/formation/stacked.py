"""Many leader references evaluated at once.

A fleet of leaders (the antipodal swap: every vehicle a leader) evaluates every
reference at every plant step (the logged errors) and every update (the controllers'
parameters). One :meth:`~flotilla.formation.reference.PiecewiseLinearReference.state`
call per vehicle costs ~3 µs of Python, 3 ms per step at 1,000 vehicles; stacked in
arrays it is one gather. :class:`StackedReferences` does the same arithmetic as
:meth:`PiecewiseLinearReference.state` (the same operations on the same numbers, so the
same bits), for any mix of knot counts; references of another kind are evaluated one
by one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from flotilla.formation.reference import PiecewiseLinearReference, Reference
from flotilla.models.base import Array


class StackedReferences:
    """``state(t)`` of many references, as one array.

    Parameters
    ----------
    references : sequence of Reference
        In the order of the rows of :meth:`states`.

    Examples
    --------
    >>> a = PiecewiseLinearReference.from_waypoints([0.0, 2.0], [[0.0, 0.0], [2.0, 0.0]])
    >>> b = PiecewiseLinearReference.from_velocity_phases([1.0, 1.0], [0.0], [[0.0, 1.0]])
    >>> StackedReferences([a, b]).states(1.0).tolist()
    [[1.0, 0.0, 1.0, 0.0], [1.0, 2.0, 0.0, 1.0]]
    """

    def __init__(self, references: Sequence[Reference]) -> None:
        self.references = tuple(references)
        self.count = len(self.references)
        pw = [r for r in self.references if isinstance(r, PiecewiseLinearReference)]
        dims = {r.dimension for r in pw}
        #: True when every reference is piecewise linear of one dimension (one gather per call)
        self.stacked = len(pw) == self.count and len(dims) == 1
        if not self.stacked:
            return
        d = dims.pop()
        K = max(int(r.times.shape[0]) for r in pw)
        self._knots = np.full((self.count, K), np.inf)  # padding knots are never passed
        self._pos = np.zeros((self.count, K, d))
        self._vel = np.zeros((self.count, K, d))
        for i, r in enumerate(pw):
            k = int(r.times.shape[0])
            self._knots[i, :k] = r.times
            self._pos[i, :k] = r.positions
            self._vel[i, :k] = r._vel  # type: ignore[attr-defined]
        self._rows = np.arange(self.count)
        self._d = d

    def states(self, t: float) -> Array:
        """Desired positions then velocities of every reference at ``t``, shape (count, 2 d)."""
        if not self.stacked:
            return np.asarray([r.state(t) for r in self.references], float).reshape(self.count, -1)
        # bisect_right(knots, t + 1e-12) - 1, floored at 0: the knots passed, minus one
        k = np.maximum((self._knots <= t + 1e-12).sum(axis=1) - 1, 0)
        i = self._rows
        v = self._vel[i, k]
        out = np.empty((self.count, 2 * self._d))
        out[:, : self._d] = self._pos[i, k] + v * (t - self._knots[i, k])[:, None]
        out[:, self._d :] = v
        return out


__all__ = ["StackedReferences"]
