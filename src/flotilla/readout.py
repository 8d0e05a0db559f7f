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
same: ``lines(json.load(open("out/x/metrics.json")), vehicles)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from flotilla.collisions import DEADLOCK_TIME, GOAL_TOLERANCE, LIVELOCK_PROGRESS, LIVELOCK_TIME

__all__ = ["lines", "verdicts"]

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
