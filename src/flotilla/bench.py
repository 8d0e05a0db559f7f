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


#: suite name -> function(quick) -> records
SUITES: dict[str, Callable[[bool], list[Record]]] = {
    "drhc": _drhc,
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


def read_json(path: str | Path) -> list[Record]:
    """Read records written by :func:`write_json`."""
    return [Record(**d) for d in json.loads(Path(path).read_text())]
