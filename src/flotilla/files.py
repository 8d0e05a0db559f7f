"""JSON files written atomically (NaN written as null): the one ``write_json`` of flotilla."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from flotilla.sim.result import atomic_write


def write_json(path: str | Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` atomically (NaN written as null)."""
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
