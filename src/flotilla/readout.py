"""What a person reads after a run: a few aligned lines with units and verdicts.

``flotilla run`` and ``flotilla agents`` print :func:`lines` of the run's metrics (then the
warnings of :mod:`flotilla.warn`, on stderr); ``--json`` prints the metrics dict instead, for
scripts. Each line answers one question a control engineer asks of a run:

- ``formation``: did it hold? ``held`` when the largest place error at the end is within the
  link spacing (the ``place_drift`` warning's test), else ``NOT held``; families without places
  give the formation error only.
- ``string``: do errors grow along the chain (``string_gain`` > 1)?
- ``apart``: did any two vehicles touch (closest clearance against the sum of radii, contacts)?
  ``obstacles`` the same against obstacles.
- ``arrived``: how many of the vehicles with goals ended within 0.1 m of them, and how many
  were deadlocked or livelocked on the way.
- ``speed``: the largest speed against ``v_max``, where the model has one.
- ``solver``: solves, failures and fallbacks (the assumed input applied instead).
- ``update``: compute per fleet update (every controller's planned solves of one update
  summed; median and 95th percentile) and per vehicle (that over the fleet's size).

Every line is built from ``metrics.json``'s keys (docs/scenarios.md), so a saved run reads the
same: ``lines(json.load(open("out/x/metrics.json")), vehicles)``. ``flotilla reproduce`` prints
:func:`reproduction_table`: the same verdicts, one row per run folder of the reproduction.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from flotilla.collisions import DEADLOCK_TIME, GOAL_TOLERANCE, LIVELOCK_PROGRESS, LIVELOCK_TIME

__all__ = ["lines", "reproduction_table", "verdicts"]

#: rows of :func:`reproduction_table` printed before "... and n more"
TABLE_ROWS = 30

#: the width of the first column (the question)
LABEL = 10


def _g(v: float | None, unit: str = "", fmt: str = ".3g") -> str:
    return "n/a" if v is None else f"{format(v, fmt)}{' ' + unit if unit else ''}"


def verdicts(m: Mapping[str, Any], vehicles: int) -> dict[str, str]:
    """The readout's lines keyed by their question, only those the metrics can answer.

    Parameters
    ----------
    m : mapping
        A run's metrics (:func:`flotilla.metrics.compute`, or ``metrics.json``).
    vehicles : int
        The number of vehicles of the run (the scenario's).

    Returns
    -------
    dict
        ``{"formation": "held: ...", "apart": ..., ...}`` in the order printed.
    """
    out: dict[str, str] = {}
    pe, spacing = m.get("place_error_final"), m.get("link_spacing")
    if pe is not None and spacing:
        held = "held" if pe <= spacing else "NOT held"
        rel = "<=" if pe <= spacing else ">"
        out["formation"] = (
            f"{held}: place error {_g(pe, 'm')} at the end {rel} link spacing {_g(spacing, 'm')}"
            f" (largest on the way {_g(m.get('place_error_max'), 'm')})"
        )
    elif m.get("formation_error_rms"):  # (0 exactly: no leader-follower pairs, nothing to judge)
        out["formation"] = (
            f"error {_g(m['formation_error_final'], 'm')} at the end (rms {_g(m.get('formation_error_rms'), 'm')};"
            " no places to judge it by)"
        )
    gain = m.get("string_gain")
    if gain is not None:
        grows = gain > 1.0
        out["string"] = (
            f"{'errors GROW' if grows else 'stable'}: gain {gain:.3g} per link "
            f"({'>' if grows else '<='} 1; x{_g(m.get('string_growth'))} from the first followers to the last)"
        )
    if "vehicle_collisions" in m:
        n, clear = int(m["vehicle_collisions"]), m.get("min_vehicle_clearance")
        closest = m.get("min_pair_distance")
        head = "kept apart" if n == 0 else f"{n} pair{'s' if n != 1 else ''} TOUCHED"
        out["apart"] = (
            f"{head}: closest pair {_g(closest, 'm')}, clearance {_g(clear, 'm')} over the sum of radii"
        )
    if "obstacle_collisions" in m:
        n = int(m["obstacle_collisions"])
        head = "kept clear" if n == 0 else f"{n} (vehicle, obstacle) pair{'s' if n != 1 else ''} TOUCHED"
        out["obstacles"] = f"{head}: clearance {_g(m.get('min_obstacle_clearance'), 'm')}"
    if "unfinished" in m:
        missing = int(m["unfinished"])
        head = "all" if missing == 0 else "NOT all"
        parts = [f"{m.get('deadlocks', 0)} deadlocked (stood > {DEADLOCK_TIME:g} s)",
                 f"{m.get('livelocks', 0)} livelocked (no {LIVELOCK_PROGRESS:g} m closer in {LIVELOCK_TIME:g} s)"]
        t = m.get("time_to_finish")
        when = f" by {t:.1f} s" if t is not None else ""
        out["arrived"] = (
            f"{head}: {vehicles - missing} of {vehicles} within {GOAL_TOLERANCE:g} m of their goals{when}; "
            + ", ".join(parts)
        )
    if "speed_max" in m:
        n = int(m.get("speed_violations", 0))
        out["speed"] = f"{'within v_max' if n == 0 else f'{n} samples OVER v_max'}: largest {_g(m['speed_max'], 'm/s')}"
    if "solves" in m:
        out["solver"] = (
            f"{m['solves']} solves, {m.get('failed', 0)} not optimal, {m.get('fallbacks', 0)} fallbacks"
            " (the assumed input applied)"
        )
    upd = m.get("update_time_ms")
    if isinstance(upd, Mapping) and vehicles > 0:
        out["update"] = (
            f"fleet median {_g(upd['median'], 'ms')}, p95 {_g(upd['p95'], 'ms')}; "
            f"per vehicle {_g(upd['median'] / vehicles, 'ms')} (fleet / {vehicles})"
        )
    return out


def lines(m: Mapping[str, Any], vehicles: int) -> list[str]:
    """The readout of a run, one aligned line per question (:func:`verdicts`).

    Parameters
    ----------
    m : mapping
        A run's metrics.
    vehicles : int
        The number of vehicles of the run.

    Returns
    -------
    list of str
        At most 8 lines, ``"formation  held: ..."``.
    """
    return [f"{k:<{LABEL}} {v}" for k, v in verdicts(m, vehicles).items()]


def _short(m: Mapping[str, Any], vehicles: int) -> dict[str, str]:
    """One run's verdicts in a few words each (the columns of :func:`reproduction_table`)."""
    v = verdicts(m, vehicles)
    row = {"formation": v.get("formation", "").split(":")[0] if "place_error_final" in m else "-"}
    if row["formation"] != "-":
        row["formation"] += f" ({_g(m.get('place_error_final'), 'm')})"
    if "vehicle_collisions" in m:
        n = int(m["vehicle_collisions"])
        row["apart"] = f"{'kept' if n == 0 else f'{n} TOUCHED'} ({_g(m.get('min_vehicle_clearance'), 'm')})"
    else:
        row["apart"] = "-"
    if "unfinished" in m:
        row["arrived"] = f"{vehicles - int(m['unfinished'])}/{vehicles}"
        for key in ("deadlocks", "livelocks"):
            if m.get(key):
                row["arrived"] += f", {m[key]} {key[:-1]}"
    else:
        row["arrived"] = "-"
    upd = m.get("update_time_ms")
    row["update"] = f"{_g(upd['median'], 'ms')}" if isinstance(upd, Mapping) else "-"
    row["warnings"] = ", ".join(str(w.get("name", "")) for w in m.get("warnings") or []) or "-"
    return row


def reproduction_table(out: str | Path, rows: int = TABLE_ROWS) -> list[str]:
    """The verdicts of every run of a reproduction, one aligned row per run folder.

    Reads ``OUT/runs/**/metrics.json`` (and ``result.json`` beside it for the fleet's size);
    columns: formation (held / NOT held, with the place error at the end), apart (kept /
    pairs touched, with the closest clearance), arrived (n of N at their goals), the fleet
    update's median, and the run's warnings. A reproduction runs bad configurations on
    purpose (the paper's unstable scheme, a swap without keep-out): the table says which.

    Parameters
    ----------
    out : path
        The reproduction's folder.
    rows : int
        At most this many rows; the rest are counted in a last line.

    Returns
    -------
    list of str
        A header, a rule and the rows (empty when the reproduction saved no run folders).
    """
    found: list[tuple[str, dict[str, str]]] = []
    base = Path(out) / "runs"
    for p in sorted(base.glob("**/metrics.json")):
        try:
            m = json.loads(p.read_text(encoding="utf-8"))
            info = json.loads((p.parent / "result.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        found.append((str(p.parent.relative_to(base)), _short(m, len(info.get("vehicles", [])))))
    if not found:
        return []
    cols = ["run", "formation", "apart", "arrived", "update", "warnings"]
    table = [dict(run=name, **row) for name, row in found[:rows]]
    width = {c: max(len(c), *(len(r[c]) for r in table)) for c in cols[:-1]}
    fmt = lambda r: "  ".join(f"{r[c]:<{width[c]}}" for c in cols[:-1]) + "  " + r["warnings"]  # noqa: E731
    head = fmt({c: c for c in cols})
    out_lines = [head, "-" * len(head), *(fmt(r) for r in table)]
    if len(found) > rows:
        out_lines.append(f"... and {len(found) - rows} more runs under {base}")
    return out_lines
