"""Reproductions of the seed papers: one module per paper.

Each module exposes ``NAME``, ``DESCRIPTION`` and ``reproduce(out, progress=True, **options)``
which writes ``report.md``, ``summary.json`` and figures into ``out``.
"""

from __future__ import annotations

import importlib
from types import ModuleType

#: paper key -> module (imported lazily)
PAPERS: dict[str, str] = {
    "wang2011": "flotilla.reproduce.wang2011",
    "elkamel2009": "flotilla.reproduce.elkamel2009",
    "kamel2015": "flotilla.reproduce.kamel2015",
    "fukushima2005": "flotilla.reproduce.fukushima2005",
    "network": "flotilla.reproduce.network",
    "swap": "flotilla.reproduce.swap",
    "transitions": "flotilla.reproduce.transitions",
    "string": "flotilla.reproduce.string",
}


def get(name: str) -> ModuleType:
    """The reproduction module of paper ``name``."""
    return importlib.import_module(PAPERS[name])
