"""The one record format of every benchmark suite: ``{name, metric, value, unit}``."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from flotilla.files import write_json as _write_json


@dataclass(frozen=True)
class Record:
    """One measured figure."""

    name: str
    metric: str
    value: float
    unit: str


def table(records: list[Record]) -> str:
    """A markdown table of records."""
    lines = ["| name | metric | value | unit |", "|---|---|---:|---|"]
    lines += [f"| {r.name} | {r.metric} | {r.value:.4g} | {r.unit} |" for r in records]
    return "\n".join(lines)


def write_json(records: list[Record], path: str | Path) -> None:
    """Write records as a JSON list (atomically)."""
    _write_json(path, [asdict(r) for r in records])


def read_json(path: str | Path) -> list[Record]:
    """Read records written by :func:`write_json`."""
    return [Record(**d) for d in json.loads(Path(path).read_text())]
