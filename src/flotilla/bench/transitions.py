"""``flotilla bench transitions``: the fleet update of the transitions study at N = 1,000, against δ.

Runs the two geometries of ``flotilla reproduce transitions`` at N = 1,000 with the study's
defaults (:data:`STUDY_SETS`: the straight route, a 0.05 m jitter, ``model.v_max = 1``,
corridors with the priority rule, ``controller.batch = "always"``, ``sim.keep_plans = "none"``;
``tests/test_bench_transitions.py`` checks them against :mod:`flotilla.reproduce.transitions`),
seed 0, each simulated from the start to the end of its window (:data:`WINDOWS`):

- ``random``: starts and goals uniform in a disc of radius √N m; the window 0.2–40 s holds the
  crowded middle (the paths cross the disc's centre at 10–35 s: the neighbours per vehicle and
  the active rows peak there) and the first arrivals;
- ``swap``: the straight antipodal swap on the ring of radius 1/(2 sin(π/N)) (159 m); the ring
  reaches the keep-out spacing at about 60–70 s and jams, so the window is 40–90 s (the run
  before it is simulated too, not recorded).

Records per case, over the window's updates (the number to hold within δ is the whole
fleet's update in this process): wall time and CPU time of this process (a loaded machine
inflates the wall time, not the CPU time), median, p95 and max, the share of updates within δ,
the machine's load average while it ran (``os.getloadavg``, 1 min); the array path and its
solves per update; rows per local problem with rows; the batch's counters (problems solved by
constraint generation, not converged). ``quick``: N = 30, windows 0.2–4 s (seconds, for the
doc-block tests).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from flotilla import scenario
from flotilla.bench.record import Record
from flotilla.bench.swap import run_window

#: the overrides of the transitions study's default method at N = 1,000 (its COMMON_SETS, the
#: method "corridor, priority" and LARGE_SETS; the bench may not import the study, a test
#: compares them)
STUDY_SETS: tuple[str, ...] = (
    "vehicles.route=straight",
    "vehicles.jitter=0.05",
    "controller.avoidance.priority_share=0.0",
    "model.v_max=1",
    "controller.avoidance.mode=corridor",
    "controller.avoidance.deadlock=priority",
    "controller.batch=always",
    "sim.keep_plans=none",
)
#: the recorded window of each case, s: (first update, end of the run)
WINDOWS: dict[str, tuple[float, float]] = {"random": (0.2, 40.0), "swap": (40.0, 90.0)}
#: quick: fleet size and window
QUICK_N = 30
QUICK_WINDOW = (0.2, 4.0)


def study_sets(case: str, n: int, seed: int) -> list[str]:
    """The ``swap-circle`` overrides of one geometry of the study (without the duration)."""
    sets = [*STUDY_SETS, f"vehicles.count={n}", f"seed={seed}"]
    if case == "random":
        sets += ["vehicles.transitions=random", "vehicles.shape=disc"]
    elif case != "swap":
        raise ValueError(f"unknown case {case!r} (choose from random, swap)")
    return sets


def _stats(name: str, what: str, values: np.ndarray, delta: float) -> list[Record]:
    ms = 1e3 * values
    return [
        Record(f"{name}.{what}", "median", float(np.median(ms)), "ms"),
        Record(f"{name}.{what}", "p95", float(np.percentile(ms, 95)), "ms"),
        Record(f"{name}.{what}", "max", float(ms.max()), "ms"),
        Record(f"{name}.{what}_within_delta", "share", float(np.mean(values <= delta)), "updates"),
    ]


def run_case(case: str, n: int, window: tuple[float, float], seed: int = 0, extra: Sequence[str] = ()) -> list[Record]:
    """Records of the updates at ``window[0] <= t < window[1]`` of one geometry simulated to ``window[1]``."""
    start, end = window
    sets = [*study_sets(case, n, seed), f"duration={end:g}", *extra]
    w = run_window(scenario.load("swap-circle", sets, allow_large=n >= 1000), start)
    delta, k0, load, ut, cpu, c, t, b, result = (
        w.delta, w.k0, w.load, w.update_times, w.update_cpu, w.counts, w.times, w.solver, w.result
    )
    name = f"transitions.{case}.N{n}"
    updates = max(len(ut), 1)
    fallbacks = int(np.asarray(result.fallbacks)[k0:].sum())
    return [
        Record(f"{name}.window_start", "t", float(k0 * delta), "s"),
        Record(f"{name}.window_end", "t", float(end), "s"),
        Record(f"{name}.updates", "count", float(len(ut)), "updates"),
        Record(f"{name}.update_period", "delta", 1e3 * delta, "ms"),
        *_stats(name, "fleet_update_cpu", cpu, delta),
        *_stats(name, "fleet_update", ut[:, 0], delta),
        Record(f"{name}.machine_load", "loadavg_1min", load, "processes"),
        Record(f"{name}.array_path", "mean", 1e3 * t["arrays_s"] / updates, "ms"),
        Record(f"{name}.batch_solve", "mean", 1e3 * t["batch_s"] / updates, "ms"),
        Record(f"{name}.constrained_solves", "per_update", c["constrained_solves"] / updates, "solves"),
        Record(f"{name}.rows_per_constrained_solve", "mean", c["rows"] / max(c["constrained_solves"], 1), "rows"),
        Record(f"{name}.batch_unconverged", "count", float(b["unconverged"]), "solves"),
        Record(f"{name}.fallbacks", "count", float(fallbacks), "solves"),
    ]


def transitions_suite(quick: bool) -> list[Record]:
    """Records of the random transition and the straight swap, N = 1,000 (quick: 30), in their windows."""
    if quick:
        return [*run_case("random", QUICK_N, QUICK_WINDOW), *run_case("swap", QUICK_N, QUICK_WINDOW)]
    return [*run_case("random", 1000, WINDOWS["random"]), *run_case("swap", 1000, WINDOWS["swap"])]


__all__ = ["STUDY_SETS", "WINDOWS", "run_case", "study_sets", "transitions_suite"]
