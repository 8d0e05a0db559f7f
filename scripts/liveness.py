"""Measure the liveness of ``flotilla agents`` (issue 25, item 4): no timing asserts live in the tests.

Three measurements, each over ``--trials`` trials (default 20):

- ``stall``: one long realtime run; agent 3 is stopped with SIGSTOP, then continued, again and
  again. Latency = the plant's ``agent 3 stalled`` log line (wall clock) minus the SIGSTOP's.
  Pass: within 2 δ.
- ``launcher``: ``kill -9`` of ``flotilla agents`` mid-run; time until neither the plant nor any
  agent is left (polled every 5 ms). Pass: within 0.5 s.
- ``plant``: ``kill -9`` of the plant mid-run; time until no agent is left. Pass: within 0.5 s.

Usage::

    nice -n 10 python scripts/liveness.py [--trials 20] [--only stall launcher plant]
"""

from __future__ import annotations

import argparse
import glob
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BASE = "wang2011-sim1-relative"
DELTA = 0.2  # its update period, s


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "flotilla", *args]


def procs(needle: str, module: str) -> list[int]:
    """Pids of the processes running ``module`` whose command line mentions ``needle``."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            cmd = Path(f"/proc/{d}/cmdline").read_bytes().split(b"\0")
            state = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        text = [c.decode(errors="replace") for c in cmd]
        if state != "Z" and module in text and any(needle in c for c in text):
            out.append(int(d))
    return out


def start(folder: Path, *extra: str) -> tuple[subprocess.Popen[bytes], Path]:
    out = folder / "o"
    p = subprocess.Popen(
        cli("agents", BASE, "--out", str(out), "-q", "--no-figures", "--realtime", *extra),
        cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    deadline = time.monotonic() + 180
    while not glob.glob(str(folder / ".o.flotilla-live-*/ready")):
        if p.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError("the run did not start")
        time.sleep(0.05)
    time.sleep(0.6)  # a few updates under way
    return p, out


def gone_after(pids: list[int], since: float, limit: float = 30.0) -> float:
    """Seconds from ``since`` (perf_counter) until none of ``pids`` is alive (or a zombie)."""
    while True:
        alive = []
        for pid in pids:
            try:
                state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if state != "Z":
                alive.append(pid)
        now = time.perf_counter()
        if not alive or now - since > limit:
            return now - since
        time.sleep(0.005)


def stall(trials: int, root: Path) -> list[float]:
    folder = root / "stall"
    folder.mkdir()
    p, out = start(folder, "--set", f"duration={3.0 + 1.6 * trials + 10:.1f}")
    (pid,) = [q for q in procs(str(folder), "flotilla.runtime.agent") if Path(f"/proc/{q}/cmdline").read_bytes().split(b"\0")[-3] == b"3"]
    stops = []
    for _ in range(trials):
        stops.append(time.time())
        os.kill(pid, signal.SIGSTOP)
        time.sleep(0.8)
        os.kill(pid, signal.SIGCONT)
        time.sleep(0.8)
    p.wait(timeout=600)
    log = (out / "runtime" / "logs" / "plant.log").read_text()
    named = [float(t) for t in re.findall(r"plant: (\d+\.\d+) agent 3 stalled", log)]
    lat = []
    for s in stops:  # the first stall line after each stop
        after = [t for t in named if t >= s]
        lat.append(min(after) - s if after else float("inf"))
    return lat


def kill_launcher(trials: int, root: Path) -> list[float]:
    out = []
    for k in range(trials):
        folder = root / f"launcher{k}"
        folder.mkdir()
        p, _ = start(folder, "--set", "duration=60.0")
        children = procs(str(folder), "flotilla.runtime.plant") + procs(str(folder), "flotilla.runtime.agent")
        t = time.perf_counter()
        p.kill()
        out.append(gone_after(children, t))
        p.wait()
        left = procs(str(folder), "flotilla.runtime.plant") + procs(str(folder), "flotilla.runtime.agent")
        for pid in left:
            os.kill(pid, signal.SIGKILL)
    return out


def kill_plant(trials: int, root: Path) -> list[float]:
    out = []
    for k in range(trials):
        folder = root / f"plant{k}"
        folder.mkdir()
        p, _ = start(folder, "--set", "duration=60.0")
        (plant,) = procs(str(folder), "flotilla.runtime.plant")
        agents = procs(str(folder), "flotilla.runtime.agent")
        t = time.perf_counter()
        os.kill(plant, signal.SIGKILL)
        out.append(gone_after(agents, t))
        p.wait(timeout=120)
    return out


def report(name: str, values: list[float], bound: float) -> None:
    ok = sum(v <= bound for v in values)
    print(
        f"{name}: {ok}/{len(values)} within {bound:g} s; median {statistics.median(values):.3f} s, "
        f"max {max(values):.3f} s, min {min(values):.3f} s"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--only", nargs="*", default=["stall", "launcher", "plant"])
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="flotilla-liveness-"))
    try:
        if "stall" in args.only:
            report(f"SIGSTOP -> named stalled (δ = {DELTA} s)", stall(args.trials, root), 2 * DELTA)
        if "launcher" in args.only:
            report("kill -9 launcher -> plant and agents gone", kill_launcher(args.trials, root), 0.5)
        if "plant" in args.only:
            report("kill -9 plant -> agents gone", kill_plant(args.trials, root), 0.5)
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
