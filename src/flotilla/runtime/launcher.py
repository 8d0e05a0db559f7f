"""``flotilla agents``: start the plant process and one process per controller, supervise, stop.

A run folder of ``flotilla agents`` is written like one of ``flotilla run``
(:class:`flotilla.fsio.OutputFolder`): the plant writes the results into a unique
hidden sibling of ``--out``, which is renamed into place whole when the run ended
with results (done, or stopped by Ctrl-C after its first update). A run that fails,
is killed, or is stopped before its first update leaves ``--out`` as it was: the
folder is complete or absent.

What the processes need while they run is never in the published folder: the
launcher writes it into the run's **live folder** (:func:`flotilla.fsio.live_folder`,
``.<out name>.flotilla-live-<pid>-<random>`` beside ``--out``, mode 0700): the
resolved scenario, the run spec ``runtime.json``, one log per process (``logs/``),
the private keys (``private/``), and ``ready`` once the readiness barrier is passed.
On success the logs move to the run folder's ``runtime/logs/`` and the live folder is
removed; after a failure it is kept (its logs are named in the error line) until the
next writer of the same ``--out`` removes it.

The launcher starts every agent and the plant in their own process groups (so a
terminal's Ctrl-C reaches only the launcher), and then serves the plant's requests to
kill and restart agents (the scenario's outages). On Ctrl-C (SIGINT) or SIGTERM it
tells the plant to stop: the plant ends the run at the next update, writes the results
of what ran, and tells the agents to stop; whatever is still running after a grace
period is terminated, then killed.

Security (:mod:`flotilla.runtime.security`): before starting anything the launcher
makes the run's private folder (0700) with a certificate authority, one certificate
per process and each process's topic keys; it removes the folder when the run ends.
It watches its children: an agent that ends unasked is reported to the plant at once
(``died``); a child that cannot listen on its port ends the run with one line naming
the port; a plant that dies takes the agents with it.
"""

from __future__ import annotations

import os
import select
import shutil
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any

from flotilla import fsio, scenario
from flotilla.build import build
from flotilla.errors import FlotillaError, ScenarioError
from flotilla.fsio import atomic_write
from flotilla.runtime import liveness, security
from flotilla.runtime.schema import MAX_MESSAGE_BYTES
from flotilla.runtime.spec import PORT_IN_USE, RunSpec
from flotilla.runtime.transport import chunk, free_ports, port_in_use
from flotilla.scenario import Scenario
from flotilla.sim.simulator import controller_name


class AgentsFailed(FlotillaError):
    """The plant process of ``flotilla agents`` failed: one line naming the kept logs.

    Attributes
    ----------
    status : int
        The plant's exit status.
    logs : Path
        The per-process logs (in the run's live folder, kept after a failure).
    """

    def __init__(self, status: int, logs: Path) -> None:
        why = _last_plant_line(logs)
        super().__init__(f"the plant process failed (status {status}{': ' + why if why else ''}); see {logs}/")
        self.status, self.logs = status, logs


def _last_plant_line(logs: Path) -> str:
    """The plant's own one-line reason (its last ``plant: ...`` line on stderr), if it wrote one."""
    try:
        text = (logs / "plant-stderr.log").read_text(errors="replace")
    except OSError:
        return ""
    lines = [ln.strip() for ln in text.splitlines() if ln.startswith("plant: ")]
    return lines[-1].removeprefix("plant: ") if lines else ""


@dataclass(frozen=True)
class AgentOptions:
    """Options of ``flotilla agents`` (see ``flotilla agents --help``).

    Parameters
    ----------
    host : str
        Address every process listens on (default loopback only).
    port_base : int, optional
        Plant on ``port_base``, agents on the next ports (default: free ports).
    deadline : float
        Per-update deadline, s.
    start_timeout : float, optional
        Readiness barrier before t_0, s (default 60 s + 1 s per agent).
    restart_timeout : float
        s.
    run_id : str, optional
        Default: random.
    realtime : bool
        Pace updates at δ of wall time.
    figures : bool
    progress : bool
    max_bytes : int
    env : dict
        Extra environment variables of the children.
    insecure : bool
        Plain TCP without certificates or access control (messages are still sealed).
    respawn : bool
        Restart an agent process that dies unasked.
    live : dict of str to str
        ``--live``: ``{"live": "HOST:PORT", "live_wait": S}`` for the plant (:func:`flotilla.live.from_spec`).
    stall_after : float, optional
        Heartbeats stopped this long (s of wall time) make an agent stalled (default
        :func:`flotilla.runtime.liveness.stall_after` of δ: δ, at least 0.1 s).
    """

    host: str = "127.0.0.1"
    port_base: int | None = None
    deadline: float = 5.0
    start_timeout: float | None = None
    restart_timeout: float = 30.0
    run_id: str | None = None
    realtime: bool = False
    figures: bool = True
    progress: bool = True
    max_bytes: int = MAX_MESSAGE_BYTES
    env: dict[str, str] = field(default_factory=dict)
    insecure: bool = False
    respawn: bool = False
    live: dict[str, str] = field(default_factory=dict)
    stall_after: float | None = None


