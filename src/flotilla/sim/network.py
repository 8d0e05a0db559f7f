"""The message layer: the only way controllers learn of each other.

The ideal network delivers every message at once (it is readable at the next
update). Faults (delay, loss) are a property of the network, not of the
controllers, so the same object serves the in-process simulator and, later,
the multi-process runtime.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from flotilla.control.base import AssumedControl, Inbox


@dataclass
class NetworkStats:
    """Counters of what the network did."""

    sent: int = 0
    delivered: int = 0
    dropped: int = 0


@dataclass
class Network:
    """Broadcast network holding the latest delivered message of each sender.

    Parameters
    ----------
    delay : float
        Fixed delivery delay, s (0: readable at the next update).
    loss : float
        Probability that a message is lost, in [0, 1).
    rng : numpy.random.Generator, optional
        Source of randomness for losses (required when ``loss > 0``).
    """

    delay: float = 0.0
    loss: float = 0.0
    rng: np.random.Generator | None = None
    stats: NetworkStats = field(default_factory=NetworkStats)

    def __post_init__(self) -> None:
        self._pending: list[tuple[float, int, AssumedControl]] = []
        self._latest: dict[str, AssumedControl] = {}
        self._counter = 0
        if self.loss > 0 and self.rng is None:
            raise ValueError("a lossy network needs a random generator")

    def send(self, messages: Iterable[AssumedControl], t: float) -> None:
        """Hand messages sent at time ``t`` to the network."""
        for msg in messages:
            self.stats.sent += 1
            if self.loss > 0:
                assert self.rng is not None
                if self.rng.random() < self.loss:
                    self.stats.dropped += 1
                    continue
            self._pending.append((t + self.delay, self._counter, msg))
            self._counter += 1

    def inbox(self, receiver_neighbors: Iterable[str], t: float) -> Inbox:
        """Deliver what is due by ``t`` and return the receiver's view of its neighbours."""
        if self._pending:
            due = [x for x in self._pending if x[0] <= t + 1e-12]
            if due:
                self._pending = [x for x in self._pending if x[0] > t + 1e-12]
                for _, _, msg in sorted(due, key=lambda x: (x[0], x[1])):
                    old = self._latest.get(msg.sender)
                    if old is None or msg.t0 >= old.t0:
                        self._latest[msg.sender] = msg
                    self.stats.delivered += 1
        return Inbox({s: self._latest[s] for s in receiver_neighbors if s in self._latest})
