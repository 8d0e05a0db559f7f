"""Parameter sweeps: the Cartesian product of a grid times seeds, on a process pool or on Ray.

``flotilla sweep SCENARIO --grid key=v1,v2,... [--grid ...] [--seeds N]
[--executor local|ray] [--out DIR]`` runs, for every combination of the grid's
values and every seed, the scenario in process (:func:`flotilla.build.simulate`,
with the scenario's network faults) and keeps its metrics. The sweep folder holds:

- ``runs/<id>.json``: one finished run (its parameters and all its metrics), written
  atomically the moment it finishes. A run's id is a hash of the resolved scenario it
  runs (the file's content with the overrides and the seed applied, every default
  written out) and of flotilla's version, so a rerun of the same sweep skips what is
  already there, an interrupted sweep loses no finished run, and a run whose scenario
  was edited (or that an older flotilla computed) is run again. A job file that is
  empty or not a valid record is run again too;
- ``results.csv``: one row per run (in grid order), parameters then metrics as
  columns (nested metrics flattened with dots; ``warnings`` the names of the run's
  warnings, :mod:`flotilla.warn`, joined by ``;``). Wall-time metrics (solve times) vary
  from run to run and are left out of the table (they stay in ``runs/``), so a
  sweep interrupted and resumed gives the same table as one run through;
- ``results.md`` (also printed at the end): one row per grid point, the number of runs and
  mean ± sample standard deviation over its seeds of the family's headline metrics
  (``Family.headline``: formation and place error, contacts, unfinished, fallbacks, those the
  runs have) or of the metrics given by ``--show key,key``;
- ``summary.png``: the main metrics against the first grid key, mean ± standard
  deviation over seeds, one line per value of the second key.

The sweep folder is created atomically (with a ``.flotilla`` marker) and locked while a
sweep writes it: a second sweep on the same folder is refused in one line, and a folder
that is not a flotilla sweep folder is never written into (:class:`flotilla.fsio.SweepFolder`).

Executors: ``local`` is a process pool on every core, with a progress bar;
``ray`` submits each run as a Ray task, to the cluster at ``--ray-address`` (as
``ray.init(address=...)``) or to a local Ray started for the sweep.
"""

from __future__ import annotations

import csv
import ctypes
import hashlib
import itertools
import json
import os
import signal
import sys
import tomllib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from flotilla import __version__, metrics, warn
from flotilla import scenario as scenario_mod
from flotilla.build import simulate
from flotilla.errors import ScenarioError
from flotilla.fsio import SweepFolder, atomic_path, atomic_write
from flotilla.markdown import md_table
from flotilla.runio import write_json

#: Metric keys (after flattening) left out of the table: they measure wall time.
WALL_TIME_PREFIXES = ("solve_time_ms", "update_time_ms", "runtime")


@dataclass(frozen=True)
class Job:
    """One run of a sweep.

    Parameters
    ----------
    scenario : str
        Built-in name or path of the scenario.
    overrides : tuple of str
        ``key=value`` overrides of this run (the grid point).
    seed : int or None
        Replaces the scenario's seed (None: keep it).
    params : dict
        The grid point and the seed, for the table.
    resolved : str
        The resolved scenario (TOML, overrides and seed applied) that the job runs;
        empty: resolve it from ``scenario`` when run.
    """

    scenario: str
    overrides: tuple[str, ...]
    seed: int | None
    params: dict[str, Any] = field(default_factory=dict)
    resolved: str = field(default="", repr=False, compare=False)

    @property
    def id(self) -> str:
        """A stable id: a hash of the resolved scenario's content and flotilla's version."""
        content = self.resolved or json.dumps([self.scenario, sorted(self.overrides), self.seed])
        text = json.dumps([__version__, content])
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def record(self) -> dict[str, Any]:
        """The job as kept in its record (without the resolved scenario)."""
        return {k: v for k, v in asdict(self).items() if k != "resolved"}


def split_values(text: str) -> list[str]:
    """Split ``v1,v2,...`` on the commas outside brackets, braces and quotes.

    Examples
    --------
    >>> split_values("0.1,0.2")
    ['0.1', '0.2']
    >>> split_values("[1.0, 2.0],[3.0, 4.0]")
    ['[1.0, 2.0]', '[3.0, 4.0]']
    """
    out, depth, quote, cur = [], 0, "", ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
            continue
        cur += ch
    out.append(cur.strip())
    return [v for v in out if v]


