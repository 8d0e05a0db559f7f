"""Benchmarks behind ``flotilla bench``: suites of records ``{name, metric, value, unit}``.

A suite is a function ``suite(quick: bool) -> list[Record]`` registered in
:data:`SUITES`; later suites add records without changing the format.
"""

from __future__ import annotations

import gc
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Record:
    """One measured figure."""

    name: str
    metric: str
    value: float
    unit: str


def _drhc(quick: bool) -> list[Record]:
    """Local solve times of DRHC on Wang et al.'s Simulation 1 (150 local solves per run)."""
    from flotilla import scenario
    from flotilla.build import simulate

    reps = 3 if quick else 20
    out: list[Record] = []
    for case in ("relative", "absolute"):
        sc = scenario.load(f"wang2011-sim1-{case}")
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
        out.append(Record(f"drhc.{case}.local_solve", "median", float(np.median(t)), "us"))
        out.append(Record(f"drhc.{case}.local_solve", "p95", float(np.percentile(t, 95)), "us"))
        out.append(
            Record(
                f"drhc.sim1.{case}.controller_total", "total", 1e3 * float(np.median(totals)), "ms"
            )
        )
        if case == "relative":
            out.append(
                Record("drhc.sim1.controller_total", "total", 1e3 * float(np.median(totals)), "ms")
            )
    return out


def _fukushima(quick: bool) -> list[Record]:
    """MIQP solve times per backend (DAQP, SCIP, enumeration) for 2 and 4 followers."""
    from flotilla.control.fukushima import bench_miqp

    records: list[Record] = bench_miqp(quick)
    return records


def _wheeled(quick: bool) -> list[Record]:
    """FL + linear MPC and NMPC steps on Kamel & Zhang's tracking scenario."""
    from flotilla.wheeled import bench_steps

    records: list[Record] = bench_steps(quick)
    return records


def _runtime(quick: bool) -> list[Record]:
    """Message latency on loopback and time per update with 3, 30, 100 agent processes."""
    from flotilla.runtime.bench import suite

    records: list[Record] = suite(quick)
    return records


def _live(quick: bool) -> list[Record]:
    """Wall time of a 100-vehicle run without and with the live Foxglove server (``--live``)."""
    from flotilla.live import bench

    return [Record(*r) for r in bench(quick)]


#: suite name -> function(quick) -> records
def _lazy(name: str) -> Callable[[bool], list[Record]]:
    def suite(quick: bool) -> list[Record]:
        from flotilla import perf

        records: list[Record] = getattr(perf, name)(quick)
        return records

    suite.__doc__ = f"flotilla.perf.{name}"
    return suite


SUITES: dict[str, Callable[[bool], list[Record]]] = {
    "drhc": _drhc,
    "families": _lazy("families"),
    "scale": _lazy("scale"),
    "peers": _lazy("peers"),
    "centralized": _lazy("centralized"),
    "wheeled": _wheeled,
    "fukushima": _fukushima,
    "runtime": _runtime,
    "live": _live,
}


def run(
    suites: list[str] | None = None, quick: bool = False, progress: bool = True
) -> list[Record]:
    """Run the named suites (all when ``None``)."""
    from tqdm import tqdm

    names = suites or list(SUITES)
    records: list[Record] = []
    for name in tqdm(names, desc="bench", unit="suite", disable=not progress):
        records.extend(SUITES[name](quick))
    return records


def table(records: list[Record]) -> str:
    """A markdown table of records."""
    lines = ["| name | metric | value | unit |", "|---|---|---:|---|"]
    lines += [f"| {r.name} | {r.metric} | {r.value:.4g} | {r.unit} |" for r in records]
    return "\n".join(lines)


def write_json(records: list[Record], path: str | Path) -> None:
    """Write records as a JSON list (atomically)."""
    from flotilla.runio import write_json as _write

    _write(path, [asdict(r) for r in records])


def write_report(records: list[Record], directory: str | Path) -> list[Path]:
    """Write ``bench.json``, ``bench.md`` and, when there are per-update records, ``scale.png``."""
    from flotilla.sim.result import atomic_write

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    write_json(records, d / "bench.json")
    with atomic_write(d / "bench.md") as fh:
        fh.write(table(records) + "\n")
    written = [d / "bench.json", d / "bench.md"]
    if any(r.name.endswith(".update") for r in records):
        from flotilla.perf import plot_scale

        plot_scale(records, str(d / "scale.png"))
        written.append(d / "scale.png")
    return written


def read_json(path: str | Path) -> list[Record]:
    """Read records written by :func:`write_json`."""
    return [Record(**d) for d in json.loads(Path(path).read_text())]
