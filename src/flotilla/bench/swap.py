"""``flotilla bench --suite swap``: update time of the antipodal swap with keep-out, N = 1000.

Runs ``swap-circle`` with ``vehicles.count = 1000`` (convexified keep-out, the fleet runner:
one KD-tree per update) for the first seconds of the swap, twice:

- ``batched`` (the default): the fleet builds every vehicle's rows at once
  (:mod:`flotilla.control.avoid_rows`) and solves all local problems with rows in one batch
  (:mod:`flotilla.control.avoid_batch`);
- ``one_by_one`` (``controller.avoidance.batch_solve = false``): per-vehicle rows and one DAQP
  solve per vehicle (shorter: it is ~10× slower).

Records per update the time of the whole fleet in one process (the number to hold within δ;
wall time, and the process's CPU time, which a loaded machine does not inflate)
and of its slowest vehicle's own part, per local problem the time with keep-out rows and
without, and the batch's counters (problems solved in the batch, handed to DAQP because the
batch did not converge, active-set iterations). ``quick``: N = 100.
"""

from __future__ import annotations

import numpy as np

from flotilla import scenario
from flotilla.bench.record import Record
from flotilla.build import build
from flotilla.control.avoid_fleet import AvoidingFleet


def _run(n: int, duration: float, batched: bool) -> list[Record]:
    sets = [f"vehicles.count={n}", f"duration={duration}", "controller.batch=always"]
    if not batched:
        sets.append("controller.avoidance.batch_solve=false")
    sc = scenario.load("swap-circle", sets)
    run = build(sc)
    run.simulator.run()
    fleet = run.simulator.controllers[0]
    assert isinstance(fleet, AvoidingFleet)
    ut = np.asarray(fleet.update_times[1:])  # update 0 solves nothing (the zero first plan)
    delta = sc.controller.update_period
    c, t = fleet.counts, fleet.times
    name = f"swap.N{n}.{'batched' if batched else 'one_by_one'}"
    out = [
        Record(f"{name}.fleet_update", "median", 1e3 * float(np.median(ut[:, 0])), "ms"),
        Record(f"{name}.fleet_update", "max", 1e3 * float(ut[:, 0].max()), "ms"),
        Record(f"{name}.fleet_update_within_delta", "share", float(np.mean(ut[:, 0] <= delta)), "updates"),
        Record(f"{name}.fleet_update_cpu", "median", 1e3 * float(np.median(fleet.update_cpu[1:])), "ms"),
        Record(f"{name}.slowest_vehicle_update", "median", 1e3 * float(np.median(ut[:, 1])), "ms"),
        Record(f"{name}.update_period", "delta", 1e3 * delta, "ms"),
        Record(f"{name}.constrained_solve", "mean", 1e3 * t["constrained_s"] / max(c["constrained_solves"], 1), "ms"),
        Record(f"{name}.box_solve", "mean", 1e3 * t["box_s"] / max(c["box_solves"], 1), "ms"),
        Record(f"{name}.constrained_solves", "count", float(c["constrained_solves"]), "solves"),
        Record(f"{name}.box_solves", "count", float(c["box_solves"]), "solves"),
        Record(f"{name}.rows_per_constrained_solve", "mean", c["rows"] / max(c["constrained_solves"], 1), "rows"),
    ]
    if batched:
        b = fleet.solver.counts
        updates = max(len(ut), 1)
        out += [
            Record(f"{name}.batch_solve", "mean", 1e3 * t["batch_s"] / updates, "ms"),
            Record(f"{name}.batch_unconverged", "share", b["unconverged"] / max(b["batched"] + b["unconverged"], 1), "solves"),
            Record(f"{name}.batch_iterations", "mean", b["iterations"] / updates, "iterations"),
        ]
    return out


def swap_suite(quick: bool) -> list[Record]:
    """Records of the N = 1000 (quick: 100) swap's update times, batched and one by one."""
    n, duration, short = (100, 4.0, 2.0) if quick else (1000, 10.0, 3.0)
    return _run(n, duration, True) + _run(n, short, False)


__all__ = ["swap_suite"]