def parse_grid(items: Sequence[str]) -> list[tuple[str, list[str]]]:
    """``["key=v1,v2", ...]`` → ``[(key, [v1, v2]), ...]`` (values kept as TOML text).

    Raises
    ------
    ScenarioError
        For an item without ``=`` or without values, or a key given twice.
    """
    grid: list[tuple[str, list[str]]] = []
    for item in items:
        key, sep, values = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ScenarioError("--grid", f"expected key=v1,v2,..., got {item!r}")
        vals = split_values(values)
        if not vals:
            raise ScenarioError("--grid", f"no values for {key!r}")
        if any(k == key for k, _ in grid):
            raise ScenarioError("--grid", f"{key!r} given twice")
        grid.append((key, vals))
    return grid


def jobs(
    scenario: str,
    grid: Sequence[tuple[str, list[str]]],
    seeds: int | None = None,
    base: Sequence[str] = (),
    allow_large: bool = False,
) -> list[Job]:
    """The Cartesian product of the grid times the seeds (``0 … seeds−1``; None: the scenario's).

    Every job's scenario is validated and resolved here, so a bad grid value stops the
    sweep before anything runs, and each job runs exactly the scenario its id hashes.
    """

    if seeds is not None and seeds < 1:
        raise ScenarioError("--seeds", f"must be at least 1, got {seeds}")
    out: list[Job] = []
    keys = [k for k, _ in grid]
    seed_list: list[int | None] = list(range(seeds)) if seeds is not None else [None]
    for values in itertools.product(*(v for _, v in grid)):
        overrides = (*base, *(f"{k}={v}" for k, v in zip(keys, values)))
        for s in seed_list:
            sc = scenario_mod.load(scenario, list(overrides), s, allow_large)  # validates the point
            params: dict[str, Any] = {k: scenario_mod.parse_value(v) for k, v in zip(keys, values)}
            params["seed"] = sc.seed
            out.append(Job(scenario, tuple(overrides), s, params, sc.to_toml()))
    return out


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested metrics as one level with dotted keys; only numbers, booleans, strings and None."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif v is None or isinstance(v, bool | int | float | str):
            out[key] = v
    return out


def run_job(job: Job) -> dict[str, Any]:
    """Run one job in this process: ``{"id", "job", "metrics"}`` (metrics flattened)."""
    if job.resolved:  # validated (and its size accepted) when the job was made
        sc = scenario_mod.from_dict(tomllib.loads(job.resolved), allow_large=True)
    else:
        sc = scenario_mod.load(job.scenario, list(job.overrides), job.seed)
    m = metrics.compute(simulate(sc))
    flat = flatten(m)
    flat["warnings"] = warn.names(m.get("warnings") or [])  # the table's column; the records below
    return {"id": job.id, "job": job.record(), "metrics": flat, "warnings": m.get("warnings") or []}


def _worker_init() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _die_with_parent()


def _die_with_parent() -> None:
    """Linux: SIGKILL this worker when the sweep process dies (no orphan keeps computing)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() == 1:  # the parent died before prctl
        os._exit(1)


class Store:
    """The ``runs/`` folder of a sweep: one JSON per finished run, written atomically.

    Parameters
    ----------
    out : str or Path
        The sweep folder.
    """

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        self.runs = self.out / "runs"
        self.runs.mkdir(parents=True, exist_ok=True)
        self._records: dict[str, dict[str, Any]] = {}

    def done(self) -> set[str]:
        """Ids of the runs already finished; a job file that is not a valid record is removed."""
        ids = set()
        for p in self.runs.glob("*.json"):
            if p.stem in self._records:
                ids.add(p.stem)
                continue
            rec = _read_record(p)
            if rec is None:
                p.unlink(missing_ok=True)  # empty or corrupt: the job runs again
                continue
            self._records[p.stem] = rec
            ids.add(p.stem)
        return ids

    def save(self, record: dict[str, Any]) -> None:
        """Keep a finished run."""

        write_json(self.runs / f"{record['id']}.json", record)
        self._records.pop(str(record["id"]), None)

    def load(self, job_id: str) -> dict[str, Any]:
        """A finished run's record."""
        if job_id not in self._records:
            rec = _read_record(self.runs / f"{job_id}.json")
            if rec is None:
                raise ScenarioError("--out", f"{self.runs / job_id}.json is not a valid sweep record")
            self._records[job_id] = rec
        return dict(self._records[job_id])