class Supervisor:
    """Starts, kills and stops the processes of one run.

    Parameters
    ----------
    spec : RunSpec
    spec_path : Path
    logs : Path
        Folder of the per-process logs.
    env : dict, optional
        Extra environment variables for the children.
    """

    def __init__(
        self, spec: RunSpec, spec_path: Path, logs: Path, env: dict[str, str] | None = None
    ) -> None:
        self.spec, self.spec_path, self.logs = spec, spec_path, logs
        logs.mkdir(parents=True, exist_ok=True)
        self.env = {**os.environ, **(env or {})}
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        # one BLAS thread per process: V processes share the machine's cores
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            self.env.setdefault(var, "1")
        self.agents: dict[str, subprocess.Popen[bytes]] = {}
        self.retired: list[subprocess.Popen[bytes]] = []
        self.plant: subprocess.Popen[bytes] | None = None
        self._logs: list[IO[bytes]] = []
        #: one line saying why the run could not go on (a port in use), or empty
        self.failure = ""

    def reap(self) -> list[tuple[str, int]]:
        """Agents whose process ended unasked since the last call, with their exit status."""
        out = []
        for agent, p in list(self.agents.items()):
            rc = p.poll()
            if rc is not None:
                del self.agents[agent]
                self.retired.append(p)
                out.append((agent, rc))
                if rc == PORT_IN_USE and not self.failure:
                    self.failure = (
                        f"port {self.spec.ports[agent]} on {self.spec.host} is in use "
                        f"(agent {agent})"
                    )
        return out

    def _log(self, name: str) -> IO[bytes]:
        fh = open(self.logs / f"{name}.log", "ab")
        self._logs.append(fh)
        return fh

    def start_agent(self, agent: str, incarnation: int) -> None:
        """Spawn the agent's process (its previous one must be gone)."""
        log = self._log(f"agent-{chunk(agent)}")
        log.write(f"--- incarnation {incarnation}\n".encode())
        log.flush()
        self.agents[agent] = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "flotilla.runtime.agent",
                str(self.spec_path),
                agent,
                str(incarnation),
            ],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=log,
            env=self.env,
            start_new_session=True,
        )

    def kill_agent(self, agent: str) -> None:
        """SIGKILL the agent's process and reap it."""
        p = self.agents.pop(agent, None)
        if p is not None:
            p.kill()
            p.wait()
            self.retired.append(p)

    def start_plant(self, quiet: bool) -> tuple[int, int]:
        """Spawn the plant with a request pipe; returns the launcher's (read, write) fds."""
        req_r, req_w = os.pipe()  # plant -> launcher
        rep_r, rep_w = os.pipe()  # launcher -> plant
        cmd = [
            sys.executable,
            "-m",
            "flotilla.runtime.plant",
            str(self.spec_path),
            "--fds",
            f"{rep_r},{req_w}",
        ]
        if quiet:
            cmd.append("--quiet")
        self.plant = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=self._log("plant"),
            stderr=None if not quiet else self._log("plant-stderr"),
            env=self.env,
            pass_fds=(rep_r, req_w),
            start_new_session=True,
            # SIGINT ignored until the plant installs its own handler (a Ctrl-C during its
            # imports must not kill it: the launcher repeats the request until it is heard)
            preexec_fn=_ignore_sigint,
        )
        os.close(rep_r)
        os.close(req_w)
        return req_r, rep_w

    def stop_all(self, grace: float = 5.0) -> None:
        """Terminate whatever still runs (SIGTERM, then SIGKILL after ``grace``)."""
        first = grace
        if self.plant is not None and self.plant.poll() not in (None, 0, 130):
            first, grace = 0.0, min(grace, 1.0)  # the plant died: nobody tells the agents to stop
        self._stop_all(first, grace)

    def _stop_all(self, first: float, grace: float) -> None:
        procs = [p for p in [self.plant, *self.agents.values()] if p is not None]
        until = time.monotonic() + first
        for p in procs:
            while p.poll() is None and time.monotonic() < until:
                time.sleep(0.02)
        for p in procs:
            if p.poll() is None:
                p.terminate()
        until = time.monotonic() + grace
        for p in procs:
            while p.poll() is None and time.monotonic() < until:
                time.sleep(0.02)
            if p.poll() is None:
                p.kill()
                p.wait()
        for fh in self._logs:
            fh.close()
        self._logs.clear()

    def pids(self) -> list[int]:
        """Process ids of every process started so far."""
        out = [p.pid for p in [*self.agents.values(), *self.retired]]
        return out + ([self.plant.pid] if self.plant is not None else [])


