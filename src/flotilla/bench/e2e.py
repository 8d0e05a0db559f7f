"""The ``e2e`` bench suite: ``flotilla run scale`` end to end at 1,000 to 100,000 followers.

Each case runs in a fresh process (so that its peak memory is its own) and times the
phases of ``flotilla run``: ``build`` (scenario to simulator), ``simulate``, ``metrics``,
``write`` (run folder without figures) and ``figures``; ``wall`` is the whole process,
interpreter start and imports included, as a user sees it. ``controller`` is the median
controller wall time of one update of the whole fleet. Each phase also has its CPU time
(metric ``cpu``: this process's threads), which a loaded machine inflates less than wall time.

The child runs this file by path (:func:`runpy.run_path`), so it imports what ``flotilla
run`` imports and not the rest of :mod:`flotilla.bench` (about a second of other suites).
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from flotilla import metrics, scenario
from flotilla.build import build
from flotilla.runio import write_run
from flotilla.viz.figures import run_figures

if TYPE_CHECKING:
    from flotilla.bench.record import Record

#: (followers, simulated seconds) of the full suite; ``quick`` keeps the 4 s runs up to 10,000
CASES = ((1000, 4.0), (10000, 4.0), (100000, 4.0), (1000, 60.0), (10000, 60.0), (100000, 60.0))
QUICK_CASES = ((1000, 4.0), (10000, 4.0))
PHASES = ("build", "simulate", "metrics", "write", "figures")


def measure(
    count: int, duration: float, out: str, extra: list[str] | None = None
) -> dict[str, Any]:
    """Run the ``scale`` scenario as ``flotilla run`` does, timing each phase (in this process)."""
    times: dict[str, float] = {}
    marks = [(time.perf_counter(), time.process_time())]

    def mark() -> None:
        marks.append((time.perf_counter(), time.process_time()))

    sc = scenario.load("scale", [f"vehicles.count={count}", f"duration={duration}", *(extra or [])], allow_large=True)
    run = build(sc)
    mark()
    result = run.simulator.run()
    mark()
    m = metrics.compute(result)
    mark()
    write_run(out, sc, result, m, figures=False)
    mark()
    run_figures(result, out)
    mark()
    for k, phase in enumerate(PHASES):
        times[phase] = marks[k + 1][0] - marks[k][0]
        # CPU seconds of this process (all threads): less sensitive to a loaded machine
        times[f"{phase}_cpu"] = marks[k + 1][1] - marks[k][1]
    per_update = result.solve_times.sum(axis=1)
    times["controller"] = float(np.median(per_update))
    times["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return times


def _child() -> None:
    count, duration, out = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
    print(json.dumps(measure(count, duration, out, sys.argv[4:])))


def run_case(count: int, duration: float, extra: list[str] | None = None) -> dict[str, Any]:
    """One case in a fresh process; adds ``wall`` (the whole process, s)."""
    code = f"import runpy; runpy.run_path({__file__!r}, run_name='__main__')"
    with tempfile.TemporaryDirectory(prefix="flotilla-e2e-") as out:
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-c", code, str(count), str(duration), out, *(extra or [])],
            capture_output=True,
            text=True,
            check=True,
        )
        wall = time.perf_counter() - t0
    res: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    res["wall"] = wall
    return res


def e2e(quick: bool) -> list[Record]:
    """Wall time per phase and peak memory of ``flotilla run scale`` (see the module docstring)."""
    from tqdm import tqdm

    from flotilla.bench.record import Record

    out: list[Record] = []
    for count, duration in tqdm(QUICK_CASES if quick else CASES, desc="e2e", leave=False):
        res = run_case(count, duration)
        name = f"e2e.n{count}.t{duration:g}s"
        out.append(Record(f"{name}.wall", "total", res["wall"], "s"))
        for phase in PHASES:
            out.append(Record(f"{name}.{phase}", "total", res[phase], "s"))
            out.append(Record(f"{name}.{phase}", "cpu", res[f"{phase}_cpu"], "s"))
        out.append(Record(f"{name}.controller", "median", res["controller"], "s"))
        out.append(Record(f"{name}.peak_rss", "max", res["peak_rss_mb"], "MB"))
    return out


__all__ = ["CASES", "e2e", "measure", "run_case"]

if __name__ == "__main__":
    _child()