def _read_record(path: Path) -> dict[str, Any] | None:
    """A job file's record, or None when it is empty, not JSON, or not a record of its id."""
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    ok = (
        isinstance(rec, dict)
        and rec.get("id") == path.stem
        and isinstance(rec.get("metrics"), dict)
        and isinstance(rec.get("job"), dict)
        and isinstance(rec["job"].get("params"), dict)
    )
    return rec if ok else None


def run_sweep(
    all_jobs: Sequence[Job],
    out: str | Path,
    executor: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
    progress: bool = True,
    figure: bool = True,
    show: Sequence[str] | None = None,
) -> Path:
    """Run the jobs not yet finished in ``out``; write the tables and the figure; the table's path.

    Parameters
    ----------
    all_jobs : sequence of Job
    out : str or Path
    executor : {"local", "ray"}
    workers : int, optional
        Local pool size (default: every core).
    ray_address : str, optional
        Ray cluster address (default: a local Ray).
    progress : bool
    figure : bool
    show : sequence of str, optional
        The metrics of ``results.md`` (default: the family's headline metrics).

    Notes
    -----
    A KeyboardInterrupt stops the sweep; every run finished by then is kept (and
    the table written with them) before it propagates.
    """
    from tqdm import tqdm

    if workers is not None and workers < 1:
        raise ScenarioError("--workers", f"must be at least 1, got {workers}")
    # Ray first: a Ray that cannot start or be reached is one line, and no sweep folder is made
    ray_session = _RaySession(workers, ray_address) if executor == "ray" else None
    try:
        with SweepFolder(out):
            store = Store(out)
            done = store.done()
            todo = [j for j in all_jobs if j.id not in done]
            try:
                with tqdm(
                    total=len(all_jobs),
                    initial=len(all_jobs) - len(todo),
                    desc="sweep",
                    unit="run",
                    disable=not progress,
                ) as bar:
                    if todo and ray_session is not None:
                        _run_ray(todo, store, bar.update, ray_session)
                    elif todo:
                        _run_local(todo, store, bar.update, workers)
            finally:
                table = write_table(all_jobs, store)
            write_grid_table(all_jobs, store, show)  # (not when interrupted: the table is of a whole sweep)
            if figure:
                write_figure(all_jobs, store, Path(out) / "summary.png")
    finally:
        if ray_session is not None:
            ray_session.close()
    return table


def _run_local(todo: Sequence[Job], store: Store, tick: Callable[[int], Any], workers: int | None) -> None:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    n = workers or os.cpu_count() or 1
    if n == 1 or len(todo) == 1:
        for j in todo:
            store.save(run_job(j))
            tick(1)
        return
    pool = ProcessPoolExecutor(max_workers=min(n, len(todo)), initializer=_worker_init)
    try:
        pending = {pool.submit(run_job, j) for j in todo}
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                store.save(f.result())
                tick(1)
    except BaseException:
        procs = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.terminate()
        raise
    pool.shutdown(wait=True)


class _RaySession:
    """A Ray connection for one sweep: a local Ray started for it (``workers`` CPUs), or the
    cluster at ``address``. A failure to start or reach it (Ray's own timeouts included) is
    one line (:class:`~flotilla.errors.ScenarioError` naming ``--executor`` or
    ``--ray-address``)."""

    def __init__(self, workers: int | None, address: str | None) -> None:
        try:
            import ray
        except ImportError:
            raise ScenarioError(
                "--executor", "ray is not installed (pip install 'flotilla[distributed]')"
            ) from None
        self.ray = ray
        self.started = False
        if ray.is_initialized():
            return
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address:
            kwargs["address"] = address
        elif workers:
            kwargs["num_cpus"] = workers
        what = ("--ray-address", f"cannot reach the Ray cluster at {address!r}") if address else (
            "--executor", "cannot start a local Ray")
        if address:  # ray.init retries an address nobody answers on for minutes: ask first
            problem = _unreachable(address)
            if problem:
                raise ScenarioError("--ray-address", f"cannot reach the Ray cluster at {address!r}: {problem}")
        try:
            ray.init(**kwargs)
        except Exception as e:  # Ray's own errors: a node start that timed out, a refused address...
            self._shutdown()
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise ScenarioError(what[0], f"{what[1]}: {first}") from None
        self.started = True

    def _shutdown(self) -> None:
        try:
            self.ray.shutdown()
        except Exception:  # nothing to stop
            pass

    def close(self) -> None:
        """Stop the Ray this session started (a cluster it joined keeps running)."""
        if self.started:
            self._shutdown()


