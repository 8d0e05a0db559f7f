"""What the reproductions share: the runner (jobs, progress, run folders, summary, report) and tables.

Every reproduction's ``reproduce(out, ...)`` is wrapped in :func:`reproduction`, so that
called from Python or by ``flotilla reproduce`` it writes its folder the same way:
into a temporary sibling of ``out``, renamed into place whole at the end
(:class:`flotilla.fsio.OutputFolder`, kind ``"reproduction"``): complete or absent.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Concatenate, ParamSpec

import numpy as np
from tqdm import tqdm

from flotilla import metrics, scenario, warn
from flotilla.bench import Record
from flotilla.build import Run, build
from flotilla.files import write_json
from flotilla.fsio import OutputFolder
from flotilla.markdown import md_table
from flotilla.runio import write_run
from flotilla.scenario import Scenario
from flotilla.sim.result import Result, atomic_write


def aggregate(runs: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """Mean and standard deviation of every numeric top-level metric over runs."""
    runs = list(runs)
    out: dict[str, Any] = {}
    if not runs:
        return out
    for key, value in runs[0].items():
        if isinstance(value, int | float) and not isinstance(value, bool):
            vals = np.array([r[key] for r in runs if r.get(key) is not None], float)
            if vals.size:
                out[key] = {
                    "mean": float(vals.mean()),
                    "std": float(vals.std(ddof=1)) if vals.size > 1 else 0.0,
                }
    return out


P = ParamSpec("P")


def reproduction(
    fn: Callable[Concatenate[Path, P], str | Path],
) -> Callable[Concatenate[str | Path, P], Path]:
    """Make a reproduction's ``reproduce(out, ...)`` write ``out`` atomically.

    The wrapped function writes into a temporary sibling of ``out``; when it returns,
    the sibling becomes ``out`` whole (an earlier reproduction folder is replaced; a
    folder that is not a flotilla one is refused in one line, before any work); when
    it raises (Ctrl-C included), ``out`` is left as it was. Returns the report's path
    under ``out``.
    """

    @functools.wraps(fn)
    def wrapper(out: str | Path, /, *args: P.args, **kwargs: P.kwargs) -> Path:
        target = Path(out)
        with OutputFolder(target, kind="reproduction") as tmp:
            report = Path(fn(tmp, *args, **kwargs))
        return target / report.relative_to(tmp)

    return wrapper


# -- the one runner of the reproductions ----------------------------------------------------------
@dataclass(frozen=True)
class Job:
    """One simulation of a reproduction.

    Parameters
    ----------
    label : str
        Unique within the reproduction (the key of its :class:`Outcome`).
    scenario : str
        Built-in name or file.
    overrides : tuple of str
        ``key=value`` items.
    seed : int, optional
        Replaces the scenario's seed.
    folder : str, optional
        Run folder written under ``OUT/runs/`` (none when None).
    allow_large : bool
        Skip the memory estimate's check (a study's own large runs, ``--allow-large``).
    """

    label: str
    scenario: str
    overrides: tuple[str, ...] = ()
    seed: int | None = None
    folder: str | None = None
    allow_large: bool = False


@dataclass(frozen=True)
class Outcome:
    """What a :class:`Job` gave: the scenario, the result and its metrics."""

    job: Job
    scenario: Scenario
    result: Result
    metrics: dict[str, Any]


#: ``measure(job, run, result) -> dict``: extra metrics of a run (merged into its metrics
#: before its folder is written)
Measure = Callable[[Job, Run, Result], dict[str, Any]]


def run_job(job: Job, out: Path | None = None, measure: Measure | None = None) -> Outcome:
    """Load, build, run and measure one job; write its run folder under ``out/runs``."""
    sc = scenario.load(job.scenario, list(job.overrides), job.seed, allow_large=job.allow_large)
    run = build(sc)
    r = run.simulator.run()
    m = metrics.compute(r)
    if measure is not None:
        m.update(measure(job, run, r))
        m["warnings"] = warn.check(m)  # on the measured metrics too
    if out is not None and job.folder is not None:
        write_run(out / "runs" / job.folder, sc, r, m, figures=False)
    return Outcome(job, sc, r, m)


def run_jobs(
    name: str,
    jobs: Iterable[Job],
    out: Path,
    progress: bool = True,
    measure: Measure | None = None,
) -> dict[str, Outcome]:
    """Run every job in order, with a progress bar named ``name``; outcomes by label."""
    outcomes: dict[str, Outcome] = {}
    bar = tqdm(list(jobs), desc=name, unit="run", disable=not progress)
    for job in bar:
        bar.set_postfix_str(job.label)
        if job.label in outcomes:
            raise ValueError(f"two jobs labelled {job.label!r}")
        outcomes[job.label] = run_job(job, out, measure)
    return outcomes


def finish(out: Path, summary: dict[str, Any], report: str) -> Path:
    """Write ``summary.json`` and ``report.md`` (each atomically); the report's path."""
    write_json(out / "summary.json", summary)
    path = out / "report.md"
    with atomic_write(path) as fh:
        fh.write(report)
    return path


def warning_summary(out: str | Path) -> list[str]:
    """One line per warning over the run folders of a reproduction (``OUT/runs/*/metrics.json``).

    :func:`flotilla.warn.summarise` of the ``warnings`` every run folder's metrics hold;
    ``flotilla reproduce`` prints them. A reproduction runs bad configurations on purpose
    (the paper's unstable scheme, a swap without keep-out): its warnings say which runs
    a reader should not take for working ones.
    """
    import json

    runs: dict[str, list[str]] = {}
    for p in sorted(Path(out).glob("runs/**/metrics.json")):
        try:
            ws = json.loads(p.read_text(encoding="utf-8")).get("warnings") or []
        except (OSError, ValueError, AttributeError):
            continue
        runs[str(p.parent.relative_to(Path(out) / "runs"))] = [str(w.get("name", "")) for w in ws]
    return warn.summarise(runs)


def records_json(records: Iterable[Record]) -> list[dict[str, Any]]:
    """Benchmark records as JSON-ready dicts (for a summary)."""
    return [{"name": b.name, "metric": b.metric, "value": b.value, "unit": b.unit} for b in records]


__all__ = [
    "Job",
    "Measure",
    "Outcome",
    "aggregate",
    "finish",
    "md_table",
    "records_json",
    "reproduction",
    "run_job",
    "run_jobs",
    "warning_summary",
]
