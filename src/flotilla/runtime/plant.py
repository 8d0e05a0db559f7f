"""The plant process: the simulator's plant and sensors, the controllers elsewhere.

``python -m flotilla.runtime.plant RUNTIME_JSON --fds R,W``

It runs :meth:`flotilla.sim.simulator.Simulator.run`, the very loop of ``flotilla
run``, with a :class:`RemoteFleet` in place of the in-process controllers: at each
update it measures with the run's seeded :class:`~flotilla.sim.sensors.Sensors`,
publishes each scheduled agent its observation, and waits (up to the per-update
deadline) for their plans. A real robot would take this process's place: it needs
only to speak the measurement and control keys.

Killing and restarting agent processes (the scenario's outages) is asked of the
launcher over a pipe (``R``/``W`` are its file descriptors): one line per request,
``kill <agent>`` or ``start <agent> <incarnation>``, answered by one line. The
launcher also writes, unasked, ``died <agent> <status>`` when an agent process ends
by itself: from then on the plant does not wait for it (its vehicle holds its last
plan; a ``process_died`` event, and its updates are recorded ``down``, as an outage's
are, not ``missed``), and with ``respawn`` it starts a new one.

When the readiness barrier is passed the plant writes ``ready`` into the run's live
folder (``RunSpec.live``): the moment the run proper starts, for whoever watches it.

A control is used only if it is the one expected: from the agent the key names,
of its current incarnation and update, for the agent's vehicles, with the plan
length of every other plan and assumed controls of its own vehicles only.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import IO, Any

import numpy as np

from flotilla import metrics, scenario, warn
from flotilla.build import build
from flotilla.control.base import Plan
from flotilla.fsio import atomic_write
from flotilla.live import from_spec, scenario_obstacles
from flotilla.models.base import Array
from flotilla.runio import write_run
from flotilla.runtime import schema
from flotilla.runtime.liveness import exit_with
from flotilla.runtime.schema import (
    SCHEMA_VERSION,
    Control,
    Expectations,
    Hello,
    Ping,
    Rejected,
    Stop,
)
from flotilla.runtime.security import PLANT, remove_private
from flotilla.runtime.spec import PORT_IN_USE, PortInUse, RunSpec
from flotilla.runtime.transport import Bus, Keys, chunk, deadline_after, remaining
from flotilla.sim.simulator import Simulator, controller_name


class PipeSupervisor:
    """The plant's end of the launcher's pipe: asks it to kill and start agent processes.

    Parameters
    ----------
    rfd : int
        Replies (and ``died`` notices) from the launcher.
    wfile : text file
        Requests to the launcher.
    """

    def __init__(self, rfd: int, wfile: IO[str]) -> None:
        self.rfd, self.wfile = rfd, wfile
        self._buf = b""
        self._eof = False
        #: agent (chunk) → exit status, for processes that ended unasked (not yet taken)
        self.died: dict[str, int] = {}

    def _lines(self, timeout: float | None) -> list[str]:
        """Lines that are complete after waiting up to ``timeout`` s (None: until one is)."""
        import select

        while b"\n" not in self._buf and not self._eof:
            ready, _, _ = select.select([self.rfd], [], [], timeout)
            if not ready:
                break
            data = os.read(self.rfd, 4096)
            if not data:
                self._eof = True
                break
            self._buf += data
            if timeout is not None:
                timeout = 0.0
        *lines, self._buf = self._buf.split(b"\n")
        return [x.decode(errors="replace").strip() for x in lines]

    def _note(self, line: str) -> bool:
        parts = line.split()
        if len(parts) == 3 and parts[0] == "died":
            try:
                self.died[parts[1]] = int(parts[2])
            except ValueError:
                pass
            return True
        return False

    @property
    def orphaned(self) -> bool:
        """The launcher closed its end (it is gone)."""
        return self._eof

    def poll(self) -> dict[str, int]:
        """Agents (chunks) whose process died unasked since the last poll → exit status."""
        for line in self._lines(0.0):
            self._note(line)
        out, self.died = self.died, {}
        return out

    def _ask(self, line: str) -> str:
        self.wfile.write(line + "\n")
        self.wfile.flush()
        while not self._eof:
            for reply in self._lines(None):
                if not self._note(reply):
                    return reply
        return "error"

    def kill(self, agent: str) -> bool:
        """Kill the agent's process (SIGKILL) and wait for it; True when done."""
        return self._ask(f"kill {chunk(agent)}") == "ok"

    def start(self, agent: str, incarnation: int) -> bool:
        """Start a new process for the agent; True when spawned."""
        return self._ask(f"start {chunk(agent)} {incarnation}") == "ok"


