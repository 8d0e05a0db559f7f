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


def write_records(path: str | Path, records: list[Record]) -> None:
    """Write records as a JSON list (atomically, with :func:`flotilla.files.write_json`)."""
    write_json(path, [asdict(r) for r in records])


def read_records(path: str | Path) -> list[Record]:
    """Read records written by :func:`write_records`."""
    return [Record(**d) for d in json.loads(Path(path).read_text())]
