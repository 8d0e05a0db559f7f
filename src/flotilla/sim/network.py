"""The message layer: the only way controllers learn of each other.

A :class:`Network` carries :class:`~flotilla.control.base.AssumedControl` messages
from senders to the receivers that listen to them. Each (sender, receiver) link
has its own fate, drawn from a :class:`FaultModel`:

- **delay**: a message sent at ``t`` is due at ``t + delay + jitter · U`` (``U``
  uniform on [0, 1)); a receiver reads it at its first update at or after that
  (delay 0: at the next update, as in Algorithm 1);
- **loss**: it never arrives, with probability ``loss``;
- **reordering**: with probability ``reorder`` it is held back a further
  ``reorder_delay``, so a later message can overtake it;
- **duplication**: with probability ``duplicate`` a second copy arrives, with its
  own jitter;
- **outages**: a vehicle whose process is down (``[start, end)``) neither sends nor
  receives; when it comes back its mailbox starts empty.

Each receiver keeps only the newest message of each sender (by send time): a copy
of a message it already holds, or one older than it, is discarded and counted.
What a controller does with an old message is the inbox's business
(:meth:`~flotilla.control.base.Inbox.assumed_controls` shifts it in time), and
every time a receiver has to rely on an older message than its neighbour last
sent, the network counts a *stale use*.

Fates are pseudo-random but *stateless*: the fate of the message sent by ``s`` to
``r`` at ``t`` is drawn from a generator seeded with (run seed, ``s``, ``r``,
``t``). The same fault realisation therefore comes out whatever the order in
which messages are handled: in the in-process simulator and in the
multi-process runtime (:mod:`flotilla.runtime`, where every agent process holds
its own :class:`Mailbox`), and across a sweep over the loss rate the messages
lost at a higher rate include those lost at a lower one.
"""

from __future__ import annotations

import heapq
import math
import zlib
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from flotilla.control.base import AssumedControl, Inbox

#: Tolerance on "due by t", s.
TIME_TOL = 1e-12
#: Stream tag that separates the network's random numbers from the sensors'.
_TAG = 0x6E6574


def _id_hash(name: str) -> int:
    return zlib.crc32(name.encode("utf-8"))


def _tick(t: float) -> int:
    """A send time as an integer key (microseconds; times are never negative)."""
    return int(round(max(t, 0.0) * 1e6))


@dataclass(frozen=True)
class Outage:
    """A vehicle's process is down on ``[start, end)`` and restarted at ``end``.

    Parameters
    ----------
    vehicle : str
    start : float
        Time at which the process is killed, s.
    end : float
        Time at which it is restarted, s (``inf``: never).
    """

    vehicle: str
    start: float
    end: float = math.inf

    def covers(self, t: float) -> bool:
        """True when the vehicle is down at ``t``."""
        return self.start - TIME_TOL <= t < self.end - TIME_TOL


@dataclass(frozen=True)
class FaultModel:
    """What can go wrong between vehicles (all zero: the ideal network).

    Parameters
    ----------
    delay : float
        Fixed delivery delay, s.
    jitter : float
        Random extra delay, uniform on ``[0, jitter)``, s.
    loss : float
        Probability that a message is lost on a link, in [0, 1).
    duplicate : float
        Probability that a second copy is delivered, in [0, 1].
    reorder : float
        Probability that a message is held back by ``reorder_delay``, in [0, 1].
    reorder_delay : float
        s (the scenario's default is one update period).
    outages : tuple of Outage
    """

    delay: float = 0.0
    jitter: float = 0.0
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_delay: float = 0.0
    outages: tuple[Outage, ...] = ()

    def __post_init__(self) -> None:
        for name in ("delay", "jitter", "reorder_delay"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and non-negative, got {v}")
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"loss must be in [0, 1), got {self.loss}")
        for name in ("duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v}")

    @property
    def random(self) -> bool:
        """True when message fates need random numbers."""
        return bool(self.jitter or self.loss or self.duplicate or self.reorder)

    @property
    def ideal(self) -> bool:
        """True for the ideal network: no delay, no loss, no outage."""
        return not (self.random or self.delay or self.outages)

    def down(self, vehicle: str, t: float) -> bool:
        """True when ``vehicle``'s process is down at ``t``."""
        return any(o.vehicle == vehicle and o.covers(t) for o in self.outages)

    def fate(self, seed: int, sender: str, receiver: str, t_sent: float) -> tuple[float, ...]:
        """Delivery times of the message ``sender`` sends ``receiver`` at ``t_sent``.

        Returns
        -------
        tuple of float
            Empty when the message is lost; two times when it is duplicated. The
            first copy is held back by ``reorder_delay`` when reordered.

        Examples
        --------
        >>> FaultModel().fate(0, "1", "2", 0.4)
        (0.4,)
        >>> FaultModel(delay=0.3).fate(0, "1", "2", 0.4)
        (0.7,)
        >>> lossy = FaultModel(loss=0.5)
        >>> lossy.fate(7, "1", "2", 0.4) == lossy.fate(7, "1", "2", 0.4)  # stateless
        True
        """
        return self.fate_detail(seed, sender, receiver, t_sent)[0]

    def fate_detail(
        self, seed: int, sender: str, receiver: str, t_sent: float
    ) -> tuple[tuple[float, ...], bool]:
        """:meth:`fate`, and whether the (first) copy was held back for reordering."""
        if not self.random:
            return (t_sent + self.delay,), False
        u = self.draws(seed, sender, receiver, t_sent)
        if u[0] < self.loss:
            return (), False
        first = t_sent + self.delay + self.jitter * u[1]
        held = bool(u[2] < self.reorder and self.reorder_delay > 0)
        if held:
            first += self.reorder_delay
        if u[3] < self.duplicate:
            return (first, t_sent + self.delay + self.jitter * u[4]), held
        return (first,), held

    @staticmethod
    def draws(seed: int, sender: str, receiver: str, t_sent: float) -> Any:
        """The five uniforms behind one fate: loss, jitter, reorder, duplicate, duplicate's jitter."""
        key = [int(seed), _TAG, _id_hash(sender), _id_hash(receiver), _tick(t_sent)]
        return np.random.default_rng(key).random(5)