class RemoteFleet:
    """A :class:`~flotilla.sim.simulator.Fleet` whose controllers are agent processes.

    Parameters
    ----------
    sim : Simulator
        Its sensors measure; its controllers are not used.
    spec : RunSpec
    bus : Bus
        The plant's Zenoh session (subscribed here to every agent's control key).
    supervisor : PipeSupervisor, optional
        Needed when the scenario has outages.
    """

    def __init__(
        self, sim: Simulator, spec: RunSpec, bus: Bus, supervisor: PipeSupervisor | None = None
    ) -> None:
        self.sim, self.spec, self.bus, self.supervisor = sim, spec, bus, supervisor
        self.keys = Keys(spec.run)
        for a in spec.agents:  # one key each: access rules match exact keys, not wildcards
            bus.subscribe(self.keys.control(a))
            bus.subscribe(self.keys.heartbeat(a), self._on_heartbeat)
        #: agent → wall time (monotonic) of its current incarnation's last heartbeat
        self.beats: dict[str, float] = {}
        self._beat_agent = {self.keys.heartbeat(a): a for a in spec.agents}
        #: agents whose heartbeats stopped (SIGSTOP, a hung host): not waited for, updates down
        self.stalled: set[str] = set()
        self.names = [controller_name(c) for c in sim.controllers]
        if self.names != list(spec.agents):
            raise RuntimeError("the run spec's agents do not match the scenario's controllers")
        self.requests = [c.measurements() for c in sim.controllers]
        self.owner = spec.owner()
        self.listeners = spec.listeners()
        self.by_chunk = {chunk(a): a for a in spec.agents}
        self.exp = Expectations(
            spec.run,
            frozenset({"plant", *spec.agents, *self.owner}),
            sim.model.n_x,
            sim.model.n_u,
            spec.max_bytes,
        )
        self.incarnation = dict.fromkeys(spec.agents, 0)
        self.alive = dict.fromkeys(spec.agents, True)
        self.expect: dict[str, list[tuple[str, int, int]]] = {a: [] for a in spec.agents}
        self.hello: dict[str, Hello] = {}
        self.agent_stats: dict[tuple[str, int], dict[str, int]] = {}
        self.events: list[dict[str, Any]] = []
        self.counts: Counter[str] = Counter()
        self.update_wall: list[float] = []
        self.stop_requested = False
        self._t0_wall: float | None = None
        self.dead: set[str] = set()  # processes that ended unasked
        self._gave_up: set[str] = set()  # respawned in vain
        self.steps: int | None = None  # plan length (the first accepted plan's)
        self.vehicles = {a: tuple(c.vehicles) for a, c in zip(self.names, sim.controllers)}
        #: (update, controller) not planned because the agent's process was dead
        self.dead_updates: list[tuple[int, int]] = []

    # -- the Fleet protocol ------------------------------------------------------------------
    def plan(self, k: int, t: float, x: Array, active: Sequence[int]) -> dict[int, Plan]:
        """Publish observations to the active agents, collect their plans (up to the deadline)."""
        spec, sim = self.spec, self.sim
        if spec.realtime:
            if self._t0_wall is None:
                self._t0_wall = time.monotonic() - t
            time.sleep(max(0.0, self._t0_wall + t - time.monotonic()))
        start = time.perf_counter()
        self._check_deaths(t)
        if spec.respawn and self.supervisor is not None:
            for name in sorted(self.dead - self._gave_up):
                c = self.names.index(name)
                if c not in active:
                    continue
                self.dead.discard(name)
                if self.restart(c, t):
                    self.events.append({"t": t, "kind": "process_respawned", "vehicles": [name]})
                else:  # once: a process that cannot come back is not waited for again
                    self.dead.add(name)
                    self._gave_up.add(name)
        pending: dict[str, int] = {}
        self._check_stalls(t, set(self.names[c] for c in active))
        for c in active:
            name = self.names[c]
            if name in self.dead or name in self.stalled:
                self.dead_updates.append((k, c))
                continue  # not waited for: its vehicle holds its last plan
            obs = sim.sensors.observe(sim.controllers[c].vehicles[0], t, x, self.requests[c])
            expect, self.expect[name] = self.expect[name], []
            meas = schema.measurement(spec.run, k, obs, expect)
            self.bus.put(self.keys.measurement(name), schema.encode(meas))
            pending[name] = c
        got: dict[int, Plan] = {}
        until = deadline_after(spec.deadline)
        # an interrupt does not cut an update short: the run stops before the next one
        tick = min(0.1, self.spec.stall_after / 5.0)
        while pending:
            item = self.bus.recv(min(remaining(until), tick))
            if self._check_deaths(t) | self._check_stalls(t, set(pending)):
                for name in self.dead | self.stalled:
                    if pending.pop(name, None) is not None:
                        self.dead_updates.append((k, self.names.index(name)))
            if item is None:
                if remaining(until) <= 0:
                    break
                continue
            msg = self._decode(*item)
            if not isinstance(msg, Control):
                continue
            name = msg.sender
            if msg.k != k or msg.incarnation != self.incarnation[name] or name not in pending:
                self.counts["late_control"] += 1
                continue
            c = pending[name]
            bad = self._bad_control(name, msg)
            if bad:
                self._count_reject(Rejected("bad_shape", bad), name)
                continue
            p = schema.plan(msg)
            if self.steps is None:
                self.steps = len(msg.controls)
            del pending[name]
            got[c] = p
            self.agent_stats[(name, msg.incarnation)] = dict(msg.stats)
            self.events.extend(dict(e) for e in msg.events)
            for a in p.messages:
                for listener in self.listeners.get(a.sender, ()):
                    if self.alive[listener]:
                        self.expect[listener].append((a.sender, k, 1))
        self.update_wall.append(time.perf_counter() - start)
        return got

    def _on_heartbeat(self, key: str, payload: bytes) -> None:
        """A (sealed, checked) heartbeat, on the transport's thread: note when it came."""
        name = self._beat_agent.get(key)
        if name is not None and payload == str(self.incarnation[name]).encode():
            self.beats[name] = time.monotonic()

    def _check_stalls(self, t: float, among: set[str]) -> bool:
        """Name the agents of ``among`` whose heartbeats stopped ``stall_after`` s ago ``stalled``
        and the stalled ones that beat again ``resumed``; True when one became stalled."""
        now = time.monotonic()
        new = False
        for name in sorted(among):
            last = self.beats.get(name)
            if last is None or name in self.dead or not self.alive[name]:
                continue  # no heartbeat yet (or not alive): the deadline applies
            silent = now - last
            if name not in self.stalled and silent > self.spec.stall_after:
                self.stalled.add(name)
                self.counts["agent_stalled"] += 1
                self.events.append({"t": t, "kind": "agent_stalled", "vehicles": [name], "silent_s": silent})
                print(f"plant: {time.time():.3f} agent {name} stalled (no heartbeat for {silent:.3f} s)", flush=True)
                new = True
            elif name in self.stalled and silent <= self.spec.stall_after:
                self.stalled.discard(name)
                self.events.append({"t": t, "kind": "agent_resumed", "vehicles": [name]})
                print(f"plant: {time.time():.3f} agent {name} resumed", flush=True)
        return new

    def _bad_control(self, name: str, msg: Control) -> str:
        """Why a (decoded) control cannot be this agent's plan; empty when it can."""
        mine = self.vehicles[name]
        if tuple(msg.vehicles) != mine:
            return "plan vehicles"
        if self.steps is not None and len(msg.controls) != self.steps:
            return f"plan length {len(msg.controls)}, expected {self.steps}"
        if any(m.sender not in mine for m in msg.messages):
            return "assumed control of another vehicle"
        return ""

    def _check_deaths(self, t: float) -> bool:
        """Take the launcher's ``died`` notices; True when there was one."""
        if self.supervisor is None:
            return False
        died = self.supervisor.poll()
        if self.supervisor.orphaned:
            self.stop_requested = True  # the launcher is gone: end the run
        for ch, status in sorted(died.items()):
            name = self.by_chunk.get(ch)
            if name is None or not self.alive[name]:
                continue
            self.dead.add(name)
            self.counts["process_died"] += 1
            self.events.append(
                {"t": t, "kind": "process_died", "vehicles": [name], "status": float(status)}
            )
        return bool(died)

    def down(self, c: int, t: float) -> None:
        """Ask the launcher to kill controller ``c``'s process."""
        name = self.names[c]
        if self.supervisor is None:
            raise RuntimeError("outages need the launcher (flotilla agents)")
        self.supervisor.kill(name)
        self.alive[name] = False
        self.dead.discard(name)
        self.expect[name] = []
        self.hello.pop(name, None)

    def restart(self, c: int, t: float) -> bool:
        """Ask the launcher to start a new process for controller ``c``; wait until it is ready."""
        name = self.names[c]
        if self.supervisor is None:
            raise RuntimeError("outages need the launcher (flotilla agents)")
        self.incarnation[name] += 1
        self.beats.pop(name, None)  # the new process's heartbeats start its clock again
        self.stalled.discard(name)
        self.supervisor.start(name, self.incarnation[name])
        self.alive[name] = True
        required = {name} | {
            a
            for v in self.sim.controllers[c].vehicles
            for a in self.listeners.get(v, ())
            if self.alive[a]
        }
        if self.barrier(required, self.spec.restart_timeout):
            return True
        self.supervisor.kill(name)
        self.alive[name] = False
        return False

    def report(self) -> tuple[dict[str, int], list[dict[str, Any]]]:
        """The agents' counters summed (every incarnation), the plant's own, and all fault events."""
        total: Counter[str] = Counter()
        for stats in self.agent_stats.values():
            total.update(stats)
        total.update(self.counts)
        total.update(self.bus.counts)
        return dict(total), list(self.events)

    # -- the readiness barrier ---------------------------------------------------------------
    def _ready(self, a: str) -> bool:
        h = self.hello.get(a)
        if h is None or h.incarnation != self.incarnation[a]:
            return False
        for v in self.spec.neighbors[a]:
            o = self.owner.get(v)
            if o is None or o == a or not self.alive[o]:
                continue
            if h.heard.get(v) != self.incarnation[o]:
                return False
        return True

    def barrier(self, required: set[str], timeout: float) -> bool:
        """Ping until every required agent is up and has heard every live neighbour."""
        until = deadline_after(timeout)
        ping_to = set(required) | {
            self.owner[v] for a in required for v in self.spec.neighbors[a] if v in self.owner
        }
        ping_to = {a for a in ping_to if self.alive[a]}
        last = -1.0
        while not self.stop_requested and remaining(until) > 0:
            if all(self._ready(a) for a in required):
                return True
            self._check_deaths(0.0)
            if self.dead & required:
                return False
            now = time.monotonic()
            if now - last > 0.1:
                for a in sorted(ping_to):
                    ping = Ping(SCHEMA_VERSION, self.spec.run, "plant")
                    self.bus.put(self.keys.measurement(a), schema.encode(ping))
                last = now
            item = self.bus.recv(0.05)
            if item is not None:
                self._decode(*item)
        return False

    def stop_agents(self, reason: str) -> None:
        """Tell every agent the run is over."""
        stop = schema.encode(Stop(SCHEMA_VERSION, self.spec.run, "plant", reason))
        for a in self.spec.agents:
            if self.alive[a]:
                self.bus.put(self.keys.measurement(a), stop)

    # -- receiving ---------------------------------------------------------------------------
    def _decode(self, key: str, payload: bytes) -> schema.Wire | None:
        name = self.by_chunk.get(self.keys.name_in(key))
        if name is None:
            self._count_reject(Rejected("unknown_sender", key[:120]), None)
            return None
        msg = schema.decode(payload, self.exp, name)
        if isinstance(msg, Rejected):
            self._count_reject(msg, name)
            return None
        if isinstance(msg, Hello):
            self.hello[name] = msg
            return None
        return msg

    def _count_reject(self, r: Rejected, name: str | None) -> None:
        """Count (never log: a flood must not grow anything but a counter)."""
        self.counts[f"rejected_{r.reason}"] += 1


