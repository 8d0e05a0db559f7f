"""``flotilla bench --suite swap``: update time of the antipodal swap with keep-out, N = 1000.

Runs ``swap-circle`` with ``vehicles.count = 1000`` (convexified keep-out, the fleet
runner: one KD-tree per update, per-vehicle local problems) for the first seconds of the
swap, and records per update the time of the whole fleet in one process and of its
slowest vehicle (the fleet's update time when every vehicle computes its own problem), and
per local problem the time with keep-out rows (a general-inequality QP) and without (a box
QP). ``quick``: N = 100.
"""

from __future__ import annotations

import numpy as np

from flotilla import scenario
from flotilla.bench.record import Record
from flotilla.build import build
from flotilla.control.avoid_fleet import AvoidingFleet


def swap_suite(quick: bool) -> list[Record]:
    """Records of the N = 1000 (quick: 100) swap's update times."""
    n, duration = (100, 4.0) if quick else (1000, 10.0)
    sc = scenario.load("swap-circle", [f"vehicles.count={n}", f"duration={duration}", "controller.batch=always"])
    run = build(sc)
    run.simulator.run()
    fleet = run.simulator.controllers[0]
    assert isinstance(fleet, AvoidingFleet)
    ut = np.asarray(fleet.update_times[1:])  # update 0 solves nothing (the zero first plan)
    delta = sc.controller.update_period
    c, t = fleet.counts, fleet.times
    name = f"swap.N{n}"
    out = [
        Record(f"{name}.fleet_update", "median", 1e3 * float(np.median(ut[:, 0])), "ms"),
        Record(f"{name}.fleet_update", "max", 1e3 * float(ut[:, 0].max()), "ms"),
        Record(f"{name}.slowest_vehicle_update", "median", 1e3 * float(np.median(ut[:, 1])), "ms"),
        Record(f"{name}.slowest_vehicle_update", "max", 1e3 * float(ut[:, 1].max()), "ms"),
        Record(f"{name}.update_period", "delta", 1e3 * delta, "ms"),
        Record(f"{name}.constrained_solve", "mean", 1e3 * t["constrained_s"] / max(c["constrained_solves"], 1), "ms"),
        Record(f"{name}.box_solve", "mean", 1e3 * t["box_s"] / max(c["box_solves"], 1), "ms"),
        Record(f"{name}.constrained_solves", "count", float(c["constrained_solves"]), "solves"),
        Record(f"{name}.box_solves", "count", float(c["box_solves"]), "solves"),
        Record(f"{name}.rows_per_constrained_solve", "mean", c["rows"] / max(c["constrained_solves"], 1), "rows"),
    ]
    return out


__all__ = ["swap_suite"]
