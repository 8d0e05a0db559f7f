"""``flotilla bench --suite swap``: update time of the antipodal swap with keep-out, N = 1000.

Runs ``swap-circle`` with ``vehicles.count = 1000`` (convexified keep-out, the fleet runner:
one KD-tree per update) in two windows and two ways:

- ``batched`` (the default): the fleet plans its leaders with arrays
  (:mod:`flotilla.control.drhc.leaders`: every vehicle's parameters, rows, messages and
  diagnostics at once) and solves all local problems with rows in one batch
  (:mod:`flotilla.control.keepout.batch`);
- ``one_by_one`` (``controller.avoidance.batch_solve = false``): each vehicle's own plan,
  per-vehicle rows and one DAQP solve per vehicle (opening window only: it is ~10× slower).

Windows (the records ``window_start`` / ``window_end`` say which): ``open`` the first 10 s
(the ring starts 1 m apart: most rows inactive); ``mid`` 10 s around half the references'
travel time (:func:`mid_route`: the rotary route's ring at its smallest, the straight route's
vehicles at the centre), where the rows bind and the neighbours per vehicle are most. The
mid window needs the swap before it simulated (N = 1000, rotary: ~215 s, ~2–3 min of CPU).
``quick``: N = 100, windows 0–4 s and 4 s around its mid route.

Records per window the time of the whole fleet's update in this process (the number to hold
within δ): wall time, and the process's CPU time (a loaded machine inflates wall time, not
CPU time), their medians, maxima and the share of updates within δ, and the machine's load
average while it ran (``os.getloadavg``, 1 min); per local problem the time with keep-out
rows and without; the batch's counters (problems solved in the batch, handed to DAQP because
the batch did not converge, active-set iterations).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from flotilla import scenario
from flotilla.bench.record import Record
from flotilla.build import build
from flotilla.control.drhc.fleet import AvoidingFleet
from flotilla.scenario import Scenario
from flotilla.sim.result import Result


def _load() -> float:
    try:
        return float(os.getloadavg()[0])
    except OSError:  # pragma: no cover - platforms without load averages
        return float("nan")


@dataclass
class Window:
    """What an avoiding fleet did in the updates of a window of its run (:func:`run_window`).

    ``update_times`` are the fleet's (wall, slowest vehicle) per update, ``update_cpu`` its
    CPU per update, s; ``counts``, ``times`` and ``solver`` the fleet's counters over the
    window; ``load`` the 1-minute load average, mean of the window's start and end.
    """

    result: Result
    delta: float
    k0: int
    load: float
    update_times: np.ndarray
    update_cpu: np.ndarray
    counts: dict[str, int]
    times: dict[str, float]
    solver: dict[str, int]


def run_window(sc: Scenario, start: float) -> Window:
    """Simulate ``sc`` (one :class:`AvoidingFleet`) to its end; what the fleet did from ``start`` on."""
    run = build(sc).simulator
    fleet = run.controllers[0]
    assert isinstance(fleet, AvoidingFleet)
    delta = sc.controller.update_period
    k0 = max(int(round(start / delta)), 1)  # update 0 solves nothing (the zero first plan)
    marks: dict[str, Any] = {}

    def at(k: int) -> None:  # counters and load when the window opens
        if k == k0:
            marks.update(counts=dict(fleet.counts), times=dict(fleet.times), solver=dict(fleet.solver.counts),
                         load=_load())  # fmt: skip

    result = run.run(progress=lambda k, K: at(k))
    c0 = marks.get("counts", dict.fromkeys(fleet.counts, 0))
    t0 = marks.get("times", dict.fromkeys(fleet.times, 0.0))
    s0 = marks.get("solver", dict.fromkeys(fleet.solver.counts, 0))
    return Window(
        result, delta, k0, 0.5 * (float(marks.get("load", _load())) + _load()),
        np.asarray(fleet.update_times[k0:]), np.asarray(fleet.update_cpu[k0:]),
        {k: v - c0[k] for k, v in fleet.counts.items()},
        {k: v - t0[k] for k, v in fleet.times.items()},
        {k: v - s0[k] for k, v in fleet.solver.counts.items()},
    )  # fmt: skip


def _run(n: int, start: float, end: float, batched: bool, window: str) -> list[Record]:
    """Records of the updates at ``start <= t < end`` of a swap simulated to ``end``."""
    sets = [f"vehicles.count={n}", f"duration={end}", "controller.batch=always"]
    if not batched:
        sets.append("controller.avoidance.batch_solve=false")
    w = run_window(scenario.load("swap-circle", sets), start)
    delta, k0, load, ut, cpu, c, t, b = w.delta, w.k0, w.load, w.update_times, w.update_cpu, w.counts, w.times, w.solver
    name = f"swap.N{n}.{window}.{'batched' if batched else 'one_by_one'}"
    updates = max(len(ut), 1)
    out = [
        Record(f"{name}.window_start", "t", float(k0 * delta), "s"),
        Record(f"{name}.window_end", "t", float(end), "s"),
        Record(f"{name}.fleet_update", "median", 1e3 * float(np.median(ut[:, 0])), "ms"),
        Record(f"{name}.fleet_update", "max", 1e3 * float(ut[:, 0].max()), "ms"),
        Record(f"{name}.fleet_update_within_delta", "share", float(np.mean(ut[:, 0] <= delta)), "updates"),
        Record(f"{name}.fleet_update_cpu", "median", 1e3 * float(np.median(cpu)), "ms"),
        Record(f"{name}.fleet_update_cpu", "max", 1e3 * float(cpu.max()), "ms"),
        Record(f"{name}.fleet_update_cpu_within_delta", "share", float(np.mean(cpu <= delta)), "updates"),
        Record(f"{name}.machine_load", "loadavg_1min", load, "processes"),
        Record(f"{name}.slowest_vehicle_update", "median", 1e3 * float(np.median(ut[:, 1])), "ms"),
        Record(f"{name}.update_period", "delta", 1e3 * delta, "ms"),
        Record(f"{name}.constrained_solve", "mean", 1e3 * t["constrained_s"] / max(c["constrained_solves"], 1), "ms"),
        Record(f"{name}.box_solve", "mean", 1e3 * t["box_s"] / max(c["box_solves"], 1), "ms"),
        Record(f"{name}.constrained_solves", "count", float(c["constrained_solves"]), "solves"),
        Record(f"{name}.box_solves", "count", float(c["box_solves"]), "solves"),
        Record(f"{name}.rows_per_constrained_solve", "mean", c["rows"] / max(c["constrained_solves"], 1), "rows"),
    ]
    if batched:
        out += [
            Record(f"{name}.array_path", "mean", 1e3 * t["arrays_s"] / updates, "ms"),
            Record(f"{name}.batch_solve", "mean", 1e3 * t["batch_s"] / updates, "ms"),
            Record(f"{name}.batch_unconverged", "share", b["unconverged"] / max(b["batched"] + b["unconverged"], 1), "solves"),
            Record(f"{name}.batch_iterations", "mean", b["iterations"] / updates, "iterations"),
        ]
    return out


def mid_route(n: int) -> float:
    """Half the time the swap's references take to their goals, s (the ring at its densest)."""
    sc = scenario.load("swap-circle", [f"vehicles.count={n}", "duration=1.0"])
    end = scenario.reference_end(sc.vehicles, sc.leaders)
    assert end is not None  # every vehicle of the swap has a goal
    return 0.5 * end


def swap_suite(quick: bool) -> list[Record]:
    """Records of the N = 1000 (quick: 100) swap's update times: batched in the opening and mid-route windows, one by one in the opening."""
    n, half, first, short = (100, 2.0, 4.0, 2.0) if quick else (1000, 5.0, 10.0, 3.0)
    mid = round(mid_route(n) / 0.2) * 0.2
    return (
        _run(n, 0.0, first, True, "open")
        + _run(n, mid - half, mid + half, True, "mid")
        + _run(n, 0.0, short, False, "open")
    )


__all__ = ["swap_suite"]