def mark_dead_updates(result: Any, fleet: RemoteFleet) -> int:
    """Record the updates an agent's dead process did not plan as ``down``, not ``missed``.

    The simulator sees only a missing plan (``missed`` and a ``deadline_miss`` event);
    a process that had died is down, as in an outage: its updates count in
    ``faults.updates_down``, and ``deadline_miss`` / ``updates_missed`` stay for live
    agents that were late. Returns the number of updates relabelled.
    """
    n = 0
    drop: set[tuple[float, tuple[str, ...]]] = set()
    for k, c in fleet.dead_updates:
        if k < result.statuses.shape[0] and result.statuses[k, c] == "missed":
            result.statuses[k, c] = "down"
            drop.add((float(result.update_times[k]), tuple(fleet.sim.controllers[c].vehicles)))
            n += 1
    if drop:
        result.events[:] = [
            e
            for e in result.events
            if not (
                e.get("kind") == "deadline_miss"
                and (float(e["t"]), tuple(e.get("vehicles", ()))) in drop
            )
        ]
        result.meta["updates_down"] = int(result.meta.get("updates_down", 0)) + n
    return n


def rejected_total(network: dict[str, Any]) -> int:
    """Messages dropped by any check (the sum of the ``rejected_*`` counters)."""
    return int(sum(warn.rejected(network).values()))


