"""Watching a run while it goes: what the simulator tells an observer, and real-time pacing.

:meth:`Simulator.run <flotilla.sim.simulator.Simulator.run>` (and so the plant
process of ``flotilla agents``, which runs the same loop) calls an
:class:`Observer`: :meth:`~Observer.start` before the first update,
:meth:`~Observer.update` after each update interval has been simulated, and
:meth:`~Observer.finish` with the :class:`~flotilla.sim.result.Result`. Nothing
in ``sim/`` knows who watches: the live Foxglove server (:mod:`flotilla.live`) is
one observer, :class:`Pacer` (``flotilla run --realtime``) another.

An observer must not keep or modify the arrays of a :class:`Step` beyond the call
(they are views of the run's own logs) and should be cheap: the run waits for it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from flotilla.models.base import Array
from flotilla.sim.result import Result


@dataclass(frozen=True)
class Step:
    """One update interval ``[t_k, t_{k+1})`` of a run, as the simulator logged it.

    Attributes
    ----------
    k : int
        Update index.
    t : float
        ``t_k``, s.
    t_end : float
        ``t_{k+1}``, s.
    times : ndarray, shape (S,)
        Log times of the interval (``times[0] == t``), s.
    states : ndarray, shape (S, V, n_x)
        True states at those times.
    errors : ndarray, shape (S, V, n_x)
        True errors at those times.
    plans : ndarray, shape (V, N, n_u), or None
        Each vehicle's planned inputs at ``t_k`` (None before the first plan).
    solve_times : ndarray, shape (C,)
        Wall time of each controller's solve at ``t_k``, s (0 when it did not plan).
    statuses : ndarray of str, shape (C,)
        Each controller's status at ``t_k``.
    """

    k: int
    t: float
    t_end: float
    times: Array
    states: Array
    errors: Array
    plans: Array | None
    solve_times: Array
    statuses: Any


class Observer(Protocol):
    """What :meth:`Simulator.run <flotilla.sim.simulator.Simulator.run>` calls while it runs."""

    def start(self, sim: Any) -> None:
        """Before the first update; ``sim`` is the :class:`~flotilla.sim.simulator.Simulator`."""
        ...

    def update(self, step: Step) -> None:
        """After update ``step.k``'s interval has been simulated."""
        ...

    def finish(self, result: Result) -> None:
        """After the run (also a stopped one), with its result."""
        ...


class Pacer:
    """Paces simulated time to wall time: simulated ``t`` happens ``t / speed`` s after the start.

    As an :class:`Observer` it waits at the end of each update interval until that
    interval has passed on the wall clock (``flotilla run --realtime``); a run slower
    than real time is not held back further.

    Parameters
    ----------
    speed : float
        Simulated seconds per wall second (1: real time).
    clock, sleep : callable, optional
        ``time.monotonic`` and ``time.sleep`` unless given (for tests).

    Examples
    --------
    >>> now = [0.0]
    >>> p = Pacer(2.0, clock=lambda: now[0], sleep=lambda s: now.__setitem__(0, now[0] + s))
    >>> p.wait(0.0); p.wait(3.0); now[0]
    1.5
    >>> p.late(3.0)
    0.0
    """

    def __init__(
        self,
        speed: float = 1.0,
        clock: Callable[[], float] | None = None,
        sleep: Callable[[float], None] | None = None,
    ) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed}")
        self.speed = float(speed)
        self.clock = clock or time.monotonic
        self.sleep = sleep or time.sleep
        self._origin: float | None = None

    def wait(self, t: float) -> None:
        """Sleep until simulated time ``t`` is due (the first call sets the origin)."""
        now = self.clock()
        if self._origin is None:
            self._origin = now - t / self.speed
        due = self._origin + t / self.speed
        if due > now:
            self.sleep(due - now)

    def late(self, t: float) -> float:
        """How far behind wall time simulated time ``t`` is, s (0 before the first wait)."""
        if self._origin is None:
            return 0.0
        return max(0.0, self.clock() - (self._origin + t / self.speed))

    # -- the Observer protocol ---------------------------------------------------------------
    def start(self, sim: Any) -> None:
        """Nothing to set up (the origin is the first update)."""
        self._origin = None

    def update(self, step: Step) -> None:
        """Wait until the end of the interval is due."""
        if self._origin is None:
            self.wait(step.t)
        self.wait(step.t_end)

    def finish(self, result: Result) -> None:
        """Nothing to close."""


class Observers:
    """Several observers called in turn (in the order given).

    Parameters
    ----------
    observers : sequence of Observer
    """

    def __init__(self, observers: Sequence[Observer]) -> None:
        self.observers = list(observers)

    def start(self, sim: Any) -> None:
        """Start each."""
        for o in self.observers:
            o.start(sim)

    def update(self, step: Step) -> None:
        """Update each."""
        for o in self.observers:
            o.update(step)

    def finish(self, result: Result) -> None:
        """Finish each."""
        for o in self.observers:
            o.finish(result)


__all__ = ["Observer", "Observers", "Pacer", "Step"]
