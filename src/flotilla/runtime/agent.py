"""An agent process: one controller, its mailbox, and Zenoh.

``python -m flotilla.runtime.agent RUNTIME_JSON AGENT INCARNATION``

The agent builds the run's controllers from the scenario exactly as
:func:`flotilla.build.build` does in process and keeps its own. Then, until the
plant says stop (or goes silent, or the launcher dies):

1. **barrier**: answer every :class:`~flotilla.runtime.schema.Ping` with a
   :class:`~flotilla.runtime.schema.Probe` on each of its vehicles' plan keys (so its
   listeners can hear it) and a :class:`~flotilla.runtime.schema.Hello` listing the
   neighbours it has heard;
2. **update**: on a :class:`~flotilla.runtime.schema.Measurement` for update ``k``,
   wait (bounded) for the neighbour messages the plant says were published since its
   last update; hand every message sent before ``k`` to its
   :class:`~flotilla.sim.network.Mailbox` (which applies the scenario's seeded fault
   model, exactly as in process); read the inbox, plan, publish the plan's messages,
   then the plan to the plant.

Every payload is sealed and opened by the :class:`~flotilla.runtime.transport.Bus`
(:mod:`flotilla.runtime.security`); a message that fails validation (see
:func:`flotilla.runtime.schema.decode`) is dropped and counted; a repeated one (same
sender and update) is dropped and counted. Counters only: nothing an agent received
travels on in its own messages. The agent exits when the plant says stop, when the
plant is silent for ``idle_timeout``, or, checked twice a second whatever the
traffic, when its launcher is gone.
"""

from __future__ import annotations

import os
import signal
import sys
import time
import traceback
from collections import Counter
from pathlib import Path
from types import FrameType
from typing import Any

from flotilla import scenario
from flotilla.build import build
from flotilla.runtime import schema
from flotilla.runtime.liveness import Heartbeat, exit_with, heartbeat_period
from flotilla.runtime.schema import (
    SCHEMA_VERSION,
    Expectations,
    Hello,
    Measurement,
    Ping,
    PlanMessage,
    Probe,
    Rejected,
    Stop,
)
from flotilla.runtime.security import remove_private
from flotilla.runtime.spec import PORT_IN_USE, PortInUse, RunSpec
from flotilla.runtime.transport import (
    QUEUE_SIZE,
    Bus,
    Keys,
    chunk,
    deadline_after,
    remaining,
)
from flotilla.sim.network import Mailbox
from flotilla.sim.simulator import controller_name