#: how long the head node of a cluster may take to accept a TCP connection, s
RAY_CONNECT_TIMEOUT = 5.0


def _unreachable(address: str) -> str | None:
    """Why nothing accepts a TCP connection at a Ray address ``[ray://]HOST:PORT`` (None: something
    does, or the address is not of that form, e.g. ``auto``)."""
    import socket

    rest = address.removeprefix("ray://")
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not host:
        return None
    host = host.strip("[]")
    try:
        with socket.create_connection((host, int(port)), timeout=RAY_CONNECT_TIMEOUT):
            return None
    except (OSError, ValueError, OverflowError) as e:
        return str(getattr(e, "strerror", None) or e or type(e).__name__)


def _run_ray(todo: Sequence[Job], store: Store, tick: Callable[[int], Any], session: _RaySession) -> None:
    ray = session.ray
    task = ray.remote(run_job)
    refs = {task.remote(j): j for j in todo}
    pending = list(refs)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        for r in ready:
            store.save(ray.get(r))
            tick(1)


def rows(all_jobs: Iterable[Job], store: Store) -> tuple[list[str], list[dict[str, Any]]]:
    """The table: header and one row per finished job (in job order)."""
    done = store.done()
    records = [store.load(j.id) for j in all_jobs if j.id in done]
    params: list[str] = []
    metric_keys: list[str] = []
    for rec in records:
        for k in rec["job"]["params"]:
            if k not in params:
                params.append(k)
        for k in rec["metrics"]:
            if k not in metric_keys and not k.startswith(WALL_TIME_PREFIXES):
                metric_keys.append(k)
    header = ["id", *params, *metric_keys]
    out = []
    for rec in records:
        row = {"id": rec["id"], **rec["job"]["params"]}
        row.update({k: rec["metrics"].get(k) for k in metric_keys})
        out.append(row)
    return header, out


def warning_summary(all_jobs: Sequence[Job], out: str | Path) -> list[str]:
    """One line per warning over the sweep's finished runs (:func:`flotilla.warn.summarise`).

    A run is labelled by its grid point and seed (``key=value ...``); its warnings are the
    ``warnings`` column of ``results.csv``.
    """
    store = Store(out)
    done = store.done()
    runs: dict[str, list[str]] = {}
    for j in all_jobs:
        if j.id in done:
            label = " ".join(f"{k}={v}" for k, v in j.params.items()) or j.id
            runs[label] = str(store.load(j.id)["metrics"].get("warnings") or "").split(";")
    return warn.summarise(runs)


def write_table(all_jobs: Sequence[Job], store: Store) -> Path:
    """Write ``results.csv`` atomically; its path."""
    header, table = rows(all_jobs, store)
    path = store.out / "results.csv"
    with atomic_write(path) as fh:
        w = csv.DictWriter(fh, fieldnames=header)
        w.writeheader()
        for row in table:
            w.writerow({k: _cell(row.get(k)) for k in header})
    return path


def headline(all_jobs: Sequence[Job]) -> tuple[str, ...]:
    """The family's headline metrics (``Family.headline``) of the sweep's scenario."""
    from flotilla.build import family_of

    if not all_jobs:
        return ()
    j = all_jobs[0]
    return tuple(family_of(scenario_mod.load(j.scenario, list(j.overrides), j.seed)).headline)


