"""The one record format of every benchmark suite: ``{name, metric, value, unit}``."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from flotilla.files import write_json
from flotilla.markdown import md_table


@dataclass(frozen=True)
class Record:
    """One measured figure."""

    name: str
    metric: str
    value: float
    unit: str


def table(records: list[Record]) -> str:
    """A markdown table of records."""
    rows = [[r.name, r.metric, f"{r.value:.4g}", r.unit] for r in records]
    return md_table(["name", "metric", "value", "unit"], rows, align="llrl")


def duplicates(records: list[Record]) -> list[tuple[str, str]]:
    """The ``(name, metric)`` pairs measured more than once (a suite's defect: each figure once)."""
    seen: set[tuple[str, str]] = set()
    out = []
    for r in records:
        key = (r.name, r.metric)
        if key in seen and key not in out:
            out.append(key)
        seen.add(key)
    return out


def grouped_table(by_suite: dict[str, list[Record]]) -> str:
    """What ``flotilla bench`` prints: a heading and a table per suite, names without its prefix.

    Each suite's records keep their order; a record named ``<suite>.x`` is shown as ``x``.
    Values are given to 4 significant figures with their units; a suite's peers carry their
    ratio to flotilla in the same run (``ratio_to_flotilla``, unit ``x``).
    """
    parts = []
    for suite, records in by_suite.items():
        rows = []
        for r in records:
            name = r.name
            for prefix in (f"{suite}.", "peer." if suite == "peers" else None):
                if prefix and name.startswith(prefix):
                    name = name[len(prefix):]
                    break
            rows.append([name, r.metric, f"{r.value:.4g}", r.unit])
        parts.append(f"## {suite} ({len(records)} records)\n\n" + md_table(["name", "metric", "value", "unit"], rows, align="llrl"))
    return "\n\n".join(parts)


def write_records(path: str | Path, records: list[Record]) -> None:
    """Write records as a JSON list (atomically, with :func:`flotilla.files.write_json`)."""
    write_json(path, [asdict(r) for r in records])


def read_records(path: str | Path) -> list[Record]:
    """Read records written by :func:`write_records`."""
    return [Record(**d) for d in json.loads(Path(path).read_text())]
