"""Writing a run folder: scenario, metrics, trajectory and figures.

:func:`write_run` fills a folder; the command line wraps it in
:class:`~flotilla.fsio.OutputFolder` (:func:`run_folder`), so that a run folder is
written into a temporary sibling and renamed into place whole: it is complete or
absent, and an earlier run's files never survive beside a new run's. Every JSON and
TOML file is itself an atomic file (:func:`flotilla.fsio.atomic_write`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from flotilla.files import write_json
from flotilla.fsio import OutputFolder, atomic_write
from flotilla.scenario import Scenario
from flotilla.sim.result import Result
from flotilla.viz.figures import run_figures

__all__ = ["run_folder", "write_json", "write_run"]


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
        run_figures(result, d)
    return d
