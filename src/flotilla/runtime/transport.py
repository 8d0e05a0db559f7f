"""Zenoh transport of :mod:`flotilla.runtime`: session configuration, key space, a receive queue.

Every process is a Zenoh **peer** that listens on exactly one explicit endpoint
(``tls/127.0.0.1:<port>`` by default, ``tcp/`` with ``--insecure``: nothing listens
beyond loopback unless the user gives another host) and connects explicitly to the
endpoints it needs: an
agent to the plant and to the agents whose messages it reads; multicast and gossip
scouting are off, so the links are exactly the communication graph plus a star to
the plant. The key space of a run is::

    flotilla/<run-id>/<agent>/measurement    plant -> agent
    flotilla/<run-id>/<agent>/control        agent -> plant
    flotilla/<run-id>/<vehicle>/plan         agent -> the agents that listen to <vehicle>
"""

from __future__ import annotations

import errno
import json
import queue
import random
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

#: Prefix of every key.
ROOT = "flotilla"


def chunk(name: str) -> str:
    """A name made safe as one key-expression chunk (percent-encoded).

    Examples
    --------
    >>> chunk("leader 1/a")
    'leader%201%2Fa'
    """
    return quote(name, safe="") or "%00"


@dataclass(frozen=True)
class Keys:
    """The key space of one run.

    Parameters
    ----------
    run : str
        Run id.

    Examples
    --------
    >>> Keys("ab12").plan("3")
    'flotilla/ab12/3/plan'
    """

    run: str

    def measurement(self, agent: str) -> str:
        """Plant → agent."""
        return f"{ROOT}/{chunk(self.run)}/{chunk(agent)}/measurement"

    def control(self, agent: str) -> str:
        """Agent → plant."""
        return f"{ROOT}/{chunk(self.run)}/{chunk(agent)}/control"

    def plan(self, vehicle: str) -> str:
        """Agent → listeners of ``vehicle``."""
        return f"{ROOT}/{chunk(self.run)}/{chunk(vehicle)}/plan"

    def heartbeat(self, agent: str) -> str:
        """Agent → plant: its heartbeat (:mod:`flotilla.runtime.liveness`)."""
        return f"{ROOT}/{chunk(self.run)}/{chunk(agent)}/heartbeat"

    def all_controls(self) -> str:
        """Every agent's control key (the plant subscribes to this)."""
        return f"{ROOT}/{chunk(self.run)}/*/control"

    def name_in(self, key: str) -> str:
        """The (encoded) agent or vehicle chunk of a key of this run."""
        parts = key.split("/")
        return parts[2] if len(parts) == 4 else ""


