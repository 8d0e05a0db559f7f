"""Writing a run folder: scenario, metrics, trajectory and figures.

:func:`write_run` fills a folder; the command line wraps it in
:class:`~flotilla.fsio.OutputFolder` (:func:`run_folder`), so that a run folder is
written into a temporary sibling and renamed into place whole: it is complete or
absent, and an earlier run's files never survive beside a new run's. Every JSON and
TOML file is itself an atomic file (:func:`flotilla.fsio.atomic_write`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from flotilla.fsio import OutputFolder, atomic_write

if TYPE_CHECKING:
    from flotilla.scenario import Scenario
    from flotilla.sim.result import Result


def write_json(path: str | Path, data: Any) -> None:
    """Write JSON atomically (NaN and ±inf written as null)."""
    with atomic_write(path) as fh:
        json.dump(_clean(data), fh, indent=2, allow_nan=False)
        fh.write("\n")


def _clean(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):  # NaN, ±inf: JSON has neither
        return None
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_clean(v) for v in o]
    if hasattr(o, "item") and hasattr(o, "dtype") and getattr(o, "ndim", 1) == 0:  # numpy scalar
        return _clean(o.item())
    return o


def run_folder(out: str | Path, kind: str = "run") -> OutputFolder:
    """``with run_folder(out) as tmp:`` write a run into ``tmp``; it becomes ``out`` whole on success."""
    return OutputFolder(out, kind=kind)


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
