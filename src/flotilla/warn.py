"""The warnings of a run: named checks on its metrics, each with its threshold.

A warning is a :class:`Check` that fired: the metric it reads went over the check's
threshold. :func:`check` gives the warnings of one run's metrics as records
``{"name", "metric", "value", "threshold", "message"}``; :func:`flotilla.metrics.compute`
puts them in the run's metrics (``warnings``, so in ``metrics.json``), and every command
prints them the same way (:func:`lines`): ``flotilla run`` and ``flotilla agents`` one line
each, ``flotilla sweep`` a column of ``results.csv`` per run and one line per check over the
sweep (:func:`summarise`), ``flotilla reproduce`` the same over a reproduction's runs. The
checks are listed in ``docs/scenarios.md`` ("Warnings").

Each check reads one metric whose meaning does not change from family to family:
``vehicle_collisions`` counts pairs of vehicles and ``obstacle_collisions`` (vehicle, obstacle)
pairs in every family (:mod:`flotilla.collisions`); never ``collisions``, which in the
wheeled family counts the times a body started touching an obstacle.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from flotilla.collisions import (
    DEADLOCK_TIME,
    GOAL_TOLERANCE,
    LIVELOCK_PROGRESS,
    LIVELOCK_TIME,
    STOP_SPEED,
)

#: the fitted head-to-tail growth of link errors above which the string-gain check fires
#: (``string_growth``; a fit over jittered fleets has noise)
GROWTH_WARN = 2.0


@dataclass(frozen=True)
class Check:
    """One named check: it fires when ``value(metrics) > threshold``.

    Parameters
    ----------
    name : str
        The warning's name (what ``metrics.json`` and ``results.csv`` record).
    metric : str
        The metric it reads (dotted for a nested one).
    threshold : float
        It fires when the value is above this.
    value : callable
        ``value(metrics)``: the value compared (None: not measured in this run, never fires).
    message : callable
        ``message(metrics, value)``: the one line printed (without the ``flotilla: warning:`` prefix).
    """

    name: str
    metric: str
    threshold: float
    value: Callable[[Mapping[str, Any]], float | None]
    message: Callable[[Mapping[str, Any], float], str]


def _get(key: str) -> Callable[[Mapping[str, Any]], float | None]:
    def read(m: Mapping[str, Any]) -> float | None:
        v: Any = m
        for part in key.split("."):
            if not isinstance(v, Mapping) or part not in v:
                return None
            v = v[part]
        return None if v is None or isinstance(v, bool) else float(v)

    return read


def _string_gain(m: Mapping[str, Any]) -> float | None:
    g, growth = m.get("string_gain"), m.get("string_growth")
    if g is None or growth is None or growth <= GROWTH_WARN:
        return None  # a fit over jittered fleets has noise: only a growth beyond GROWTH_WARN counts
    return float(g)


def _drift(m: Mapping[str, Any]) -> float | None:
    """``place_error_final / link_spacing`` (None without a spacing)."""
    pe, spacing = m.get("place_error_final"), m.get("link_spacing")
    return None if pe is None or not spacing else float(pe) / float(spacing)


def rejected(network: Mapping[str, Any]) -> dict[str, int]:
    """The ``rejected_*`` counters of a run's ``network`` metrics that are above zero."""
    return {k: int(v) for k, v in network.items() if k.startswith("rejected_") and v}


def _rejected(m: Mapping[str, Any]) -> float | None:
    net = m.get("network")
    return float(sum(rejected(net).values())) if isinstance(net, Mapping) else None


def _f(m: Mapping[str, Any], key: str, fmt: str = ".3g") -> str:
    v = m.get(key)
    return "n/a" if v is None else format(v, fmt)


