"""Ctrl-C at random moments of ``flotilla run`` and ``flotilla agents``, counting each outcome (issue 25, item 5).

Each trial starts the command, sends SIGINT at a moment drawn uniformly over its measured length
(seeded) and records: the exit status; the output folder afterwards (absent, the earlier one kept,
a new complete one; checked whole); a temporary or live folder of that process left beside it; a
flotilla traceback on stderr; and, for a status 0 after the signal was sent, how long the process
ran on (over 0.5 s: a lost Ctrl-C, the command ignored it). The test suite's tests/test_interrupt.py
runs fewer trials; this is the long count.

Usage::

    nice -n 10 python scripts/interrupts.py [--runs 100] [--agents 20] [--seed 25]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

BASE = "wang2011-sim1-relative"
RUN_FILES = ("scenario.toml", "metrics.json", "trajectory.csv", "updates.csv", "result.npz", "result.json")


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "flotilla", *args]


def complete(d: Path) -> bool:
    if not (d / ".flotilla").is_file() or any(not (d / f).is_file() for f in RUN_FILES):
        return False
    try:
        json.loads((d / "metrics.json").read_text())
    except ValueError:
        return False
    return not [e for e in os.listdir(d) if e.endswith(".tmp")]


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def trial(args: list[str], out: Path, delay: float, cwd: Path) -> tuple[str, float]:
    before = (out / ".flotilla").stat().st_ino if out.exists() else None
    p = subprocess.Popen(args, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         preexec_fn=_default_sigint)  # fmt: skip
    sent = None
    try:
        p.wait(timeout=delay)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGINT)
        sent = time.perf_counter()
    _, err = p.communicate(timeout=300)
    after = time.perf_counter() - sent if sent is not None else 0.0
    tb = "Traceback" in err and "_get_module_lock" not in err
    left = [e for e in os.listdir(cwd) if f"-{p.pid}-" in e]
    if out.exists() and not complete(out):
        state = "INCOMPLETE folder"
    elif not out.exists():
        state = "absent"
    elif (out / ".flotilla").stat().st_ino == before:
        state = "earlier kept"
    else:
        state = "new complete"
    code = p.returncode
    if sent is None:
        what = f"finished before the signal, exit {code}"
    elif code == 0 and after > 0.5:
        what = f"LOST (exit 0, ran {after:.2f} s on)"
    else:
        what = f"exit {code}"
    key = f"{what}, {state}" + (", TEMP LEFT" if left else "") + (", TRACEBACK" if tb else "")
    for e in left:
        shutil.rmtree(cwd / e, ignore_errors=True)
    if tb or "LOST" in key or code not in (0, 130, -signal.SIGINT):
        print(f"--- {key} (signal at {delay:.3f} s):\n{err[-3000:]}", flush=True)
    return key, after


def count(name: str, args_of: callable, n: int, seed: int, root: Path) -> None:  # type: ignore[valid-type]
    folder = root / name
    folder.mkdir()
    out = folder / "o"
    t0 = time.perf_counter()
    subprocess.run(args_of(out), check=True, cwd=folder)
    t1 = time.perf_counter()
    subprocess.run(args_of(out), check=True, cwd=folder)
    full = min(t1 - t0, time.perf_counter() - t1)
    rng = np.random.default_rng(seed)
    outcomes: Counter[str] = Counter()
    latencies = []
    for k in range(n):
        if k == n // 2 and out.exists():
            shutil.rmtree(out)  # the second half without an earlier folder
        key, after = trial(args_of(out), out, float(rng.uniform(0.05, full)), folder)
        outcomes[key] += 1
        latencies.append(after)
    print(f"{name}: {n} SIGINTs at moments uniform in [0.05, {full:.2f}] s (the command's length)")
    for key, v in sorted(outcomes.items(), key=lambda kv: -kv[1]):
        print(f"  {v:4d}  {key}")
    lat = np.asarray([x for x in latencies if x > 0])
    if lat.size:
        print(f"  signal to exit: median {np.median(lat):.3f} s, max {lat.max():.3f} s")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--agents", type=int, default=20)
    ap.add_argument("--seed", type=int, default=25)
    a = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="flotilla-interrupts-"))
    try:
        if a.runs:
            count("flotilla run", lambda o: cli("run", BASE, "--set", "duration=4.0", "--out", str(o), "-q"), a.runs, a.seed, root)
        if a.agents:
            count("flotilla agents", lambda o: cli("agents", BASE, "--set", "duration=2.0", "--out", str(o), "-q"), a.agents, a.seed + 1, root)
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
