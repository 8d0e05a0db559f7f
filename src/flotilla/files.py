"""JSON files written atomically (NaN and ±inf written as null): the one ``write_json`` of flotilla."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from flotilla.fsio import atomic_write


def write_json(path: str | Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` atomically (NaN and ±inf written as null).

    The file goes through :func:`flotilla.fsio.atomic_write`: a unique temporary name,
    fsync, the umask's mode, rename.
    """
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
    if hasattr(o, "dtype") and getattr(o, "ndim", None) == 0:  # a numpy scalar
        return _clean(o.item())
    return o
