"""Markdown for reports: the one table helper of flotilla (reproductions, benchmarks)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


def md_table(header: Sequence[str], rows: Sequence[Sequence[Any]], align: str | None = None) -> str:
    """A GitHub-flavoured markdown table.

    Parameters
    ----------
    header : sequence of str
    rows : sequence of sequences
        Cells, written with ``str``.
    align : str, optional
        One letter per column, ``"l"`` or ``"r"`` (right-aligned: ``---:``); default all left.

    Examples
    --------
    >>> print(md_table(["a", "b"], [[1, 2.5]], align="lr"))
    | a | b |
    |---|---:|
    | 1 | 2.5 |
    """
    if align is not None and len(align) != len(header):
        raise ValueError(f"align needs one letter per column ({len(header)}), got {align!r}")
    rule = ["---:" if align is not None and align[k] == "r" else "---" for k in range(len(header))]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(rule) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)