def portable_toml(sc: Scenario) -> str:
    """The scenario as TOML that every process loads back to the same :class:`Scenario`.

    Defaults are left out (a family's checks may reject a key it does not use even at
    its default) and so is a generator's ``fleet`` table (the vehicle list is its expansion).
    """
    import tomli_w

    data = sc.model_dump(exclude_none=True, exclude_defaults=True)
    data.pop("fleet", None)
    text = tomli_w.dumps(data)
    back = scenario.from_dict(scenario.tomllib.loads(text))
    if back.model_copy(update={"fleet": sc.fleet}) != sc:
        raise ScenarioError("", "the scenario does not survive a TOML round trip")
    return text


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def prepare(sc: Scenario, out: Path, live: Path, options: AgentOptions) -> RunSpec:
    """Check the scenario, choose ports and write the live folder ``live`` (scenario, keys, spec).

    The plant writes the run's results into ``out``; everything the processes need
    while they run is in ``live`` (never published): ``scenario.toml``,
    ``runtime.json``, ``private/``, ``logs/``.
    """
    run = build(sc)
    ctrls = run.simulator.controllers
    names = [controller_name(c) for c in ctrls]
    run_id = options.run_id or uuid.uuid4().hex[:12]
    if not run_id or any(ch in run_id for ch in "/*$?#"):
        raise ScenarioError("run-id", f"not usable as a key chunk: {run_id!r}")
    if options.port_base is not None:
        ports = [options.port_base + i for i in range(len(names) + 1)]
        for p in ports:
            if port_in_use(options.host, p):
                raise ScenarioError("port-base", f"port {p} on {options.host} is in use")
    else:
        ports = free_ports(len(names) + 1, options.host)
    live.mkdir(parents=True, exist_ok=True)
    private = security.private_folder(live / "private")
    vehicles = {a: list(c.vehicles) for a, c in zip(names, ctrls)}
    neighbors = {a: list(c.neighbors) for a, c in zip(names, ctrls)}
    table = security.topics(run_id, names, vehicles, neighbors)
    if not options.insecure:
        security.make_pki(private, run_id, [security.PLANT, *names], [options.host])
    security.write_keys(private, security.new_secret(), table)

    with atomic_write(live / "scenario.toml") as fh:
        fh.write(portable_toml(sc))
    n = len(names)
    spec = RunSpec(
        run=run_id,
        scenario=str((live / "scenario.toml").resolve()),
        out=str(out.resolve()),
        host=options.host,
        plant_port=ports[0],
        ports={a: ports[i + 1] for i, a in enumerate(names)},
        agents=names,
        vehicles=vehicles,
        neighbors=neighbors,
        deadline=options.deadline,
        start_timeout=options.start_timeout
        if options.start_timeout is not None
        else 60.0 + 1.0 * n,
        restart_timeout=options.restart_timeout,
        idle_timeout=max(300.0, 10 * options.deadline),
        max_bytes=options.max_bytes,
        realtime=options.realtime,
        tls=not options.insecure,
        private=str(private.resolve()),
        respawn=options.respawn,
        extra={"no_figures": "" if options.figures else "1", **options.live},
        live=str(live.resolve()),
        launcher=os.getpid(),
        stall_after=options.stall_after if options.stall_after is not None else liveness.stall_after(sc.controller.update_period),
    )
    spec.save(live / "runtime.json")
    return spec