CHECKS: tuple[Check, ...] = (
    Check(
        "string_gain", "string_gain", 1.0, _string_gain,
        lambda m, v: (
            f"string_gain {v:.3g} > 1: link errors grow along the formation "
            f"(x{m['string_growth']:.3g} from the first followers to the last; a follower's own "
            "offset steps are not counted; see docs/scenarios.md)"
        ),
    ),
    Check(
        "place_drift", "place_error_final", 1.0, _drift,
        lambda m, v: (
            f"place_error_final {m['place_error_final']:.3g} m > link_spacing {m['link_spacing']:.3g} m: "
            "the formation ended off its places by more than its spacing (drifted as a whole or did "
            "not converge; a headway spacing stretches by design; see docs/scenarios.md)"
        ),
    ),
    Check(
        "vehicle_collisions", "vehicle_collisions", 0.0, _get("vehicle_collisions"),
        lambda m, v: (
            f"{v:.0f} pairs of vehicles came closer than the sum of their radii "
            f"(vehicle_collisions; min_vehicle_clearance {_f(m, 'min_vehicle_clearance')} m)"
        ),
    ),
    Check(
        "obstacle_collisions", "obstacle_collisions", 0.0, _get("obstacle_collisions"),
        lambda m, v: (
            f"{v:.0f} (vehicle, obstacle) pairs touched: vehicles came closer to an obstacle than "
            f"their radius (obstacle_collisions; min_obstacle_clearance {_f(m, 'min_obstacle_clearance')} m)"
        ),
    ),
    Check(
        "unfinished", "unfinished", 0.0, _get("unfinished"),
        lambda m, v: (
            f"{v:.0f} vehicles ended farther than {GOAL_TOLERANCE:g} m from their goals "
            "(unfinished; a longer duration, or see deadlocks and livelocks)"
        ),
    ),
    Check(
        "deadlocks", "deadlocks", 0.0, _get("deadlocks"),
        lambda m, v: (
            f"{v:.0f} vehicles stood (< {STOP_SPEED:g} m/s) short of their goals for more than "
            f"{DEADLOCK_TIME:g} s (deadlocks; longest stop {_f(m, 'longest_stop')} s)"
        ),
    ),
    Check(
        "livelocks", "livelocks", 0.0, _get("livelocks"),
        lambda m, v: (
            f"{v:.0f} vehicles got no {LIVELOCK_PROGRESS:g} m closer to their goals within "
            f"{LIVELOCK_TIME:g} s while away from them (livelocks, at any speed)"
        ),
    ),
    Check(
        "messages_rejected", "network.rejected_*", 0.0, _rejected,
        lambda m, v: (
            f"{v:.0f} messages were rejected ("
            + ", ".join(f"{k} {n}" for k, n in sorted(rejected(m["network"]).items()))
            + "): a peer sent what the checks refuse (a replay, a bad signature, a forged "
            "sender...; see docs/runtime.md)"
        ),
    ),
    Check(
        "updates_down", "faults.updates_down", 0.0, _get("faults.updates_down"),
        lambda m, v: (
            f"{v:.0f} controller updates were not planned because a process was down or stalled "
            "(faults.updates_down; the vehicles held their last plan or stopped, see docs/runtime.md)"
        ),
    ),
)


def check(m: Mapping[str, Any], checks: Iterable[Check] = CHECKS) -> list[dict[str, Any]]:
    """The warnings of one run's metrics, in the order of ``checks``.

    Returns
    -------
    list of dict
        ``{"name", "metric", "value", "threshold", "message"}`` per check that fired.
    """
    out = []
    for c in checks:
        v = c.value(m)
        if v is not None and v > c.threshold:
            out.append(
                {"name": c.name, "metric": c.metric, "value": v, "threshold": c.threshold,
                 "message": c.message(m, v)}
            )  # fmt: skip
    return out


def lines(warnings: Iterable[Mapping[str, Any]]) -> list[str]:
    """The printed lines of warnings (``flotilla: warning: MESSAGE``)."""
    return [f"flotilla: warning: {w['message']}" for w in warnings]


def names(warnings: Iterable[Mapping[str, Any]]) -> str:
    """The warnings' names as one cell (``results.csv``'s ``warnings`` column): ``a;b``, empty when none."""
    return ";".join(str(w["name"]) for w in warnings)


def summarise(runs: Mapping[str, Iterable[str]], what: str = "runs") -> list[str]:
    """One line per check over many runs: ``NAME in K of N runs (e.g. LABEL, LABEL)``.

    Parameters
    ----------
    runs : mapping
        Run label -> the names of its warnings.
    what : str
        The noun of the count (``runs``).
    """
    by: dict[str, list[str]] = {}
    for label, ws in runs.items():
        for w in ws:
            if w:
                by.setdefault(w, []).append(label)
    order = [c.name for c in CHECKS]
    out = []
    for name in sorted(by, key=lambda n: (order.index(n) if n in order else len(order), n)):
        labels = by[name]
        shown = ", ".join(labels[:3]) + (", ..." if len(labels) > 3 else "")
        out.append(f"flotilla: warning: {name} in {len(labels)} of {len(runs)} {what} ({shown})")
    return out


__all__ = ["CHECKS", "GROWTH_WARN", "Check", "check", "lines", "names", "rejected", "summarise"]