def runtime_metrics(fleet: RemoteFleet) -> dict[str, Any]:
    """Wall time per update (publish observations → last plan in), ms, and the process count."""
    w = 1e3 * np.asarray(fleet.update_wall, float)
    stats = (
        {"median": float(np.median(w)), "p95": float(np.percentile(w, 95)), "max": float(w.max())}
        if w.size
        else {"median": None, "p95": None, "max": None}
    )
    return {
        "update_ms": stats,
        "agents": len(fleet.spec.agents),
        "processes": len(fleet.spec.agents) + 1,
    }


def serve(spec: RunSpec, supervisor: PipeSupervisor | None, progress: bool) -> int:
    """Run the plant of a multi-process run and write its results; the exit status."""
    from tqdm import tqdm

    sc = scenario.load(spec.scenario)
    run = build(sc)
    sim = run.simulator
    try:
        bus = spec.bus(PLANT, spec.plant_port, [], epoch=0)
    except PortInUse as e:
        print(f"plant: {e}", file=sys.stderr)
        return PORT_IN_USE
    fleet = RemoteFleet(sim, spec, bus, supervisor)
    live = from_spec(spec.extra, spec.realtime, scenario_obstacles(sc))

    def on_signal(signum: int, frame: FrameType | None) -> None:
        fleet.stop_requested = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    out = Path(spec.out)
    try:
        if live is not None:
            live.advertise(sim)
            live.wait_for_client(float(spec.extra.get("live_wait") or 0.0))
        t = time.perf_counter()
        ready = fleet.barrier(set(spec.agents), spec.start_timeout)
        barrier_s = time.perf_counter() - t
        if not ready:
            missing = [a for a in spec.agents if not fleet._ready(a)]
            if fleet.stop_requested:
                return 130  # stopped before the first update: no results (nothing is published)
            heard = {a: (h.incarnation, h.heard) for a, h in fleet.hello.items()}
            print(
                f"plant: agents not ready after {spec.start_timeout} s: {missing} "
                f"(hello: incarnation, heard: {heard})",
                file=sys.stderr,
            )
            return 3
        if spec.live:
            with atomic_write(Path(spec.live) / "ready") as fh:
                fh.write(f"{barrier_s:.3f}\n")
        n = sim.n_updates
        with tqdm(total=n, desc=f"{sc.name} (agents)", unit="update", disable=not progress) as bar:
            result = sim.run(
                lambda k, total: bar.update(1), fleet=fleet, stop=lambda: fleet.stop_requested,
                observer=live,
            )
        fleet.stop_agents("done" if not fleet.stop_requested else "interrupted")
        result.meta["runtime"] = {"run": spec.run, "barrier_s": barrier_s, **runtime_metrics(fleet)}
        mark_dead_updates(result, fleet)
        m: dict[str, Any] = metrics.compute(result) if len(result.update_times) else {"updates": 0}
        if isinstance(m.get("faults"), dict):  # rejections are counters, not events: their sum
            m["faults"]["message_rejected"] = rejected_total(dict(m.get("network") or {}))
        m["runtime"] = result.meta["runtime"]
        if "stopped_at" in result.meta:
            m["stopped_at"] = result.meta["stopped_at"]
        m["warnings"] = warn.check(m)  # after the runtime's counters: the same checks as flotilla run
        write_run(out, sc, result, m, figures=not bool(spec.extra.get("no_figures")))
        return 130 if fleet.stop_requested else 0
    finally:
        fleet.stop_agents("plant exiting")
        bus.close()
        if supervisor is not None and supervisor.orphaned and spec.private:
            remove_private(Path(spec.private))  # the launcher was killed: nobody else removes the keys
        if live is not None:
            live.close()
            print(live.summary(), file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``RUNTIME_JSON [--fds R,W] [--quiet]``."""
    p = argparse.ArgumentParser(prog="python -m flotilla.runtime.plant")
    p.add_argument("spec")
    p.add_argument("--fds", help="the launcher's pipe: read,write file descriptors")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    spec = RunSpec.load(args.spec)
    try:
        spec.check_port(PLANT, spec.plant_port)  # before the (slower) build
    except PortInUse as e:
        print(f"plant: {e}", file=sys.stderr)
        return PORT_IN_USE
    supervisor = None
    if args.fds:
        r, w = (int(x) for x in args.fds.split(","))
        supervisor = PipeSupervisor(r, os.fdopen(w, "w"))

        def orphaned() -> None:  # the launcher is gone: nobody can publish this run, so nothing is kept
            if spec.private:
                remove_private(Path(spec.private))
            shutil.rmtree(spec.out, ignore_errors=True)

        exit_with(spec.launcher, orphaned)
    try:
        return serve(spec, supervisor, progress=not args.quiet)
    except Exception as e:  # one line where the user looks (stderr), the traceback in the log (stdout)
        import traceback

        traceback.print_exc(file=sys.stdout)
        sys.stdout.flush()
        first = (str(e).strip().splitlines() or [""])[0]
        print(f"plant: {type(e).__name__}: {first} (traceback in runtime/logs/plant.log)", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
