"""Writing a run folder: scenario, metrics, trajectory and figures, each file atomically."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from flotilla.files import write_json
from flotilla.scenario import Scenario
from flotilla.sim.result import Result, atomic_write
from flotilla.viz.figures import run_figures


def write_run(
    directory: str | Path,
    sc: Scenario,
    result: Result,
    metrics: dict[str, Any],
    figures: bool = True,
) -> Path:
    """Write ``scenario.toml``, ``metrics.json``, ``trajectory.csv`` (+ ``updates.csv``,
    ``result.npz``, ``result.json``) and, unless ``figures=False``, the PNG figures."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    with atomic_write(d / "scenario.toml") as fh:
        fh.write(sc.to_toml())
    result.save(d)
    write_json(d / "metrics.json", metrics)
    if figures:
        run_figures(result, d)
    return d
