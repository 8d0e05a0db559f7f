"""Helpers shared by the reproduction modules."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np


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


def md_table(header: list[str], rows: list[list[Any]]) -> str:
    """A GitHub-flavoured markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)
