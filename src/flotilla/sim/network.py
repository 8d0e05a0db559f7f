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
``r`` at ``t`` is a function of (run seed, ``s``, ``r``, ``t``) alone, five uniforms
from a counter-based generator (:func:`uniforms`: the key hashed by SplitMix64's
mixer, then one counter per uniform). The same fault realisation therefore comes out
whatever the order in which messages are handled, one by one or a block of links at
once: in the in-process simulator (per vehicle or batched, :class:`LinkBlock` draws a
whole block in arrays) and in the multi-process runtime (:mod:`flotilla.runtime`, where
every agent process holds its own :class:`Mailbox`); and across a sweep over the loss
rate the messages lost at a higher rate include those lost at a lower one.
"""

from __future__ import annotations

import heapq
import math
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from flotilla.control.base import AssumedControl, Inbox

if TYPE_CHECKING:
    from flotilla.control.blocks import MessageBlock

Array = NDArray[np.float64]

#: Tolerance on "due by t", s.
TIME_TOL = 1e-12
#: Stream tag that separates the network's random numbers from the sensors'.
_TAG = 0x6E6574


_MASK = (1 << 64) - 1
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
#: uniforms per message fate: loss, jitter, reorder, duplicate, duplicate's jitter
N_DRAWS = 5


def _id_hash(name: str) -> int:
    return zlib.crc32(name.encode("utf-8"))


def _mix(z: NDArray[np.uint64]) -> NDArray[np.uint64]:
    """SplitMix64's output function (Steele, Lea & Flood, OOPSLA 2014): a bijection of
    64-bit words in which every input bit flips about half the output bits."""
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


def uniforms(seed: int, sender_hash: Any, receiver_hash: Any, tick: Any, k: int = N_DRAWS) -> Array:
    """``k`` uniforms on [0, 1) per message, a pure function of its key.

    A counter-based generator: the key (run seed, stream tag, sender, receiver, send
    tick) is folded into one 64-bit word by SplitMix64's mixer, and uniform ``j`` is the
    mixer of that word plus ``j + 1`` golden-ratio increments (SplitMix64's own
    sequence), its top 53 bits scaled to [0, 1). The same key gives the same numbers
    evaluated alone or in an array of any length and order, which the per-vehicle
    mailboxes, the batched link blocks and the agent processes rely on.

    Parameters
    ----------
    seed : int
    sender_hash, receiver_hash, tick : int or array of int
        Broadcast against each other (``_id_hash`` of the names, ``_tick`` of the time).
    k : int

    Returns
    -------
    ndarray, shape (..., k)
    """
    with np.errstate(over="ignore"):
        h = _mix(np.full(np.shape(tick), (int(seed) & _MASK), dtype=np.uint64) ^ _GOLDEN)
        for word in (_TAG, sender_hash, receiver_hash, tick):
            h = _mix(h ^ np.asarray(word, dtype=np.uint64))
        steps = np.arange(1, k + 1, dtype=np.uint64) * _GOLDEN
        out = _mix(h[..., None] + steps)
    return (out >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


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
        return uniforms(seed, _id_hash(sender), _id_hash(receiver), _tick(t_sent))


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


class LinkBlock:
    """The mailboxes of a group of receivers as arrays: one row per (sender, receiver) link.

    Receiver ``receivers[i]`` listens to ``senders[i]`` on link ``i``. Every link behaves
    exactly as that receiver's :class:`Mailbox` does for that sender: the same fates
    (drawn per link by :meth:`FaultModel.fate_detail`), the same delivery order, the same
    newest-message rule and the same counters and events; only the bookkeeping is in
    arrays, and a message is an array row instead of an object.

    Parameters
    ----------
    receivers, senders : sequence of str
        One entry per link.
    faults : FaultModel
    seed : int
    stats : NetworkStats
    events : list of dict
    """

    def __init__(
        self,
        receivers: Sequence[str],
        senders: Sequence[str],
        faults: FaultModel,
        seed: int,
        stats: NetworkStats,
        events: list[dict[str, Any]],
    ) -> None:
        if len(receivers) != len(senders):
            raise ValueError("a link block needs one sender per receiver")
        self.receivers = tuple(receivers)
        self.senders = tuple(senders)
        self.faults, self.seed, self.stats, self.events = faults, int(seed), stats, events
        L = len(self.receivers)
        #: sender -> its links; receiver -> its links
        self.links_of = _group(self.senders)
        self.links_to = _group(self.receivers)
        self.detached = np.zeros(L, dtype=bool)
        self._send_hash = np.array([_id_hash(v) for v in self.senders], dtype=np.uint64)
        self._recv_hash = np.array([_id_hash(v) for v in self.receivers], dtype=np.uint64)
        self._from_group: dict[int, NDArray[np.intp]] = {}
        self.clear(np.arange(L))

    def clear(self, links: NDArray[np.intp]) -> None:
        """Forget everything on ``links`` (their receivers restarted with empty mailboxes)."""
        L = len(self.receivers)
        if not hasattr(self, "_held_t"):
            self._held_t = np.full(L, -np.inf)  # send time of the held message (-inf: none)
            self._held_t0 = np.zeros(L)
            self._held_dt = np.ones(L)
            self._held_u: Array | None = None  # (L, N_msg, n_u), allocated at the first message
            self._last_sent = np.full(L, -np.inf)
            self._pending: list[dict[str, Any]] = []
            self._n = 0
        self._held_t[links] = -np.inf
        self._last_sent[links] = -np.inf
        if self._pending and len(links):
            gone = np.zeros(L, dtype=bool)
            gone[links] = True
            self._pending = [_take(c, ~gone[c["link"]]) for c in self._pending]
            self._pending = [c for c in self._pending if c["link"].size]

    def group_links(self, group: tuple[str, ...]) -> NDArray[np.intp]:
        """For each link, the index of its sender in ``group`` (-1: not a member)."""
        key = id(group)
        out = self._from_group.get(key)
        if out is None:
            pos = {v: i for i, v in enumerate(group)}
            out = np.array([pos.get(s, -1) for s in self.senders], dtype=np.intp)
            self._from_group[key] = out
        return out

    def post(
        self,
        links: NDArray[np.intp],
        t_sent: float,
        t0: float,
        dt: float,
        controls: Array,
        rows: NDArray[np.intp],
    ) -> None:
        """Messages sent at ``t_sent`` enter ``links``; link ``links[i]`` carries ``controls[rows[i]]``."""
        keep = ~self.detached[links]
        links, rows = links[keep], rows[keep]
        P = links.size
        if P == 0:
            return
        st = self.stats
        st.posted += P
        np.maximum.at(self._last_sent, links, t_sent)
        f = self.faults
        if not f.random:
            due = np.full(P, t_sent + f.delay)
            copy = np.zeros(P, dtype=np.int64)
            link_c, row_c = links, rows
        else:
            # every link's fate at once, the same numbers as fate_detail one by one
            U = uniforms(self.seed, self._send_hash[links], self._recv_hash[links], _tick(t_sent))
            lost = U[:, 0] < f.loss
            first = t_sent + f.delay + f.jitter * U[:, 1]
            held = (U[:, 2] < f.reorder) & (f.reorder_delay > 0) & ~lost
            first = np.where(held, first + f.reorder_delay, first)
            dup = (U[:, 3] < f.duplicate) & ~lost
            second = t_sent + f.delay + f.jitter * U[:, 4]
            st.dropped += int(lost.sum())
            st.held_back += int(held.sum())
            st.duplicated += int(dup.sum())
            ev = self.events
            for i in np.flatnonzero(lost | held | dup).tolist():  # in link order, as one by one
                s, r = self.senders[links[i]], self.receivers[links[i]]
                if lost[i]:
                    ev.append({"t": t_sent, "kind": "message_lost", "sender": s, "receiver": r})
                    continue
                if held[i]:
                    ev.append({"t": t_sent, "kind": "message_held_back", "sender": s, "receiver": r})
                if dup[i]:
                    ev.append({"t": t_sent, "kind": "message_duplicated", "sender": s, "receiver": r})
            kept = np.flatnonzero(~lost)
            if kept.size == 0:
                return
            copies = 1 + dup[kept].astype(np.int64)
            at = np.repeat(kept, copies)  # each kept link once, a duplicated one twice, in order
            copy = np.arange(at.size, dtype=np.int64) - np.repeat(np.cumsum(copies) - copies, copies)
            due = np.where(copy == 0, first[at], second[at])
            link_c, row_c = links[at], rows[at]
        n = self._n + np.arange(due.size)
        self._n += int(due.size)
        self._pending.append(
            {
                "due": due,
                "link": link_c,
                "row": row_c,
                "copy": copy,
                "n": n,
                "t_sent": t_sent,
                "t0": t0,
                "dt": dt,
                "controls": controls,
            }
        )

    def assumed(self, t: float, links: NDArray[np.intp], N: int, m: int) -> Array:
        """Deliver what is due by ``t`` on ``links``; their assumed controls on ``[t, t + N dt)``.

        Row ``i`` is what :meth:`Inbox.assumed_controls` gives the receiver of
        ``links[i]`` for its sender (zeros when it has heard nothing), shape (len(links), N, m).
        """
        self._deliver(t, links)
        out = np.zeros((links.size, N, m))
        ht = self._held_t[links]
        have = np.flatnonzero(ht > -np.inf)
        if have.size and self._held_u is not None:
            li = links[have]
            shift = np.rint((t - self._held_t0[li]) / self._held_dt[li]).astype(np.intp)
            held = self._held_u
            Nm = held.shape[1]
            lo, hi = int(shift.min()), int(shift.max())
            # the links by how many intervals their message is old (usually one value)
            for s in range(lo, hi + 1) if hi - lo < 8 else np.unique(shift).tolist():
                n = min(N, Nm - s)
                if s < 0 or n <= 0:
                    continue  # a message from the future (zeros, as Inbox), or one too old
                g = slice(None) if lo == hi else np.flatnonzero(shift == s)
                if isinstance(g, np.ndarray) and not g.size:
                    continue
                out[have[g], :n] = held[li[g], s : s + n]
        self._count_stale(t, links)
        return out

    def _deliver(self, t: float, links: NDArray[np.intp]) -> None:
        if not self._pending:
            return
        active = np.zeros(len(self.receivers), dtype=bool)
        active[links] = True
        due_parts: list[dict[str, Any]] = []
        rest: list[dict[str, Any]] = []
        for c in self._pending:
            now = (c["due"] <= t + TIME_TOL) & active[c["link"]]
            if now.all():
                due_parts.append(c)
            elif now.any():
                due_parts.append(_take(c, now))
                rest.append(_take(c, ~now))
            else:
                rest.append(c)
        self._pending = rest
        if not due_parts:
            return
        cat = {k: np.concatenate([c[k] for c in due_parts]) for k in ("due", "link", "row", "copy", "n")}
        sizes = [c["link"].size for c in due_parts]
        part = np.repeat(np.arange(len(due_parts)), sizes)
        ts = np.repeat([c["t_sent"] for c in due_parts], sizes)
        order = np.lexsort((cat["n"], cat["copy"], ts, cat["due"], cat["link"]))
        link, ts, part, row, due = cat["link"][order], ts[order], part[order], cat["row"][order], cat["due"][order]
        st = self.stats
        st.delivered += int(link.size)
        # the j-th due message of every link in one pass (a link rarely has more than two)
        first = np.r_[True, link[1:] != link[:-1]]
        starts = np.flatnonzero(first)
        pos = np.arange(link.size) - np.repeat(starts, np.diff(np.r_[starts, link.size]))
        for j in range(int(pos.max()) + 1):
            sel = np.flatnonzero(pos == j)
            li, tj = link[sel], ts[sel]
            held = self._held_t[li]
            newer = tj > held
            same = tj == held
            for k in sel[same].tolist():
                self.stats.discarded_duplicate += 1
                self.events.append(
                    {
                        "t": float(due[k]),
                        "kind": "duplicate_discarded",
                        "sender": self.senders[link[k]],
                        "receiver": self.receivers[link[k]],
                    }
                )
            for k in sel[~newer & ~same].tolist():
                self.stats.discarded_stale += 1
                self.events.append(
                    {
                        "t": float(due[k]),
                        "kind": "stale_discarded",
                        "sender": self.senders[link[k]],
                        "receiver": self.receivers[link[k]],
                    }
                )
            acc = sel[newer]
            if not acc.size:
                continue
            la = link[acc]
            self._held_t[la] = ts[acc]
            for p in np.unique(part[acc]).tolist():
                c = due_parts[p]
                ka = acc[part[acc] == p]
                lk = link[ka]
                ctrl = c["controls"]
                if self._held_u is None:
                    self._held_u = np.zeros((len(self.receivers), *ctrl.shape[1:]))
                if ctrl.shape[1:] != self._held_u.shape[1:]:
                    raise ValueError("a link block needs messages of one shape")
                self._held_u[lk] = ctrl[row[ka]]
                self._held_t0[lk] = c["t0"]
                self._held_dt[lk] = c["dt"]

    def _count_stale(self, t: float, links: NDArray[np.intp]) -> None:
        last = self._last_sent[links]
        stale = (last > -np.inf) & (last < t - TIME_TOL) & (self._held_t[links] < last)
        idx = np.flatnonzero(stale)
        if not idx.size:
            return
        self.stats.stale_uses += int(idx.size)
        ht = self._held_t[links[idx]]
        for i, h in zip(links[idx].tolist(), ht.tolist()):
            self.events.append(
                {
                    "t": t,
                    "kind": "stale_assumed",
                    "sender": self.senders[i],
                    "receiver": self.receivers[i],
                    "age": None if h == -np.inf else t - h,
                }
            )


def _group(names: Sequence[str]) -> dict[str, NDArray[np.intp]]:
    """Indices of each distinct name."""
    out: dict[str, list[int]] = {}
    for i, s in enumerate(names):
        out.setdefault(s, []).append(i)
    return {s: np.asarray(v, dtype=np.intp) for s, v in out.items()}


def _take(chunk: dict[str, Any], mask: NDArray[np.bool_]) -> dict[str, Any]:
    """The entries ``mask`` of a pending chunk."""
    out = dict(chunk)
    for k in ("due", "link", "row", "copy", "n"):
        out[k] = chunk[k][mask]
    return out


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
        self._blocks: list[LinkBlock] = []
        self._group_sets: dict[int, frozenset[str]] = {}

    def subscribe_block(self, receivers: Sequence[str], senders: Sequence[str]) -> LinkBlock:
        """Declare links ``senders[i] -> receivers[i]`` kept as arrays (see :class:`LinkBlock`).

        The same links declared again give the same block (as :meth:`subscribe` does).
        """
        for known in self._blocks:
            if known.receivers == tuple(receivers) and known.senders == tuple(senders):
                return known
        block = LinkBlock(receivers, senders, self.faults, self.seed, self.stats, self.events)
        for r in block.links_to:
            if r in self._detached:
                block.detached[block.links_to[r]] = True
        self._blocks.append(block)
        return block

    def send_block(self, block: MessageBlock, t: float) -> None:
        """Hand the messages of a :class:`~flotilla.control.blocks.MessageBlock` sent at ``t`` to the network.

        Every link's fate is drawn as for the per-vehicle messages the block stands for.
        """
        S = len(block)
        if S == 0:
            return
        self.stats.sent += S
        group = block.group
        pos = np.full(len(group), -1, dtype=np.intp)
        pos[block.rows] = np.arange(S)
        for lb in self._blocks:
            gl = lb.group_links(group)
            member = np.flatnonzero(gl >= 0)
            r = pos[gl[member]]
            hit = r >= 0
            if hit.any():
                lb.post(member[hit], t, block.t0, block.dt, block.controls, r[hit])
        # receivers with their own mailboxes that listen to members of the group
        members = self._group_sets.get(id(group))
        if members is None:
            members = frozenset(group)
            self._group_sets[id(group)] = members
        if self._everyone or not members.isdisjoint(self._listeners):
            for msg in block.messages():
                self._post_boxes(msg, t)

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
            self._post_boxes(msg, t)
            self._post_blocks(msg, t)

    def _post_boxes(self, msg: AssumedControl, t: float) -> None:
        for box in self._listeners.get(msg.sender, ()):
            if box.receiver not in self._detached:
                box.post(msg, t)
        for box in self._everyone:
            box.post(msg, t)

    def _post_blocks(self, msg: AssumedControl, t: float) -> None:
        for lb in self._blocks:
            links = lb.links_of.get(msg.sender)
            if links is not None:
                rows = np.zeros(links.size, dtype=np.intp)
                lb.post(links, t, msg.t0, msg.dt, msg.controls[None], rows)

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
        for lb in self._blocks:
            links = lb.links_to.get(receiver)
            if links is not None:
                lb.detached[links] = True
                lb.clear(links)

    def attach(self, receiver: str) -> None:
        """``receiver``'s process is back, with an empty mailbox."""
        self._detached.discard(receiver)
        box = self._boxes.get(receiver)
        if box is not None:
            box.clear()
        for lb in self._blocks:
            links = lb.links_to.get(receiver)
            if links is not None:
                lb.detached[links] = False
                lb.clear(links)


__all__ = ["FaultModel", "LinkBlock", "Mailbox", "Network", "NetworkStats", "Outage"]