class Agent:
    """One controller process.

    Parameters
    ----------
    spec : RunSpec
    name : str
        This agent's name (its controller's first vehicle).
    incarnation : int
        0 for the first process, +1 per restart.
    """

    def __init__(self, spec: RunSpec, name: str, incarnation: int) -> None:
        self.spec, self.name, self.incarnation = spec, name, incarnation
        sc = scenario.load(spec.scenario)
        run = build(sc)
        sim = run.simulator
        names = [controller_name(c) for c in sim.controllers]
        self.ctrl = sim.controllers[names.index(name)]
        net = sim.network
        self.mailbox = Mailbox(name, net.faults, net.seed)
        self.keys = Keys(spec.run)
        owner = spec.owner()
        self.neighbors = tuple(self.ctrl.neighbors)
        senders = {"plant", *spec.agents, *owner}
        self.exp = Expectations(
            spec.run, frozenset(senders), run.model.n_x, run.model.n_u, spec.max_bytes
        )
        peers = {owner[v] for v in self.neighbors if owner.get(v) not in (None, name)}
        connect = [spec.plant_endpoint, *sorted(spec.agent_endpoint(a) for a in peers)]
        self.bus: Bus = spec.bus(name, spec.ports[name], connect, epoch=incarnation)
        self.bus.subscribe(self.keys.measurement(name))
        # the key of each neighbour's plan, and the agent that must have sent it
        self._plan_keys = {self.keys.plan(v): (v, owner.get(v, v)) for v in self.neighbors}
        for key in self._plan_keys:
            self.bus.subscribe(key)
        self.heard: dict[str, int] = {}
        self.buffer: dict[tuple[str, int, int], PlanMessage] = {}
        self.received: set[tuple[str, int, int]] = set()
        self.counts: Counter[str] = Counter()
        self.events: list[dict[str, Any]] = []  # this agent's own (message_late)
        self.last_k = -1
        self.last_t = 0.0
        self._deferred: list[tuple[str, bytes]] = []
        self.last_plant = time.monotonic()
        self.stopping = False
        # the launcher's pid from the spec: one that died before this process got here
        # has already handed it to init (getppid() would name the new parent)
        self._parent = self.spec.launcher or os.getppid()
        self._checked = time.monotonic()

    # -- the loop ----------------------------------------------------------------------------
    def run(self) -> int:
        """Serve until stopped; the exit status."""
        beat = str(self.incarnation).encode()
        key = self.keys.heartbeat(self.name)
        heart = Heartbeat(lambda: self.bus.put(key, beat), heartbeat_period(self.spec.stall_after))
        try:
            while not self.stopping:
                item = self._deferred.pop(0) if self._deferred else self.bus.recv(0.25)
                if self._gone():
                    return 1
                if item is not None:
                    self._handle(*item)
            return 0
        finally:
            heart.stop()
            self.bus.close()

    def _gone(self) -> bool:
        """The launcher is gone, or the plant silent too long (checked at most 4 times a second)."""
        now = time.monotonic()
        if now - self._checked < 0.25:
            return False
        self._checked = now
        return os.getppid() != self._parent or now - self.last_plant > self.spec.idle_timeout

    def _handle(self, key: str, payload: bytes) -> None:
        if key in self._plan_keys:
            vehicle, agent = self._plan_keys[key]
            msg = schema.decode(payload, self.exp, agent)
            if isinstance(msg, Rejected):
                self._reject(msg, key)
            elif isinstance(msg, Probe) and msg.vehicle == vehicle:
                self.heard[vehicle] = msg.incarnation
            elif isinstance(msg, PlanMessage) and msg.message.sender == vehicle:
                self._receive_plan(vehicle, msg)
            else:
                self._reject(Rejected("unexpected", type(msg).__name__), key)
            return
        msg = schema.decode(payload, self.exp, "plant")
        if isinstance(msg, Rejected):
            self._reject(msg, key)
            return
        self.last_plant = time.monotonic()
        if isinstance(msg, Ping):
            self._probe()
            self._send_control(
                Hello(SCHEMA_VERSION, self.spec.run, self.name, self.incarnation, dict(self.heard))
            )
        elif isinstance(msg, Measurement):
            if self._newer_waiting(msg.k):  # the plant has moved on: catch up
                self.counts["skipped_measurement"] += 1
                return
            self._update(msg)
        elif isinstance(msg, Stop):
            self.stopping = True
        else:
            self._reject(Rejected("unexpected", type(msg).__name__), key)

    def _newer_waiting(self, k: int) -> bool:
        """True when a measurement of a later update is already queued (after a stall)."""
        while True:
            item = self.bus.recv(0.0)
            if item is None:
                break
            if item[0] in self._plan_keys:
                self._handle(*item)  # neighbours' messages are buffered at once
            else:
                self._defer(item)
        mine = self.keys.measurement(self.name)
        for key, payload in self._deferred:
            if key == mine:
                m = schema.decode(payload, self.exp, "plant")
                if isinstance(m, Measurement) and m.k > k:
                    return True
        return False

    def _defer(self, item: tuple[str, bytes]) -> None:
        """Keep a message for after this update (bounded: the oldest is dropped, counted)."""
        if len(self._deferred) >= QUEUE_SIZE:
            self._deferred.pop(0)
            self.counts["rejected_queue_full"] += 1
        self._deferred.append(item)

    def _reject(self, r: Rejected, key: str) -> None:
        """Count (never log: a flood must not grow anything but a counter)."""
        self.counts[f"rejected_{r.reason}"] += 1

    def _probe(self) -> None:
        for v in self.ctrl.vehicles:
            self.bus.put(
                self.keys.plan(v),
                schema.encode(Probe(SCHEMA_VERSION, self.spec.run, self.name, self.incarnation, v)),
            )

    def _send_control(self, msg: schema.Wire) -> None:
        self.bus.put(self.keys.control(self.name), schema.encode(msg))

    def _receive_plan(self, vehicle: str, msg: PlanMessage) -> None:
        self.heard[vehicle] = msg.incarnation
        ident = (vehicle, msg.k, msg.message.seq)
        if ident in self.received:
            self.counts["rejected_duplicate"] += 1
            return
        self.received.add(ident)
        self.buffer[ident] = msg

    # -- one update ----------------------------------------------------------------------------
    def _update(self, m: Measurement) -> None:
        if m.k <= self.last_k:
            self.counts["stale_measurement"] += 1
            return
        if self.last_k < 0:  # one line in the log: past the barrier, the run is under way
            print(
                f"agent {chunk(self.name)} incarnation {self.incarnation}: first update k={m.k}",
                file=sys.stderr,
                flush=True,
            )
        self.last_k, self.last_t = m.k, m.t
        self._await(m)
        # messages sent before this update enter the mailbox (which decides their fate)
        ready = sorted(
            (ident for ident in self.buffer if ident[1] < m.k), key=lambda i: (i[1], i[0], i[2])
        )
        for ident in ready:
            pm = self.buffer.pop(ident)
            self.mailbox.post(schema.assumed(pm.message), pm.t)  # checked by decode
        self.received = {i for i in self.received if i[1] >= m.k - 2} | set(self.buffer)
        inbox = self.mailbox.inbox(self.neighbors, m.t)
        obs = schema.observation(m)
        try:
            plan = self.ctrl.plan(m.t, obs, inbox)
        except Exception:  # the contract says plan never raises; do not take the process down
            traceback.print_exc(file=sys.stderr)
            self.counts["plan_errors"] += 1
            return
        for msg in plan.messages:
            wire = PlanMessage(
                SCHEMA_VERSION,
                self.spec.run,
                self.name,
                self.incarnation,
                m.k,
                m.t,
                schema.wire_assumed(msg),
            )
            self.bus.put(self.keys.plan(msg.sender), schema.encode(wire))
        self.counts["sent"] += len(plan.messages)
        stats = {**self.mailbox.stats.as_dict(), **self.counts}
        stats["sent"] = self.counts["sent"]
        for reason, n in self.bus.counts.items():
            stats[reason] = stats.get(reason, 0) + n
        events = self.mailbox.events + self.events
        self._send_control(
            schema.control(self.spec.run, self.name, self.incarnation, m.k, plan, stats, events)
        )
        self.mailbox.events.clear()
        self.events.clear()

    def _await(self, m: Measurement) -> None:
        """Wait (bounded) until the messages the plant says were published have arrived."""
        missing = {(s, k) for s, k, _ in m.expect}

        def have(s: str, k: int) -> bool:
            return any(i[0] == s and i[1] == k for i in self.received)

        missing = {x for x in missing if not have(*x)}
        if not missing:
            return
        until = deadline_after(0.5 * self.spec.deadline)
        while missing and remaining(until) > 0 and not self.stopping:
            item = self.bus.recv(remaining(until))
            if item is None:
                break
            key, payload = item
            if key in self._plan_keys:
                self._handle(key, payload)
            else:
                self._defer((key, payload))  # handled after this update
            missing = {x for x in missing if not have(*x)}
        for s, k in sorted(missing):
            self.counts["late"] += 1
            self.events.append(
                {
                    "t": m.t,
                    "kind": "message_late",
                    "sender": s,
                    "receiver": self.name,
                    "sent_k": float(k),
                }
            )


def _sigterm(signum: int, frame: FrameType | None) -> None:
    """The launcher ends the run: nothing of an agent's is kept, so leave at once."""
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    os._exit(0)


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``RUNTIME_JSON AGENT INCARNATION``."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 3:
        print(
            "usage: python -m flotilla.runtime.agent RUNTIME_JSON AGENT INCARNATION",
            file=sys.stderr,
        )
        return 2
    signal.signal(signal.SIGTERM, _sigterm)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher stops us (via the plant)
    spec = RunSpec.load(args[0])
    # never outlive the launcher (a kill -9 of it included); the run's keys go with it
    exit_with(spec.launcher or os.getppid(), lambda: remove_private(Path(spec.private)) if spec.private else None)
    try:
        spec.check_port(args[1], spec.ports[args[1]])  # before the (slower) build
        agent = Agent(spec, args[1], int(args[2]))
    except PortInUse as e:
        print(f"agent {chunk(args[1])}: {e}", file=sys.stderr)
        return PORT_IN_USE
    print(
        f"agent {chunk(args[1])} incarnation {args[2]} ready (pid {os.getpid()})", file=sys.stderr
    )
    return agent.run()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
