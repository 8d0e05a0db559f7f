"""Writing a run folder: scenario, metrics, trajectory and figures, each file atomically."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from flotilla.scenario import Scenario
from flotilla.sim.result import Result, atomic_write


def write_json(path: str | Path, data: Any) -> None:
    """Write JSON atomically (NaN written as null)."""
    with atomic_write(path) as fh:
        json.dump(_clean(data), fh, indent=2, allow_nan=False)
        fh.write("\n")


def _clean(o: Any) -> Any:
    if isinstance(o, float) and o != o:  # NaN
        return None
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_clean(v) for v in o]
    return o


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
        from flotilla.viz.figures import run_figures

        run_figures(result, d)
    return d
