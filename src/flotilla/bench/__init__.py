"""Benchmarks behind ``flotilla bench``: suites of records ``{name, metric, value, unit}``.

A suite is a function ``suite(quick: bool) -> list[Record]``. The built-in ones are
in :data:`SUITES` (one module each in this package); a registered family adds its
own through :meth:`flotilla.families.Family.bench_suites` (see :func:`suites`).
Later suites add records without changing the format.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from tqdm import tqdm

from flotilla import registry
from flotilla.bench.drhc import drhc
from flotilla.bench.e2e import e2e as e2e_suite
from flotilla.bench.fukushima import bench_miqp
from flotilla.bench.live import live
from flotilla.bench.perf import centralized, families, peers, plot_scale, scale
from flotilla.bench.record import (
    Record,
    duplicates,
    grouped_table,
    read_records,
    table,
    write_records,
)
from flotilla.bench.runtime import suite as runtime_suite
from flotilla.bench.swap import swap_suite
from flotilla.bench.transitions import transitions_suite
from flotilla.bench.wheeled import bench_steps
from flotilla.sim.result import atomic_write

Suite = Callable[[bool], list[Record]]

#: the built-in suites: name -> function(quick) -> records
SUITES: dict[str, Suite] = {
    "drhc": drhc,
    "families": families,
    "scale": scale,
    "peers": peers,
    "centralized": centralized,
    "wheeled": bench_steps,
    "fukushima": bench_miqp,
    "runtime": runtime_suite,
    "e2e": e2e_suite,
    "swap": swap_suite,
    "transitions": transitions_suite,
    "live": live,
}


def suites() -> dict[str, Suite]:
    """The built-in suites, then those of every registered family (a family's may not shadow one)."""
    out = dict(SUITES)
    for fam in registry.families():
        for name, fn in fam.bench_suites().items():
            out.setdefault(name, fn)
    return out


def run(
    names: list[str] | None = None, quick: bool = False, progress: bool = True
) -> list[Record]:
    """Run the named suites (all when ``None``); their records in one list."""
    return [r for records in run_suites(names, quick, progress).values() for r in records]


def run_suites(
    names: list[str] | None = None, quick: bool = False, progress: bool = True
) -> dict[str, list[Record]]:
    """Run the named suites (all when ``None``): each suite's records, by suite.

    Warnings that the libraries the suites drive raise (``warnings.warn``: CasADi's, runpy's,
    NumPy's...) are collected rather than printed among the rows: each distinct one is
    printed once on stderr at the end.

    Raises
    ------
    ValueError
        A suite that measured one figure twice (a defect of the suite).
    """
    import sys
    import warnings

    known = suites()
    chosen = names or list(known)
    out: dict[str, list[Record]] = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for name in tqdm(chosen, desc="bench", unit="suite", disable=not progress):
            out[name] = list(known[name](quick))
            twice = duplicates(out[name])
            if twice:
                raise ValueError(f"bench suite {name!r} measured {twice[0]} more than once")
    seen: set[str] = set()
    for w in caught:
        first = next((ln.strip() for ln in str(w.message).splitlines() if ln.strip()), "")
        text = f"{w.category.__name__}: {first} ({Path(w.filename).name}:{w.lineno})"
        if text not in seen:
            seen.add(text)
            print(f"bench: warning from a library (shown once): {text}", file=sys.stderr)
    return out


def write_report(records: list[Record], directory: str | Path) -> list[Path]:
    """Write ``bench.json``, ``bench.md`` and, when there are per-update records, ``scale.png``."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    write_records(d / "bench.json", records)
    with atomic_write(d / "bench.md") as fh:
        fh.write(table(records) + "\n")
    written = [d / "bench.json", d / "bench.md"]
    if any(r.name.endswith(".update") for r in records):
        plot_scale(records, str(d / "scale.png"))
        written.append(d / "scale.png")
    return written


__all__ = [
    "SUITES",
    "Record",
    "duplicates",
    "grouped_table",
    "read_records",
    "run",
    "run_suites",
    "suites",
    "table",
    "write_records",
    "write_report",
]