@dataclass
class NetworkStats:
    """Counters of what the network did (summed over links).

    Attributes
    ----------
    sent : int
        Messages handed to the network.
    posted : int
        Message-link pairs: one per message and receiver that listens to its sender.
    delivered : int
        Copies that reached a receiver (duplicates included).
    dropped : int
        Messages lost on a link.
    duplicated : int
        Extra copies made.
    held_back : int
        Messages held back (reordering).
    discarded_duplicate : int
        Copies discarded on arrival: the receiver already held that message.
    discarded_stale : int
        Messages discarded on arrival: the receiver held a newer one.
    stale_uses : int
        Updates at which a receiver relied on an older message (or none) than its
        neighbour had last sent.
    """

    sent: int = 0
    posted: int = 0
    delivered: int = 0
    dropped: int = 0
    duplicated: int = 0
    held_back: int = 0
    discarded_duplicate: int = 0
    discarded_stale: int = 0
    stale_uses: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict."""
        return asdict(self)

    def add(self, other: dict[str, int]) -> None:
        """Add counters given as a dict (e.g. reported by an agent process)."""
        for k, v in other.items():
            if hasattr(self, k):
                setattr(self, k, getattr(self, k) + int(v))


class Mailbox:
    """One receiver's end of the network: messages in flight and the newest of each sender.

    Parameters
    ----------
    receiver : str
        The receiver's name (its controller's first vehicle).
    faults : FaultModel
    seed : int
        The run's seed (fates are drawn from it).
    stats : NetworkStats, optional
        Counters to add to (shared by every mailbox of a network).
    events : list of dict, optional
        Fault events are appended here.
    """

    def __init__(
        self,
        receiver: str,
        faults: FaultModel,
        seed: int,
        stats: NetworkStats | None = None,
        events: list[dict[str, Any]] | None = None,
    ) -> None:
        self.receiver = receiver
        self.faults = faults
        self.seed = seed
        self.stats = stats if stats is not None else NetworkStats()
        self.events = events if events is not None else []
        self.clear()

    def clear(self) -> None:
        """Forget everything (a restarted process starts with an empty mailbox)."""
        self._pending: list[tuple[float, float, str, int, int, AssumedControl]] = []
        self._latest: dict[str, tuple[float, AssumedControl]] = {}
        self._last_sent: dict[str, float] = {}
        self._n = 0

    def post(self, msg: AssumedControl, t_sent: float) -> None:
        """A message sent at ``t_sent`` enters this receiver's link: decide its fate."""
        st = self.stats
        st.posted += 1
        s = msg.sender
        prev = self._last_sent.get(s)
        if prev is None or t_sent > prev:
            self._last_sent[s] = t_sent
        times, held_back = self.faults.fate_detail(self.seed, s, self.receiver, t_sent)
        if not times:
            st.dropped += 1
            self.events.append(
                {"t": t_sent, "kind": "message_lost", "sender": s, "receiver": self.receiver}
            )
            return
        if held_back:
            st.held_back += 1
            self.events.append(
                {"t": t_sent, "kind": "message_held_back", "sender": s, "receiver": self.receiver}
            )
        if len(times) > 1:
            st.duplicated += 1
            self.events.append(
                {"t": t_sent, "kind": "message_duplicated", "sender": s, "receiver": self.receiver}
            )
        for copy, due in enumerate(times):
            heapq.heappush(self._pending, (due, t_sent, s, copy, self._n, msg))
            self._n += 1

    def inbox(self, neighbors: Iterable[str] | None, t: float) -> Inbox:
        """Deliver what is due by ``t``; the receiver's view of ``neighbors`` (all senders if None)."""
        st = self.stats
        pending, latest = self._pending, self._latest
        while pending and pending[0][0] <= t + TIME_TOL:
            due, t_sent, s, _, _, msg = heapq.heappop(pending)
            st.delivered += 1
            held = latest.get(s)
            if held is None or t_sent > held[0]:
                latest[s] = (t_sent, msg)
            elif t_sent == held[0]:
                st.discarded_duplicate += 1
                self.events.append(
                    {
                        "t": due,
                        "kind": "duplicate_discarded",
                        "sender": s,
                        "receiver": self.receiver,
                    }
                )
            else:
                st.discarded_stale += 1
                self.events.append(
                    {"t": due, "kind": "stale_discarded", "sender": s, "receiver": self.receiver}
                )
        names = list(latest) if neighbors is None else neighbors
        out: dict[str, AssumedControl] = {}
        for s in names:
            held = latest.get(s)
            if held is not None:
                out[s] = held[1]
            last = self._last_sent.get(s)
            if last is not None and last < t - TIME_TOL and (held is None or held[0] < last):
                st.stale_uses += 1
                self.events.append(
                    {
                        "t": t,
                        "kind": "stale_assumed",
                        "sender": s,
                        "receiver": self.receiver,
                        "age": None if held is None else t - held[0],
                    }
                )
        return Inbox(out)


