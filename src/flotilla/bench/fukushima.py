"""The ``fukushima`` suite: MIQP solve time per backend for 2 and 4 followers."""

from __future__ import annotations

import dataclasses
import gc
import time

import numpy as np

from flotilla import scenario
from flotilla.bench.record import Record
from flotilla.build import build
from flotilla.control.fukushima.controller import FukushimaFollower
from flotilla.control.fukushima.miqp import LocalMIQP
from flotilla.control.fukushima.settings import FukushimaSettings
from flotilla.families.fukushima import fukushima_parts

#: (label, built-in scenario) of the benchmark: 2 and 4 followers
BENCH_CASES = (("n2", "fukushima2005-swap"), ("n4", "fukushima2005-four"))
#: local problems the (exponential) enumeration backend solves in the benchmark
ENUMERATE_INSTANCES = 40


def bench_miqp(quick: bool) -> list[Record]:
    """MIQP solve time per backend for 2 and 4 followers (``flotilla bench fukushima``).

    The local problems of the first seconds of ``fukushima2005-swap`` (2 followers) and
    ``fukushima2005-four`` (4), where the constraints act, are recorded once and solved
    again by each backend set up once (only the bounds change); the enumeration only the
    first :data:`ENUMERATE_INSTANCES`. ``median``, ``p95``, ``max``: the backend's solve
    call, wall clock; ``cpu_median``, ``cpu_p95``: this thread's CPU time of the whole
    local problem (new bounds, update, solve), which a loaded machine does not inflate;
    ``fukushima.update.<n>`` is the whole update (measurement to the plan and the
    message) inside the simulation.

    Returns
    -------
    list of Record
        ``fukushima.miqp.<backend>.<n2|n4>`` for ``daqp``, ``daqp_log`` (the two-binary
        encoding), ``scip`` and, for 2 followers, ``enumerate``; metrics ``median``,
        ``p95``, ``max``, ``cpu_median``, ``cpu_p95`` (unit ``ms``) and ``instances``.
    """
    out: list[Record] = []
    duration = 3.0 if quick else 10.0
    for label, name in BENCH_CASES:
        sc = scenario.load(name, [f"duration={duration}"])
        run = build(sc, fukushima_parts(sc, record=True))
        r = run.simulator.run()
        ctrls = [c for c in run.simulator.controllers if isinstance(c, FukushimaFollower)]
        inst = [p for c in ctrls for p in c.recorded]
        base = ctrls[0].settings
        J = len(ctrls) - 1
        planned = r.solve_times[np.isin(r.statuses, ("optimal", "inaccurate", "infeasible"))]
        cases: list[tuple[str, FukushimaSettings, int]] = [
            ("daqp", base, 5 if not quick else 2),
            ("daqp_log", dataclasses.replace(base, encoding="log"), 5 if not quick else 2),
            ("scip", dataclasses.replace(base, solver="scip"), 1),
        ]
        if J == 1:
            cases.append(("enumerate", dataclasses.replace(base, solver="enumerate"), 1))
        for backend, s, reps in cases:
            P = LocalMIQP(s, J)
            times: list[float] = []
            cpu: list[float] = []
            subset = inst[:ENUMERATE_INSTANCES] if backend == "enumerate" else inst
            gc.disable()
            try:
                for _ in range(reps):
                    for e0, zr, others in subset:
                        c0 = time.thread_time()
                        times.append(P.solve(e0, zr, others).time)
                        cpu.append(time.thread_time() - c0)
            finally:
                gc.enable()
            t, c = 1e3 * np.asarray(times), 1e3 * np.asarray(cpu)
            for metric, v in (
                ("median", np.median(t)),
                ("p95", np.percentile(t, 95)),
                ("max", t.max()),
                ("cpu_median", np.median(c)),
                ("cpu_p95", np.percentile(c, 95)),
                ("instances", float(len(subset))),
            ):
                unit = "count" if metric == "instances" else "ms"
                out.append(Record(f"fukushima.miqp.{backend}.{label}", metric, float(v), unit))
        t = 1e3 * np.asarray(planned)
        out.append(Record(f"fukushima.update.{label}", "median", float(np.median(t)), "ms"))
        out.append(Record(f"fukushima.update.{label}", "p95", float(np.percentile(t, 95)), "ms"))
    return out
