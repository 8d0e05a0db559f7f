"""A live Foxglove view of a run while it goes (``flotilla run --live``, ``flotilla agents --live``).

:class:`LiveServer` is a Foxglove WebSocket server (the ``foxglove-sdk`` package,
127.0.0.1:8765 unless told otherwise; port 0 picks a free one) and a
:class:`~flotilla.sim.observer.Observer` of the simulator: after each update it logs
the vehicles, the predicted horizons and the per-vehicle stats on the topics of
:mod:`flotilla.viz.topics`, the same as ``flotilla export --mcap`` writes. Open
Foxglove, *Open connection* → *Foxglove WebSocket* → ``ws://127.0.0.1:8765``.

What it costs the run, and what a slow client gets:

* A message is built only for a channel some client subscribed to: with no client
  subscribed the server only counts the log times it skips.
* The run never waits for a client. Logging hands each message to the SDK, whose
  sending threads keep a backlog per client (``backlog`` messages, 1024 by
  default); when a slow client's backlog is full the SDK drops its oldest message
  (a client whose control queue fills is disconnected). The SDK reports each time a
  client's backlog fills (not how many messages it then dropped): counted in
  ``stats["client_backlog_full"]`` and ``stats["client_disconnects"]``.
* The server keeps its own time below ``budget`` (5 %) of the process's CPU time:
  after a frame that took ``c`` s of CPU it skips frames until the run has used
  ``c / budget`` s more (CPU, not wall time: the bound holds on a loaded machine). Between updates it
  publishes at most ``max_rate`` log times per second of wall time. Skipped frames
  are counted (``stats["skipped"]``); the last state of the run is always published.
* With ``realtime`` the run is paced to wall time (:class:`~flotilla.sim.observer.Pacer`)
  and every log time of an update interval is published when it is due (at most
  ``max_rate`` a second); while the run keeps up with wall time the server works in
  the time the run would sleep, so the budget applies only when it falls behind.

The server is started when the :class:`LiveServer` is made (so a client can connect
before the run starts) and stopped by :meth:`LiveServer.close`.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from flotilla.errors import FlotillaError
from flotilla.sim.observer import Pacer, Step
from flotilla.sim.result import Result
from flotilla.viz.topics import FoxgloveTopics, Layout

#: the port Foxglove connects to by default
DEFAULT_PORT = 8765


class _DropCounter(logging.Handler):
    """Counts what the SDK reports of slow clients (it logs, at INFO, when a client's outbox is full)."""

    LOGGER = "foxglove.websocket"

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.backlog_full = 0
        self.disconnects = 0

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage().lower()
        if "backlog" in text and "disconnect" in text:
            self.disconnects += 1
        elif "outbox" in text and "full" in text:
            self.backlog_full += 1

    def attach(self) -> None:
        logger = logging.getLogger(self.LOGGER)
        if logger.level == logging.NOTSET or logger.level > logging.INFO:
            logger.setLevel(logging.INFO)  # the SDK's own logger: let its INFO records through
        logger.addHandler(self)

    def detach(self) -> None:
        logging.getLogger(self.LOGGER).removeHandler(self)


class _Listener:
    """The server's callbacks: who subscribed to what."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.subscriptions: set[tuple[int, str]] = set()
        self.peak_clients = 0
        self.resend_obstacles = False

    def clients(self) -> int:
        with self.lock:
            return len({c for c, _ in self.subscriptions})

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.subscriptions.add((int(client.id), str(channel.topic)))
            self.peak_clients = max(self.peak_clients, len({c for c, _ in self.subscriptions}))
            if channel.topic == "/obstacles":
                self.resend_obstacles = True

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.subscriptions.discard((int(client.id), str(channel.topic)))


class LiveServer:
    """Streams a run to Foxglove while it goes; an :class:`~flotilla.sim.observer.Observer`.

    Parameters
    ----------
    host : str
        Address to listen on (default loopback only).
    port : int
        TCP port; 0 picks a free one (read :attr:`port`).
    realtime : bool
        Pace the run to wall time and publish every log time when it is due.
    speed : float
        With ``realtime``: simulated seconds per wall second.
    max_rate : float
        At most this many published log times per second of wall time.
    budget : float
        At most this fraction of wall time spent publishing.
    backlog : int
        Messages buffered per client before the oldest is dropped.
    obstacles : list of dict, optional
        The scenario's obstacles (for families whose ``meta`` does not name them).
    name : str
        The server's name, shown by Foxglove.

    Attributes
    ----------
    port : int
    stats : dict
        ``frames``, ``skipped``, ``updates``, ``messages``, ``publish_s`` and
        ``publish_cpu_s`` (wall and CPU time spent publishing); after :meth:`finish` also ``peak_clients``, ``client_backlog_full``
        and ``client_disconnects``.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        *,
        realtime: bool = False,
        speed: float = 1.0,
        max_rate: float = 30.0,
        budget: float = 0.05,
        backlog: int = 1024,
        obstacles: list[dict[str, Any]] | None = None,
        name: str = "flotilla",
    ) -> None:
        try:
            import foxglove
        except ImportError as exc:  # pragma: no cover - the test extra installs it
            raise FlotillaError(
                f"--live needs the foxglove extra (pip install 'flotilla[foxglove]'): {exc}"
            ) from None
        if not (0 <= port <= 65535):
            raise FlotillaError(f"--live: port must be in 0..65535, got {port}")
        if not (max_rate > 0 and 0 < budget <= 1):
            raise FlotillaError("live server: max_rate must be positive and budget in (0, 1]")
        self.host = host
        self.pacer = Pacer(speed) if realtime else None
        self.min_gap = 1.0 / max_rate
        self.budget = budget
        self.obstacles = list(obstacles or [])
        self.context = foxglove.Context()
        self.listener = _Listener()
        self._drops = _DropCounter()
        self._drops.attach()
        try:
            self.server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                context=self.context,
                server_listener=self.listener,  # type: ignore[arg-type]
                message_backlog_size=backlog,
            )
        except Exception as exc:
            self._drops.detach()
            raise FlotillaError(f"--live: cannot listen on {host}:{port}: {exc}") from None
        self.port = int(self.server.port)
        self.topics: Any = None
        self._sim: Any = None
        self._next_rate = self._next_budget = 0.0
        self.slack = 0.05  # s behind wall time that still counts as keeping up
        self._last_t: float | None = None
        self.stats: dict[str, Any] = {
            "frames": 0,
            "skipped": 0,
            "updates": 0,
            "messages": 0,
            "publish_s": 0.0,
            "publish_cpu_s": 0.0,
        }

    @property
    def url(self) -> str:
        """The address to open in Foxglove."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def advertise(self, sim: Any) -> None:
        """Advertise the channels of the run ``sim`` is about to make (done by :meth:`start`)."""
        if self.topics is not None and self._sim is sim:
            return
        if self.topics is not None:
            self.topics.close()
        layout = Layout.of_simulator(sim, self.obstacles)
        self.topics, self._sim = FoxgloveTopics(layout, self.context, lazy=True), sim

    def wait_for_client(self, timeout: float) -> bool:
        """Wait until a client subscribed to a channel (``--live-wait``); True if one did."""
        until = time.monotonic() + timeout
        while time.monotonic() < until:
            if self.clients() > 0:
                time.sleep(0.25)  # the rest of the client's subscriptions
                return True
            time.sleep(0.05)
        return False

    # -- the Observer protocol ---------------------------------------------------------------
    def start(self, sim: Any) -> None:
        """Advertise the run's channels (unless :meth:`advertise` did)."""
        self.advertise(sim)
        if self.pacer is not None:
            self.pacer.start(sim)
        self._next_rate = self._next_budget = 0.0
        self._last_t = None

    def update(self, step: Step) -> None:
        """Publish the interval's log times that are due (with the update's plans and stats).

        A log time is published when the rate allows (the update's first one: always) and
        the budget does; with ``realtime``, while the run keeps up with wall time, the
        budget does not apply (the server works while the run would sleep). The budget
        counts CPU time of this process (every thread, the SDK's too), so that it holds
        whatever else the machine runs: a frame that cost ``c`` s of CPU is followed by
        ``c / budget`` s of the run's CPU without one.
        """
        rows = range(len(step.times)) if self.pacer is not None else range(1)
        self.stats["updates"] += 1
        for j in rows:
            t = float(step.times[j])
            if self.pacer is not None:
                self.pacer.wait(t)
            if not self.listener.subscriptions:
                self.stats["skipped"] += 1  # nobody listens: nothing to build
                continue
            now, cpu = time.perf_counter(), time.process_time()
            idle = self.pacer is not None and self.pacer.late(t) <= self.slack
            due = (j == 0 or now >= self._next_rate) and (idle or cpu >= self._next_budget)
            if not due:
                self.stats["skipped"] += 1
                continue
            self._publish(t, step.states[j], step if j == 0 else None)
            cost = time.process_time() - cpu
            self.stats["publish_cpu_s"] += cost
            self._next_rate = now + self.min_gap
            self._next_budget = cpu + cost / self.budget
        if self.pacer is not None:
            self.pacer.wait(step.t_end)

    def finish(self, result: Result) -> None:
        """Publish the run's last state (always) and count what the SDK dropped."""
        if (
            self.topics is not None
            and len(result.times)
            and self._last_t != float(result.times[-1])
        ):
            self._publish(float(result.times[-1]), result.states[-1], None)
        self.stats["client_backlog_full"] = self._drops.backlog_full
        self.stats["client_disconnects"] = self._drops.disconnects
        self.stats["peak_clients"] = self.listener.peak_clients

    # -- publishing --------------------------------------------------------------------------
    def _publish(self, t: float, states: Any, step: Step | None) -> None:
        topics = self.topics
        t0 = time.perf_counter()
        before = sum(topics.counts.values())
        if self.listener.resend_obstacles:
            self.listener.resend_obstacles = False
            topics.log_obstacles(t)
        topics.log_states(t, states)
        if step is not None:
            if any(c.has_sinks() for c in topics.plans):
                pred = topics.layout.horizon(step.states[0], step.plans)
                if pred is not None:
                    topics.log_plans(t, pred)
            topics.log_stats(t, step.errors[0], step.solve_times, step.statuses)
        self.stats["frames"] += 1
        self.stats["messages"] += sum(topics.counts.values()) - before
        self.stats["publish_s"] += time.perf_counter() - t0
        self._last_t = t

    def clients(self) -> int:
        """Clients subscribed to at least one channel now."""
        return self.listener.clients()

    def close(self, linger: float = 1.0) -> None:
        """Stop the server (after ``linger`` s, when a client is subscribed, for the last messages)."""
        if self.clients() > 0 and linger > 0:
            time.sleep(linger)  # the SDK sends from its own threads; it has no flush
        if self.topics is not None:
            self.topics.close()
        self.server.stop()
        self._drops.detach()

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def summary(self) -> str:
        """One line: what was published, skipped and dropped."""
        s = self.stats
        return (
            f"live: {s['frames']} frames, {s['messages']} messages published, "
            f"{s['skipped']} frames skipped (no subscriber, rate or budget), "
            f"{s.get('client_backlog_full', 0)} times a slow client's backlog was full, "
            f"{1e3 * s['publish_s']:.0f} ms publishing, peak {s.get('peak_clients', 0)} clients"
        )


def scenario_obstacles(sc: Any) -> list[dict[str, Any]]:
    """A scenario's ``[[obstacles]]`` as the dicts the topics draw."""
    return [o.model_dump(exclude_none=True) for o in getattr(sc, "obstacles", [])]


def from_spec(
    extra: dict[str, str], realtime: bool, obstacles: list[dict[str, Any]]
) -> LiveServer | None:
    """The live server a ``flotilla agents`` run asks its plant process for (``extra["live"]``).

    ``extra["live"]`` is ``HOST:PORT``; ``extra["live_wait"]`` (s) waits for a client.
    """
    where = extra.get("live")
    if not where:
        return None
    host, _, port = where.rpartition(":")
    return LiveServer(host.strip("[]"), int(port), realtime=realtime, obstacles=obstacles)


__all__ = ["DEFAULT_PORT", "LiveServer", "from_spec", "scenario_obstacles"]