def grid_table(
    all_jobs: Sequence[Job], store: Store, show: Sequence[str] | None = None
) -> tuple[list[str], list[list[str]]]:
    """One row per grid point: its values, the runs finished, mean ± sd over seeds of each metric.

    Parameters
    ----------
    all_jobs : sequence of Job
    store : Store
    show : sequence of str, optional
        Metric columns of ``results.csv`` (default: :func:`headline`, those present).

    Returns
    -------
    header, rows
        Cells as text: ``mean ± sd`` (sample standard deviation, ``ddof = 1``; a single run:
        its value), ``n/a`` where no run has a number.

    Raises
    ------
    ScenarioError
        A ``show`` key that no run's metrics have (``--show``).
    """
    import numpy as np

    header, table = rows(all_jobs, store)
    keys = [k for k in (all_jobs[0].params if all_jobs else {}) if k != "seed"]
    if show:
        missing = [k for k in show if k not in header]
        if missing and table:
            raise ScenarioError(
                "--show", f"no metric {missing[0]!r} in the runs (results.csv's columns: {', '.join(header[len(keys) + 2:])})"
            )
        metrics_ = list(show)
    else:
        metrics_ = [k for k in headline(all_jobs) if k in header]
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in table:
        groups.setdefault(json.dumps([r.get(k) for k in keys]), []).append(r)
    out = []
    for point, members in groups.items():
        cells = [str(v) for v in json.loads(point)] + [str(len(members))]
        for m in metrics_:
            vals = np.asarray([r[m] for r in members if isinstance(r.get(m), int | float) and not isinstance(r.get(m), bool)], float)
            if vals.size == 0:
                cells.append("n/a")
            elif vals.size == 1:
                cells.append(f"{vals[0]:.4g}")
            else:
                cells.append(f"{vals.mean():.4g} ± {vals.std(ddof=1):.2g}")
        out.append(cells)
    return [*keys, "runs", *metrics_], out


def write_grid_table(all_jobs: Sequence[Job], store: Store, show: Sequence[str] | None = None) -> Path:
    """Write ``results.md`` (:func:`grid_table` as markdown) atomically; its path."""
    header, table = grid_table(all_jobs, store, show)
    path = store.out / "results.md"
    with atomic_write(path) as fh:
        k = header.index("runs")  # grid values left, counts and metrics right
        fh.write(md_table(header, table, align="l" * k + "r" * (len(header) - k)) + "\n")
    return path


def _cell(v: Any) -> Any:
    if isinstance(v, float):
        return f"{v:.10g}"
    if isinstance(v, list | dict):
        return json.dumps(v)
    return "" if v is None else v


def write_figure(
    all_jobs: Sequence[Job],
    store: Store,
    path: Path,
    metrics: Sequence[str] = ("formation_error_rms", "closed_loop_cost", "network.stale_uses"),
) -> Path | None:
    """``summary.png``: metrics against the first grid key, mean ± std over seeds."""
    header, table = rows(all_jobs, store)
    keys = [k for k in header[1:] if k in (all_jobs[0].params if all_jobs else {}) and k != "seed"]
    if not table or not keys:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    x_key = keys[0]
    line_key = keys[1] if len(keys) > 1 else None
    shown = [m for m in metrics if m in header] or [
        h for h in header if h not in keys and h not in ("id", "seed")
    ][:3]
    fig, axes = plt.subplots(1, len(shown), figsize=(4.2 * len(shown), 3.4), squeeze=False)
    lines = sorted({json.dumps(r.get(line_key)) for r in table}) if line_key else ["null"]
    for ax, metric in zip(axes[0], shown):
        for lv in lines:
            sel = [r for r in table if line_key is None or json.dumps(r.get(line_key)) == lv]
            xs = sorted({json.dumps(r[x_key]) for r in sel}, key=_sort_key)
            mean, std, xv = [], [], []
            for x in xs:
                vals = [
                    r[metric]
                    for r in sel
                    if json.dumps(r[x_key]) == x and isinstance(r[metric], int | float)
                ]
                if vals:
                    xv.append(json.loads(x))
                    mean.append(float(np.mean(vals)))
                    std.append(float(np.std(vals)))
            if not xv:
                continue
            label = None if line_key is None else f"{line_key} = {json.loads(lv)}"
            numeric = all(isinstance(v, int | float) for v in xv)
            pos = xv if numeric else list(range(len(xv)))
            ax.errorbar(pos, mean, yerr=std, marker="o", capsize=3, label=label)
            if not numeric:
                ax.set_xticks(pos, [str(v) for v in xv])
        ax.set_xlabel(x_key)
        ax.set_title(metric)
        ax.grid(alpha=0.3)
        if line_key is not None:
            ax.legend(fontsize=7)
    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)
    return path


def _sort_key(text: str) -> Any:
    v = json.loads(text)
    return (0, v, "") if isinstance(v, int | float) else (1, 0, text)


__all__ = ["Job", "Store", "flatten", "jobs", "parse_grid", "run_job", "run_sweep", "split_values"]
