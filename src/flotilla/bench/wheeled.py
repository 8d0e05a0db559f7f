"""The ``wheeled`` suite: FL + linear MPC and NMPC steps on Kamel & Zhang's tracking scenario."""

from __future__ import annotations

import gc
import time
from typing import Any

import numpy as np

from flotilla import scenario
from flotilla.bench.record import Record
from flotilla.build import build


def bench_steps(quick: bool) -> list[Record]:
    """Per-update times of FL + linear MPC and of the NMPC baseline (``flotilla bench wheeled``).

    Both run ``kamel2015-tracking`` (figure-eight, Ts = 0.05 s, p = c = 5): the controller's
    own update time (measurement to applied input, diagnostics excluded), and the whole
    ``plan`` call timed from outside.

    Returns
    -------
    list of Record
        ``fblin_mpc.step``, ``fblin_mpc.step_daqp`` (the backend solves every update),
        ``fblin_mpc.plan_call``, ``fblin_mpc.terminal_set.step`` and ``nmpc.step``
        (metrics ``median``, ``p95``; unit ``us``).
    """
    def timed(name: str, overrides: list[str], reps: int) -> tuple[np.ndarray, np.ndarray]:
        inner: list[np.ndarray] = []
        outer: list[float] = []
        for _ in range(reps + 1):  # the first run warms up
            run = build(scenario.load(name, overrides))
            ctrl = run.simulator.controllers[0]
            plan = ctrl.plan
            calls: list[float] = []

            def wrapped(
                t: float, obs: Any, inbox: Any, plan: Any = plan, calls: Any = calls
            ) -> Any:
                t0 = time.perf_counter()
                out = plan(t, obs, inbox)
                calls.append(time.perf_counter() - t0)
                return out

            ctrl.plan = wrapped  # type: ignore[method-assign,assignment]
            gc.disable()
            try:
                r = run.simulator.run()
            finally:
                gc.enable()
            inner.append(r.solve_times.ravel())
            outer.extend(calls)
        return 1e6 * np.concatenate(inner[1:]), 1e6 * np.asarray(outer[len(outer) // (reps + 1) :])

    out: list[Record] = []
    short = ["duration=5.0"] if quick else []
    reps = 1 if quick else 5
    fl, call = timed("kamel2015-tracking", short, reps)
    dq, _ = timed("kamel2015-tracking", [*short, "controller.fblin.interior_shortcut=false"], reps)
    ts, _ = timed(
        "kamel2015-tracking",
        [*short, "controller.fblin.discretization=zoh", "controller.fblin.terminal=set"],
        1,
    )
    nm, _ = timed("kamel2015-tracking-nmpc", short, 1 if quick else 2)
    for name, t in (
        ("fblin_mpc.step", fl),
        ("fblin_mpc.step_daqp", dq),
        ("fblin_mpc.plan_call", call),
        ("fblin_mpc.terminal_set.step", ts),
        ("nmpc.step", nm),
    ):
        out.append(Record(name, "median", float(np.median(t)), "us"))
        out.append(Record(name, "p95", float(np.percentile(t, 95)), "us"))
    return out
