"""The ``drhc`` suite: local solve times of DRHC on Wang et al.'s Simulation 1."""

from __future__ import annotations

import gc

import numpy as np

from flotilla import scenario
from flotilla.bench.record import Record
from flotilla.build import simulate

#: the speed bound of the ``v_max`` records: Simulation 1's leader goes 3 m/s after 3 s, so it binds
V_MAX = 2.0


def drhc(quick: bool) -> list[Record]:
    """Local solve times of DRHC on Wang et al.'s Simulation 1 (150 local solves per run), and
    the same with the speed bound ``model.v_max`` = :data:`V_MAX` (``drhc.<case>.v_max.*``)."""
    reps = 3 if quick else 20
    out: list[Record] = []
    for case, limited in (("relative", False), ("absolute", False), ("relative", True), ("absolute", True)):
        sc = scenario.load(f"wang2011-sim1-{case}", [f"model.v_max={V_MAX}"] if limited else None)
        tag = f"{case}.v_max" if limited else case
        simulate(sc)  # warm-up: imports, caches
        times: list[np.ndarray] = []
        totals: list[float] = []
        gc.disable()
        try:
            for _ in range(reps):
                r = simulate(sc)
                times.append(r.solve_times.ravel())
                totals.append(float(r.solve_times.sum()))
        finally:
            gc.enable()
        t = np.concatenate(times) * 1e6
        out.append(Record(f"drhc.{tag}.local_solve", "median", float(np.median(t)), "us"))
        out.append(Record(f"drhc.{tag}.local_solve", "p95", float(np.percentile(t, 95)), "us"))
        out.append(
            Record(
                f"drhc.sim1.{tag}.controller_total", "total", 1e3 * float(np.median(totals)), "ms"
            )
        )
    return out