def _ephemeral_range() -> tuple[int, int]:
    try:
        lo, hi = (int(x) for x in Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
        return lo, hi
    except (OSError, ValueError):
        return 32768, 60999


def port_in_use(host: str, port: int) -> bool:
    """True when a TCP socket cannot bind ``host:port`` now (another process listens there)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as e:
            return e.errno in (errno.EADDRINUSE, errno.EACCES)
    return False


def host_problem(host: str) -> str | None:
    """Why no process of a run could listen on ``host`` (None when one can).

    ``host`` must be an IPv4 or IPv6 address or a name that resolves, and an address of
    this machine (a TCP socket binds it); checked before any process starts, so that a bad
    ``--host`` is one line, never a transport's traceback.
    """
    import ipaddress

    try:
        ipaddress.ip_address(host)
    except ValueError:
        if not host or any(c.isspace() or c in "/[]" for c in host):
            return f"{host!r} is not an IP address or a host name"
        try:
            socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
        except (OSError, UnicodeError) as e:
            return f"{host!r} is not an IP address and does not resolve ({e})"
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.bind((host, 0))
    except (OSError, UnicodeError, ValueError, OverflowError) as e:
        return f"cannot listen on {host!r} ({getattr(e, 'strerror', None) or e}): not an address of this machine?"
    return None


def free_ports(n: int, host: str = "127.0.0.1", seed: int | None = None) -> list[int]:
    """``n`` distinct TCP ports free on ``host`` now, outside the kernel's ephemeral range.

    The kernel hands out ephemeral ports to outgoing connections and to ``bind(0)``; a
    port below that range cannot be taken by either between this choice and the moment
    the run's processes listen on it (only another program choosing the same port could).
    """
    lo, _ = _ephemeral_range()
    top = max(lo - 1, 2048)
    rng = random.Random(seed)
    out: list[int] = []
    tries = 0
    while len(out) < n:
        tries += 1
        if tries > 50 * n + 1000:
            raise RuntimeError(f"no {n} free ports below {top} on {host}")
        p = rng.randint(max(1024, top // 2), top)
        if p not in out and not port_in_use(host, p):
            out.append(p)
    return out


def endpoint(host: str, port: int, tls: bool = False) -> str:
    """A Zenoh TCP (or TLS over TCP) endpoint."""
    h = f"[{host}]" if ":" in host else host
    return f"{'tls' if tls else 'tcp'}/{h}:{port}"


def zenoh_config(
    listen: list[str],
    connect: list[str],
    max_bytes: int,
    tls: dict[str, Any] | None = None,
    acl: dict[str, Any] | None = None,
) -> Any:
    """A peer-mode Zenoh configuration with explicit endpoints and no scouting.

    Parameters
    ----------
    listen : list of str
        Endpoints to listen on (nothing else listens).
    connect : list of str
        Endpoints to connect to (retried until they answer).
    max_bytes : int
        Largest message the transport reassembles (larger ones are dropped by Zenoh).
    tls : dict, optional
        ``transport/link/tls`` settings (certificates, mutual authentication); with it
        only the ``tls`` protocol is enabled.
    acl : dict, optional
        ``access_control`` settings.
    """
    import zenoh

    conf = zenoh.Config()
    settings: dict[str, Any] = {
        "mode": "peer",
        "listen/endpoints": listen,
        "connect/endpoints": connect,
        "connect/exit_on_failure": False,
        "connect/timeout_ms": -1,
        "connect/retry": {"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 2},
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "scouting/delay": 0,
        "adminspace/enabled": False,
        "transport/link/rx/max_message_size": int(max_bytes) * 2,
    }
    if tls is not None:
        settings["transport/link/protocols"] = ["tls"]
        settings["transport/link/tls"] = tls
    if acl is not None:
        settings["access_control"] = acl
    for key, value in settings.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


class RateLimit:
    """A token bucket: at most ``burst`` at once, refilled at ``rate`` per second.

    Examples
    --------
    >>> r = RateLimit(rate=0.0, burst=2)
    >>> [r.take(0.0) for _ in range(3)]
    [True, True, False]
    """

    __slots__ = ("burst", "last", "rate", "tokens")

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst = float(rate), float(burst)
        self.tokens, self.last = float(burst), -1.0

    def take(self, now: float) -> bool:
        """Spend a token if there is one."""
        if self.last >= 0:
            self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


#: Default bound of a receive queue, messages.
QUEUE_SIZE = 10_000
#: Default per-topic rate limit, messages per second (and burst).
TOPIC_RATE = 5_000.0


class Bus:
    """A Zenoh session whose subscriptions feed one bounded receive queue.

    Parameters
    ----------
    listen, connect : list of str
        Endpoints (see :func:`zenoh_config`).
    max_bytes : int
        Payloads larger than this are counted and dropped before decoding.
    tls, acl : dict, optional
        Zenoh TLS and access-control settings (see :mod:`flotilla.runtime.security`).
    sealer : Sealer, optional
        Seals every published payload and opens every received one (a payload that
        does not open is counted and dropped here); None: payloads travel as they are.
    queue_size : int
        Bound of the receive queue (a message past it is counted and dropped).
    rate : float
        Per-topic rate limit, messages/s (burst of the same size).

    Attributes
    ----------
    counts : Counter
        ``rejected_<reason>`` of what was dropped before the queue (bounded: counters only).
    """

    def __init__(
        self,
        listen: list[str],
        connect: list[str],
        max_bytes: int,
        *,
        tls: dict[str, Any] | None = None,
        acl: dict[str, Any] | None = None,
        sealer: Any = None,
        queue_size: int = QUEUE_SIZE,
        rate: float = TOPIC_RATE,
    ) -> None:
        import zenoh

        self._zenoh = zenoh
        self.max_bytes = int(max_bytes)
        self.sealer = sealer
        self._overhead = 0 if sealer is None else 64
        self.queue: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=queue_size)
        self._subs: list[Any] = []
        self._pubs: dict[str, Any] = {}
        self._limits: dict[str, RateLimit] = {}
        self._rate = float(rate)
        self._lock = threading.Lock()
        self._counts: Counter[str] = Counter()
        self.session = zenoh.open(zenoh_config(listen, connect, max_bytes, tls, acl))

    @property
    def oversized(self) -> int:
        """Payloads dropped for their size."""
        return self._counts["rejected_oversized"]

    @property
    def counts(self) -> Counter[str]:
        """Everything dropped before the queue, by reason (a copy)."""
        with self._lock:
            out = Counter(self._counts)
        if self.sealer is not None:
            out.update(self.sealer.counts)
        return +out

    def subscribe(self, key: str, callback: Callable[[str, bytes], Any] | None = None) -> None:
        """Receive samples of ``key`` (a key expression) into :attr:`queue`, or, with ``callback``,
        hand each (checked) one to ``callback(key, payload)`` on the transport's thread instead."""
        if callback is None:
            self._subs.append(self.session.declare_subscriber(key, self._on_sample))
        else:
            self._subs.append(self.session.declare_subscriber(key, lambda s: self._on_sample(s, callback)))

    def _count(self, what: str) -> None:
        with self._lock:
            self._counts[what] += 1

    def _on_sample(self, sample: Any, callback: Callable[[str, bytes], Any] | None = None) -> None:
        payload = sample.payload
        if len(payload) > self.max_bytes + self._overhead:
            self._count("rejected_oversized")
            return
        key = str(sample.key_expr)
        data: bytes | None = payload.to_bytes()
        if self.sealer is not None:
            data = self.sealer.open(key, data)
            if data is None:
                return
        with self._lock:
            limit = self._limits.get(key)
            if limit is None:
                limit = self._limits[key] = RateLimit(self._rate, self._rate)
            ok = limit.take(time.monotonic())
        if not ok:
            self._count("rejected_rate")
            return
        if callback is not None:
            callback(key, data)  # type: ignore[arg-type]
            return
        try:
            self.queue.put_nowait((key, data))  # type: ignore[arg-type]
        except queue.Full:
            self._count("rejected_queue_full")

    def put(self, key: str, payload: bytes) -> None:
        """Publish reliably (blocking rather than dropping under congestion), sealed."""
        pub = self._pubs.get(key)
        if pub is None:
            z = self._zenoh
            pub = self.session.declare_publisher(
                key,
                congestion_control=z.CongestionControl.BLOCK,
                reliability=z.Reliability.RELIABLE,
                express=True,
            )
            self._pubs[key] = pub
        pub.put(payload if self.sealer is None else self.sealer.seal(key, payload))

    def recv(self, timeout: float) -> tuple[str, bytes] | None:
        """The next (key, payload), or None after ``timeout`` seconds."""
        try:
            if timeout <= 0:
                return self.queue.get_nowait()
            return self.queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def close(self) -> None:
        """Undeclare everything and close the session."""
        try:
            for p in self._pubs.values():
                p.undeclare()
            for s in self._subs:
                s.undeclare()
            self.session.close()
        except Exception:  # already closed or the runtime is shutting down
            pass


def deadline_after(seconds: float) -> float:
    """A monotonic deadline."""
    return time.monotonic() + seconds


def remaining(deadline: float) -> float:
    """Seconds left before a monotonic deadline (≥ 0)."""
    return max(0.0, deadline - time.monotonic())


__all__ = [
    "Bus",
    "Keys",
    "RateLimit",
    "chunk",
    "endpoint",
    "free_ports",
    "port_in_use",
    "zenoh_config",
]
