"""Issue 15: interrupted and concurrent writers leave complete folders or none.

``flotilla run``, ``flotilla sweep`` and ``flotilla agents`` are started as processes and sent SIGINT or
SIGKILL at random moments (seeded); after every trial the output folder must be
absent or complete, and a final run must leave no temporary sibling behind. Two
writers on one folder at once must both finish (runs) or one be refused in one line
(sweeps), never crash.
"""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flotilla import fsio
from flotilla.sim.result import Result
from runtime_helpers import kill_naming

BASE = "wang2011-sim1-relative"
RUN_FILES = ("scenario.toml", "metrics.json", "trajectory.csv", "updates.csv", "result.npz", "result.json")
FIGURES = ("positions.png", "formation_error.png", "inputs.png", "cost.png")
#: ``FLOTILLA_TRIALS=10 pytest tests/test_interrupt.py`` runs ten times as many random trials
#: (100 interrupted ``run``\ s, 60 ``agents``): a soak; the suite itself keeps to the counts below
TRIALS = max(1.0, float(os.environ.get("FLOTILLA_TRIALS", "1")))
N_RUN_TRIALS = round(10 * TRIALS)
N_SWEEP_TRIALS = round(6 * TRIALS)
N_RUN_PAIRS = round(3 * TRIALS)
N_SWEEP_PAIRS = round(2 * TRIALS)
N_AGENTS_TRIALS = round(6 * TRIALS)

pytestmark = pytest.mark.slow


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "flotilla", *args]


def run_args(out: Path) -> list[str]:
    return cli("run", BASE, "--set", "duration=4.0", "--out", str(out), "-q")


def agents_args(out: Path) -> list[str]:
    return cli("agents", BASE, "--set", "duration=2.0", "--out", str(out), "-q")


def sweep_args(out: Path) -> list[str]:
    return cli("sweep", BASE, "--set", "duration=2.0", "--grid", "controller.kappa=20,50", "--seeds", "2",
               "--workers", "2", "--out", str(out), "-q")  # fmt: skip


def visible(parent: Path) -> list[str]:
    return sorted(e for e in os.listdir(parent) if not e.startswith("."))