def run_agents(sc: Scenario, out: str | Path, options: AgentOptions | None = None) -> int:
    """Run a scenario as separate processes; the plant's exit status (0: done, 130: interrupted).

    The run folder ``out`` is written atomically (:class:`flotilla.fsio.OutputFolder`): it
    appears whole when the run ended with results (status 0, or 130 for a run stopped
    by Ctrl-C after its first update), and is left as it was otherwise.

    Parameters
    ----------
    sc : Scenario
    out : str or Path
        Run folder (the same files as ``flotilla run`` writes, plus ``runtime/logs/``).
    options : AgentOptions, optional

    Raises
    ------
    KeyboardInterrupt
        Stopped before the run's first update (nothing is written).
    AgentsFailed
        The plant failed (one line naming the logs, kept in the live folder).
    FlotillaError
        A port was taken (one line naming it).
    """
    options = options or AgentOptions()
    if sc.controller.batch != "never":
        # one process per vehicle: never fold followers into one batched controller
        sc = sc.model_copy(
            update={"controller": sc.controller.model_copy(update={"batch": "never"})}
        )
    with fsio.OutputFolder(out, kind="run") as tmp:
        keep = False
        live: Path | None = None
        try:
            live = fsio.live_folder(out)
            code, interrupted, failure = _run(sc, tmp, live, options)
            if failure:
                raise FlotillaError(failure)
            if code not in (0, 130) or not (tmp / "metrics.json").exists():
                # no complete results (the plant failed, was killed, or stopped before
                # its first update): nothing is published
                if interrupted or code == 130:
                    raise KeyboardInterrupt
                keep = True
                raise AgentsFailed(code, live / "logs")
            if (live / "logs").is_dir():
                (tmp / "runtime").mkdir(exist_ok=True)
                os.replace(live / "logs", tmp / "runtime" / "logs")
        finally:
            if live is not None:
                # a Ctrl-C in the middle would leave part of the folder behind: it waits
                with fsio.signals_deferred():
                    security.remove_private(live / "private")
                    if not keep:
                        shutil.rmtree(live, ignore_errors=True)
    return code


def _run(sc: Scenario, out: Path, live: Path, options: AgentOptions) -> tuple[int, bool, str]:
    """Prepare, start, serve and stop one run: (plant status, interrupted, failure line)."""
    spec = prepare(sc, out, live, options)
    sup = Supervisor(spec, live / "runtime.json", live / "logs", options.env)
    interrupted = [0]

    def on_signal(signum: int, frame: FrameType | None) -> None:
        interrupted[0] += 1
        if sup.plant is not None and sup.plant.poll() is None:
            sup.plant.send_signal(signal.SIGINT if interrupted[0] == 1 else signal.SIGKILL)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    code = 1
    try:
        for a in spec.agents:
            sup.start_agent(a, 0)
        req_r, rep_w = sup.start_plant(quiet=not options.progress)
        code = _serve(sup, req_r, rep_w, interrupted)
        if code == PORT_IN_USE and not sup.failure:
            sup.failure = f"port {spec.plant_port} on {spec.host} is in use (plant)"
    finally:
        sup.stop_all()
        security.remove_private(Path(spec.private))
        for s, h in old.items():
            signal.signal(s, h)
    return code, bool(interrupted[0]), sup.failure


def _serve(sup: Supervisor, req_r: int, rep_w: int, interrupted: list[int]) -> int:
    """Answer the plant's kill/start requests until it exits; its exit status."""
    assert sup.plant is not None
    by_chunk = {chunk(a): a for a in sup.spec.agents}
    buf = b""
    hard_deadline: float | None = None
    last_forward = 0.0
    with os.fdopen(rep_w, "w") as reply:
        try:
            while sup.plant.poll() is None:
                if interrupted[0] and hard_deadline is None:
                    hard_deadline = time.monotonic() + 60.0
                if interrupted[0] == 1 and time.monotonic() - last_forward > 1.0:
                    sup.plant.send_signal(signal.SIGINT)  # repeated until the plant is done
                    last_forward = time.monotonic()
                if hard_deadline is not None and time.monotonic() > hard_deadline:
                    sup.plant.kill()
                    break
                for agent, rc in sup.reap():
                    if sup.failure:
                        sup.plant.kill()
                        break
                    reply.write(f"died {chunk(agent)} {rc}\n")
                    reply.flush()
                try:
                    ready, _, _ = select.select([req_r], [], [], 0.1)
                except InterruptedError:
                    continue
                if not ready:
                    continue
                data = os.read(req_r, 4096)
                if not data:
                    sup.plant.wait()
                    break
                buf += data
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    reply.write(_request(sup, line.decode(), by_chunk) + "\n")
                    reply.flush()
        except BrokenPipeError:
            pass
        finally:
            os.close(req_r)
    return sup.plant.wait()


def _request(sup: Supervisor, line: str, by_chunk: dict[str, str]) -> str:
    parts = line.split()
    agent = by_chunk.get(parts[1]) if len(parts) >= 2 else None
    if agent is not None:
        if parts[0] == "kill":
            sup.kill_agent(agent)
            return "ok"
        if parts[0] == "start" and len(parts) == 3:
            sup.kill_agent(agent)
            sup.start_agent(agent, int(parts[2]))
            return "ok"
    return "error"


def summary(out: str | Path) -> dict[str, Any]:
    """The metrics a finished (or interrupted) run wrote."""
    import json

    return dict(json.loads((Path(out) / "metrics.json").read_text()))
