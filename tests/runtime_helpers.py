"""What the tests of ``flotilla agents`` share: starting a run, finding its live files, waiting.

A run's published folder (``--out``) appears only at the end; while it goes, its
spec, logs and keys are in its live folder (:func:`flotilla.fsio.live_folder`, a hidden
sibling of ``--out``), and the plant writes ``ready`` there when the readiness barrier
is passed. Every wait here is on something the run writes, bounded by the run's own
end: a wait returns as soon as the launcher exits, so no test depends on how long
start-up takes under load.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flotilla import fsio, scenario
from flotilla.build import simulate
from flotilla.sim.result import Result

BASE = "wang2011-sim1-relative"
#: seconds a run of these tests may take after its work is done (a bound, not a window)
TIMEOUT = 300.0


def procs_naming(text: str) -> list[int]:
    """Pids of live processes (not this one, not zombies) whose command line contains ``text``."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().rsplit(")", 1)[-1].split()[0]
        except (OSError, IndexError):
            continue
        if text in cmd and state != "Z":
            out.append(int(d.name))
    return out


def kill_naming(text: str) -> None:
    """SIGCONT and SIGKILL every process whose command line contains ``text``."""
    for pid in procs_naming(text):
        for sig in (signal.SIGCONT, signal.SIGKILL):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)


def wait_for(pred: Callable[[], Any], timeout: float) -> bool:
    """Poll ``pred`` every 50 ms until it is true (True) or ``timeout`` s have passed (False)."""
    until = time.monotonic() + timeout
    while time.monotonic() < until:
        if pred():
            return True
        time.sleep(0.05)
    return bool(pred())


def agents_cmd(out: Path, *args: str, name: str = BASE) -> list[str]:
    """``flotilla agents NAME --out OUT -q --no-figures ARGS``."""
    flags = ["--out", str(out), "-q", "--no-figures"]
    return [sys.executable, "-m", "flotilla", "agents", name, *flags, *args]


def agents(out: Path, *args: str, name: str = BASE) -> subprocess.CompletedProcess[str]:
    """Run ``flotilla agents`` to its end."""
    return subprocess.run(agents_cmd(out, *args, name=name), capture_output=True, text=True, timeout=TIMEOUT)


def reference(*overrides: str, name: str = BASE) -> Result:
    """The same scenario simulated in this process (``flotilla run``'s loop)."""
    return simulate(scenario.load(name, list(overrides)))


@dataclass
class Run:
    """A ``flotilla agents`` process under way, with its output folder."""

    out: Path
    proc: subprocess.Popen[str]
    err: str = ""

    def going(self) -> bool:
        """The launcher has not exited."""
        return self.proc.poll() is None

    def live(self) -> Path:
        """The run's live folder, once its spec is written (fails if the launcher ends first)."""
        found: list[Path] = []

        def spec_written() -> bool:
            found[:] = [d for d in fsio.live_folders(self.out) if (d / "runtime.json").exists()]
            return bool(found) or not self.going()

        wait_for(spec_written, TIMEOUT)
        assert found, f"no live folder of {self.out} (launcher status {self.proc.poll()})"
        return found[-1]

    def spec_path(self) -> Path:
        return self.live() / "runtime.json"

    def spec(self) -> dict[str, Any]:
        return dict(json.loads(self.spec_path().read_text()))

    def log(self, agent: str) -> Path:
        """An agent's log while the run goes."""
        return self.live() / "logs" / f"agent-{agent}.log"

    def ready(self, after: float = 0.0) -> None:
        """Wait until the plant passed the readiness barrier (its ``ready`` file), then ``after`` s."""
        ready = self.live() / "ready"
        wait_for(lambda: ready.exists() or not self.going(), TIMEOUT)
        assert ready.exists(), f"the run ended before it was ready (status {self.proc.poll()})"
        time.sleep(after)

    def under_way(self, agents: str = "123", after: float = 0.0) -> None:
        """Wait until every agent in ``agents`` logged its first update, then ``after`` s."""
        logs = [self.log(a) for a in agents]

        def first() -> bool:
            return all(f.exists() and "first update" in f.read_text() for f in logs)

        wait_for(lambda: first() or not self.going(), TIMEOUT)
        assert first(), f"the run ended before every agent planned (status {self.proc.poll()})"
        time.sleep(after)

    def pid(self, agent: str, incarnation: int = 0) -> int:
        """The pid of an agent's process (of that incarnation)."""
        text = f"{self.spec_path()} {agent} {incarnation}"
        wait_for(lambda: procs_naming(text) or not self.going(), TIMEOUT)
        pids = procs_naming(text)
        assert pids, f"no process of agent {agent}"
        return pids[0]

    def plant_pid(self) -> int:
        pids = procs_naming(f"flotilla.runtime.plant {self.spec_path()}")
        assert len(pids) == 1, pids
        return pids[0]


@contextlib.contextmanager
def running(out: Path, *args: str, name: str = BASE) -> Iterator[Run]:
    """Start ``flotilla agents`` in the background; at the end of the block wait for it to end.

    Whatever of the run still runs when the block is left (a failed assertion) is killed.
    """
    proc = subprocess.Popen(agents_cmd(out, *args, name=name), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    run = Run(out, proc)
    try:
        yield run
        run.err = proc.communicate(timeout=TIMEOUT)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        kill_naming(str(out.parent))


def no_process_left(out: Path, timeout: float = 10.0) -> bool:
    """True when no process names ``out``'s folder (launcher, plant, agents) within ``timeout`` s."""
    return wait_for(lambda: procs_naming(str(out.parent)) == [], timeout)