def check_run(d: Path) -> None:
    """``d`` is a complete run folder: every file there and readable."""
    assert (d / fsio.MARKER).is_file()
    for f in (*RUN_FILES, *FIGURES):
        assert (d / f).is_file(), f
    json.loads((d / "metrics.json").read_text())
    r = Result.load(d)
    assert len((d / "trajectory.csv").read_text().splitlines()) == 1 + len(r.times) * len(r.vehicles)
    for f in FIGURES:
        assert (d / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [e for e in os.listdir(d) if e.endswith(".tmp")]


def check_sweep(d: Path) -> int:
    """``d`` is a consistent sweep folder; the number of finished runs."""
    assert (d / fsio.MARKER).is_file()
    ids = set()
    for p in (d / "runs").glob("*.json"):
        rec = json.loads(p.read_text())
        assert rec["id"] == p.stem and isinstance(rec["metrics"], dict)
        ids.add(p.stem)
    if (d / "results.csv").exists():
        with open(d / "results.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert {r["id"] for r in rows} <= ids
    if (d / "summary.png").exists():
        assert (d / "summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return len(ids)


def no_process_mentions(text: str) -> bool:
    """True when no live process has ``text`` in its command line (orphaned pool workers)."""
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
            state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
        except OSError:
            continue
        if text in cmd and state != "Z":
            return False
    return True


def timed(args: list[str], cwd: Path) -> float:
    t0 = time.perf_counter()
    subprocess.run(args, check=True, cwd=cwd)
    return time.perf_counter() - t0


def _default_sigint() -> None:
    # a parent started in the background may have left SIGINT ignored: the child must hear it
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Moments:
    """Random moments within a run, from its measured length, shortened by every run that finished first.

    A run that outpaced its signal shows the machine got faster (less load than when ``full``
    was timed), so the later trials still fall inside the run.
    """

    def __init__(self, seed: int, full: float) -> None:
        self.rng = np.random.default_rng(seed)
        self.full = full

    def draw(self) -> float:
        return float(self.rng.uniform(0.2, max(0.3, 0.9 * self.full)))

    def finished(self, elapsed: float) -> None:
        self.full = min(self.full, elapsed)


def interrupt(
    args: list[str], sig: int, delay: float, cwd: Path, moments: Moments | None = None
) -> tuple[int, str, int]:
    """Start ``args``, send ``sig`` after ``delay`` s (unless it finished): status, stderr, pid."""
    t0 = time.perf_counter()
    p = subprocess.Popen(
        args, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint
    )
    try:
        p.wait(timeout=delay)
        if moments is not None:
            moments.finished(time.perf_counter() - t0)
    except subprocess.TimeoutExpired:
        p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    return p.returncode, err, p.pid


def test_interrupted_runs_leave_a_complete_folder_or_none(tmp_path: Path) -> None:
    out = tmp_path / "o"
    moments = Moments(15, min(timed(run_args(out), tmp_path) for _ in range(2)))  # the first one imports cold
    check_run(out)
    outcomes: dict[str, int] = {"interrupted": 0, "finished first": 0, "absent": 0}
    for trial in range(N_RUN_TRIALS):
        sig = signal.SIGINT if trial % 2 == 0 else signal.SIGKILL
        if trial == N_RUN_TRIALS // 2:  # the second half starts without an earlier folder
            shutil.rmtree(out)
        delay = moments.draw()
        code, err, pid = interrupt(run_args(out), sig, delay, tmp_path, moments)
        outcomes["finished first" if code == 0 else "interrupted"] += 1
        assert visible(tmp_path) in ([], ["o"]), visible(tmp_path)
        if out.exists():
            check_run(out)
        else:
            outcomes["absent"] += 1
        outcomes.setdefault(f"{signal.Signals(sig).name} {'finished' if code == 0 else 'stopped'}", 0)
        outcomes[f"{signal.Signals(sig).name} {'finished' if code == 0 else 'stopped'}"] += 1
        if sig == signal.SIGINT:  # Ctrl-C removes its own temporary folder (a killed one's: the next run)
            assert not [e for e in os.listdir(tmp_path) if f"-{pid}-" in e], (trial, delay, err)
    subprocess.run(run_args(out), check=True, cwd=tmp_path)
    check_run(out)
    assert os.listdir(tmp_path) == ["o"], "the killed runs' temporary folders are gone"
    assert outcomes["interrupted"] >= N_RUN_TRIALS // 2, outcomes
    print(f"run trials: {N_RUN_TRIALS}, {outcomes}")


def test_interrupted_sweeps_resume_to_the_same_table(tmp_path: Path) -> None:
    ref, out = tmp_path / "ref", tmp_path / "s"
    timed(sweep_args(tmp_path / "warm"), tmp_path)
    shutil.rmtree(tmp_path / "warm")
    moments = Moments(16, timed(sweep_args(ref), tmp_path))
    assert check_sweep(ref) == 4
    interrupted = 0
    for trial in range(N_SWEEP_TRIALS):
        sig = signal.SIGINT if trial % 2 == 0 else signal.SIGKILL
        if trial % 4 == 0 and out.exists():  # now and then start over
            shutil.rmtree(out)
        code, _, _ = interrupt(sweep_args(out), sig, moments.draw(), tmp_path, moments)
        interrupted += code != 0
        assert visible(tmp_path) in (["ref"], ["ref", "s"])
        if out.exists():
            check_sweep(out)
        deadline = time.monotonic() + 10
        while not no_process_mentions(str(out)) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert no_process_mentions(str(out)), "no pool worker outlives a killed sweep"
    subprocess.run(sweep_args(out), check=True, cwd=tmp_path)
    assert check_sweep(out) == 4
    assert (out / "results.csv").read_text() == (ref / "results.csv").read_text()
    assert interrupted >= N_SWEEP_TRIALS // 2
    print(f"sweep trials: {N_SWEEP_TRIALS}, interrupted {interrupted}")


#: CPython's own report of a SIGINT that lands inside importlib's frozen bootstrap (a weakref
#: callback, where no code of flotilla can catch it): printed by the interpreter during start-up
_IMPORT_INTERRUPT = re.compile(
    r"Exception ignored in: <function _get_module_lock\.<locals>\.cb at 0x[0-9a-f]+>\n"
    r"Traceback \(most recent call last\):\n"
    r"(?:  File \"<frozen importlib\._bootstrap>\".*\n)+"
    r"KeyboardInterrupt: ?\n?"
)


def flotilla_traceback(err: str) -> bool:
    """A traceback in ``err`` other than the interpreter's own start-up report above."""
    return "Traceback" in _IMPORT_INTERRUPT.sub("", err)


def test_two_writers_on_one_folder_never_crash(tmp_path: Path) -> None:
    out = tmp_path / "o"
    for _ in range(N_RUN_PAIRS):
        ps = [subprocess.Popen(run_args(out), cwd=tmp_path, stderr=subprocess.PIPE, text=True) for _ in range(2)]
        results = [(p.wait(timeout=300), p.communicate()[1]) for p in ps]
        for code, err in results:
            assert code == 0, err
        check_run(out)
        assert os.listdir(tmp_path) == ["o"]
    s = tmp_path / "s"
    refused = 0
    for _ in range(N_SWEEP_PAIRS):
        if s.exists():
            shutil.rmtree(s)
        ps = [subprocess.Popen(sweep_args(s), cwd=tmp_path, stderr=subprocess.PIPE, text=True) for _ in range(2)]
        results = [(p.wait(timeout=300), p.communicate()[1]) for p in ps]
        assert any(code == 0 for code, _ in results), results
        for code, err in results:
            assert not flotilla_traceback(err), err
            if code != 0:
                assert code == 2 and "another flotilla sweep" in err and len(err.strip().splitlines()) == 1, err
                refused += 1
        assert check_sweep(s) == 4
    print(f"run pairs: {N_RUN_PAIRS}, sweep pairs: {N_SWEEP_PAIRS} ({refused} refused)")


def test_interrupted_agents_runs_leave_a_complete_folder_or_none(tmp_path: Path) -> None:
    """``flotilla agents``: the launcher sent SIGINT or SIGKILL at a random moment."""
    try:
        _agents_trials(tmp_path)
    finally:
        kill_naming(str(tmp_path))  # whatever a failed trial left


def _agents_trials(tmp_path: Path) -> None:
    out = tmp_path / "o"
    moments = Moments(17, min(timed(agents_args(out), tmp_path) for _ in range(2)))
    check_run(out)
    assert (out / "runtime" / "logs" / "plant.log").is_file()
    outcomes: dict[str, int] = {}
    for trial in range(N_AGENTS_TRIALS):
        sig = signal.SIGINT if trial % 2 == 0 else signal.SIGKILL
        if trial == N_AGENTS_TRIALS // 2:
            shutil.rmtree(out)
        before = (out / fsio.MARKER).stat().st_ino if out.exists() else None
        code, err, pid = interrupt(agents_args(out), sig, moments.draw(), tmp_path, moments)
        assert not flotilla_traceback(err), err
        # a killed launcher's plant and agents end by themselves (the plant hears its pipe close)
        deadline = time.monotonic() + 60
        while not no_process_mentions(str(tmp_path)) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert no_process_mentions(str(tmp_path)), "no process of the run outlives it"
        # (a launcher killed mid-run: its plant and agents remove the keys and the results nobody
        # can publish, test_a_killed_launcher_leaves_no_keys_behind; a random moment may also fall
        # after they ended, before the launcher cleaned up)
        assert visible(tmp_path) in ([], ["o"]), visible(tmp_path)
        state = "absent"
        if out.exists():
            check_run(out)
            assert sorted(os.listdir(out / "runtime")) == ["logs"]  # no spec, no keys published
            if (out / fsio.MARKER).stat().st_ino == before:
                state = "earlier folder kept"
            elif "stopped_at" in json.loads((out / "metrics.json").read_text()):
                state = "new, stopped early"
            else:
                state = "new, complete"
        key = f"{signal.Signals(sig).name} exit {code}: {state}"
        outcomes[key] = outcomes.get(key, 0) + 1
        if sig == signal.SIGINT:  # Ctrl-C removes its own temporary and live folders
            assert not [e for e in os.listdir(tmp_path) if f"-{pid}-" in e], (trial, err)
    subprocess.run(agents_args(out), check=True, cwd=tmp_path)
    check_run(out)
    assert os.listdir(tmp_path) == ["o"], "the killed runs' temporary and live folders are gone"
    assert sum(v for k, v in outcomes.items() if "exit 0" not in k) >= N_AGENTS_TRIALS // 2, outcomes
    print(f"agents trials: {N_AGENTS_TRIALS}, {outcomes}")


def test_a_killed_launcher_leaves_no_keys_behind(tmp_path: Path) -> None:
    """``kill -9`` of ``flotilla agents`` mid-run: its plant and agents see it go at once, and
    remove the run's private keys and the results nobody can publish (nobody else is left to)."""
    out = tmp_path / "o"
    args = cli("agents", BASE, "--set", "duration=600.0", "--out", str(out), "-q")
    p = subprocess.Popen(args, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not list(tmp_path.glob(f".o.flotilla-live-{p.pid}-*/ready")) and time.monotonic() < deadline:
            assert p.poll() is None, p.communicate()[1]
            time.sleep(0.1)
        (live,) = tmp_path.glob(f".o.flotilla-live-{p.pid}-*")
        assert (live / "private").is_dir()  # the keys, while the run goes
        time.sleep(1.0)  # a few updates
        p.kill()
        p.communicate(timeout=60)
        deadline = time.monotonic() + 60
        while not no_process_mentions(str(tmp_path)) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert no_process_mentions(str(tmp_path)), "no process of the run outlives it"
        assert not (live / "private").exists()
        assert not list(tmp_path.glob(f".o.flotilla-tmp-{p.pid}-*"))  # its unpublishable results removed
        assert not out.exists()  # nothing published by a killed launcher
    finally:
        kill_naming(str(tmp_path))
