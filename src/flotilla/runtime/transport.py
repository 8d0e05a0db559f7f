"""Zenoh transport of :mod:`flotilla.runtime`: session configuration, key space, a receive queue.

Every process is a Zenoh **peer** that listens on exactly one explicit endpoint
(``tcp/127.0.0.1:<port>`` by default: nothing listens beyond loopback unless the
user gives another host) and connects explicitly to the endpoints it needs: an
agent to the plant and to the agents whose messages it reads; multicast and gossip
scouting are off, so the links are exactly the communication graph plus a star to
the plant. The key space of a run is::

    flotilla/<run-id>/<agent>/measurement    plant -> agent
    flotilla/<run-id>/<agent>/control        agent -> plant
    flotilla/<run-id>/<vehicle>/plan         agent -> the agents that listen to <vehicle>
"""

from __future__ import annotations

import json
import queue
import socket
import time
from dataclasses import dataclass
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

    def all_controls(self) -> str:
        """Every agent's control key (the plant subscribes to this)."""
        return f"{ROOT}/{chunk(self.run)}/*/control"

    def name_in(self, key: str) -> str:
        """The (encoded) agent or vehicle chunk of a key of this run."""
        parts = key.split("/")
        return parts[2] if len(parts) == 4 else ""


def free_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct TCP ports free on ``host`` right now."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def endpoint(host: str, port: int) -> str:
    """A Zenoh TCP endpoint."""
    h = f"[{host}]" if ":" in host else host
    return f"tcp/{h}:{port}"


def zenoh_config(listen: list[str], connect: list[str], max_bytes: int) -> Any:
    """A peer-mode Zenoh configuration with explicit endpoints and no scouting.

    Parameters
    ----------
    listen : list of str
        Endpoints to listen on (nothing else listens).
    connect : list of str
        Endpoints to connect to (retried until they answer).
    max_bytes : int
        Largest message the transport reassembles (larger ones are dropped by Zenoh).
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
    for key, value in settings.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


class Bus:
    """A Zenoh session whose subscriptions feed one receive queue.

    Parameters
    ----------
    listen, connect : list of str
        Endpoints (see :func:`zenoh_config`).
    max_bytes : int
        Payloads larger than this are counted and dropped before decoding.
    """

    def __init__(self, listen: list[str], connect: list[str], max_bytes: int) -> None:
        import zenoh

        self._zenoh = zenoh
        self.max_bytes = int(max_bytes)
        self.session = zenoh.open(zenoh_config(listen, connect, max_bytes))
        self.queue: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
        self._subs: list[Any] = []
        self._pubs: dict[str, Any] = {}
        self.oversized = 0

    def subscribe(self, key: str) -> None:
        """Receive samples of ``key`` (a key expression) into :attr:`queue`."""
        self._subs.append(self.session.declare_subscriber(key, self._on_sample))

    def _on_sample(self, sample: Any) -> None:
        payload = sample.payload
        if len(payload) > self.max_bytes:
            self.oversized += 1
            return
        self.queue.put((str(sample.key_expr), payload.to_bytes()))

    def put(self, key: str, payload: bytes) -> None:
        """Publish reliably (blocking rather than dropping under congestion)."""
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
        pub.put(payload)

    def recv(self, timeout: float) -> tuple[str, bytes] | None:
        """The next (key, payload), or None after ``timeout`` seconds."""
        try:
            return self.queue.get(timeout=max(timeout, 0.0))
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


__all__ = ["Bus", "Keys", "chunk", "endpoint", "free_ports", "zenoh_config"]