class Network:
    """The network of a run: one :class:`Mailbox` per receiver, fates from a :class:`FaultModel`.

    Parameters
    ----------
    faults : FaultModel, optional
        Default: the ideal network.
    seed : int
        The run's seed.

    Notes
    -----
    Receivers declare whom they listen to with :meth:`subscribe` before the run (the
    simulator does it for every controller). A receiver that never subscribed is
    subscribed at its first :meth:`inbox` call; ``receiver=None`` is one shared
    receiver that listens to everyone.
    """

    def __init__(self, faults: FaultModel | None = None, seed: int = 0) -> None:
        self.faults = faults if faults is not None else FaultModel()
        self.seed = int(seed)
        self.stats = NetworkStats()
        self.events: list[dict[str, Any]] = []
        self._boxes: dict[str | None, Mailbox] = {}
        self._listeners: dict[str, list[Mailbox]] = {}
        self._everyone: list[Mailbox] = []
        self._detached: set[str | None] = set()

    def subscribe(self, receiver: str | None, neighbors: Iterable[str] | None) -> Mailbox:
        """Declare that ``receiver`` listens to ``neighbors`` (everyone if None)."""
        box = self._boxes.get(receiver)
        if box is None:
            box = Mailbox(receiver or "*", self.faults, self.seed, self.stats, self.events)
            self._boxes[receiver] = box
            if neighbors is None:
                self._everyone.append(box)
            else:
                for s in neighbors:
                    self._listeners.setdefault(s, []).append(box)
        return box

    def send(self, messages: Iterable[AssumedControl], t: float) -> None:
        """Hand messages sent at time ``t`` to the network."""
        for msg in messages:
            self.stats.sent += 1
            for box in self._listeners.get(msg.sender, ()):
                if box.receiver not in self._detached:
                    box.post(msg, t)
            for box in self._everyone:
                box.post(msg, t)

    def inbox(
        self, receiver_neighbors: Iterable[str], t: float, receiver: str | None = None
    ) -> Inbox:
        """Deliver what is due by ``t`` and return the receiver's view of its neighbours."""
        neighbors = tuple(receiver_neighbors)
        box = self._boxes.get(receiver)
        if box is None:
            box = self.subscribe(receiver, None if receiver is None else neighbors)
        return box.inbox(neighbors, t)

    def down(self, vehicle: str, t: float) -> bool:
        """True when ``vehicle``'s process is down at ``t`` (see :class:`Outage`)."""
        return self.faults.down(vehicle, t)

    def detach(self, receiver: str) -> None:
        """``receiver``'s process went down: it hears nothing until :meth:`attach`."""
        self._detached.add(receiver)
        box = self._boxes.get(receiver)
        if box is not None:
            box.clear()

    def attach(self, receiver: str) -> None:
        """``receiver``'s process is back, with an empty mailbox."""
        self._detached.discard(receiver)
        box = self._boxes.get(receiver)
        if box is not None:
            box.clear()


__all__ = ["FaultModel", "Mailbox", "Network", "NetworkStats", "Outage"]
