"""Metrics of a run, computed from its :class:`~flotilla.sim.result.Result` alone."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from flotilla import registry
from flotilla.sim.result import Result
from flotilla.sim.simulator import NOT_PLANNED

#: Tolerance on the compatibility bound (solver feasibility tolerance), m/s².
COMPAT_TOL = 1e-6


def _stats_ms(times_s: np.ndarray) -> dict[str, float]:
    t = 1e3 * np.asarray(times_s, float).ravel()
    if t.size == 0:
        return {"median": 0.0, "p95": 0.0, "max": 0.0, "total": 0.0}
    return {
        "median": float(np.median(t)),
        "p95": float(np.percentile(t, 95)),
        "max": float(t.max()),
        "total": float(t.sum()),
    }


def formation_errors(r: Result) -> np.ndarray:
    """Per log time and leader-follower pair, ‖actual − desired relative position‖, m.

    Returns
    -------
    ndarray, shape (T, n_pairs)
    """
    index = {v: k for k, v in enumerate(r.vehicles)}
    pos = list(r.position_indices)
    followers = [index[f] for f, _ in r.meta.get("pairs", [])]
    if not followers:
        return np.zeros((len(r.times), 0))
    e = r.errors[:, followers][:, :, pos]
    return np.sqrt((e * e).sum(axis=2))


def closed_loop_cost(r: Result) -> float:
    """``∫ Σ_i (‖e_i‖²_Q + ‖u_i‖²_R) dt`` along the true trajectory (left Riemann sum at the plant step).

    ``Q`` (leaders), ``Q_rel`` (the others) and ``R`` come from ``meta`` (see
    :func:`flotilla.families.make_meta`); the identity where a run made by hand has none.
    """
    n_e, n_u = r.errors.shape[-1], r.inputs.shape[-1]
    Q = np.asarray(r.meta.get("Q", np.eye(n_e)), float)
    Qr = np.asarray(r.meta.get("Q_rel", np.eye(n_e)), float)
    R = np.asarray(r.meta.get("R", np.eye(n_u)), float)
    leaders = set(r.meta.get("leaders", []))
    dt = np.diff(r.times)
    total = 0.0
    for v, vid in enumerate(r.vehicles):
        W = Q if vid in leaders else Qr
        e = r.errors[:-1, v]
        u = r.inputs[:-1, v]
        total += float(
            np.sum(dt * (np.einsum("ti,ij,tj->t", e, W, e) + np.einsum("ti,ij,tj->t", u, R, u)))
        )
    return total


def compute(r: Result) -> dict[str, Any]:
    """All metrics of a run (see ``docs/scenarios.md`` for their meaning and units).

    The common ones (:func:`common`), then those of the run's family
    (``meta["family"]``, looked up in :mod:`flotilla.registry`), which override them.
    """
    out = common(r)
    name = str(r.meta.get("family", ""))
    if name:
        try:
            family = registry.get(name)
        except KeyError:
            return out  # a family that is not installed here: the common metrics only
        out.update(family.metrics(r))
    return out


def common(r: Result) -> dict[str, Any]:
    """Metrics every run has."""
    fe = formation_errors(r)
    pos = list(r.position_indices)
    P = r.states[:, :, pos]
    V = P.shape[1]
    dmin = float("inf")
    for i in range(V):
        for j in range(i + 1, V):
            dmin = min(dmin, float(np.sqrt(((P[:, i] - P[:, j]) ** 2).sum(axis=1)).min()))
    excess = r.compat_excess[np.isfinite(r.compat_excess)]
    statuses = r.statuses.ravel()
    planned = ~np.isin(statuses, NOT_PLANNED)  # updates at which the controller did not plan
    out: dict[str, Any] = {
        "formation_error_final": float(fe[-1].max()) if fe.size else 0.0,
        "formation_error_rms": float(np.sqrt(np.mean(fe**2))) if fe.size else 0.0,
        "cost_mean": float(np.mean(np.nansum(r.costs, axis=1))),
        "closed_loop_cost": closed_loop_cost(r),
        "solve_time_ms": _stats_ms(r.solve_times.ravel()[planned]),
        "solves": int(r.meta.get("solves", r.costs.size)),
        "infeasible": int(np.sum(statuses == "infeasible")),
        "failed": int(np.sum(planned & ~np.isin(statuses, ["optimal", "inaccurate"]))),
        "fallbacks": int(r.fallbacks.sum()),
        "compat_violations": int(np.sum(excess > COMPAT_TOL)),
        "compat_max_excess": float(excess.max()) if excess.size else None,
        "min_pair_distance": dmin if np.isfinite(dmin) else None,
    }
    out.update(network_metrics(r))
    return out


#: event kinds counted in ``faults`` (network faults, process faults and their fallbacks)
FAULT_KINDS = (
    "message_lost",
    "message_held_back",
    "message_duplicated",
    "duplicate_discarded",
    "stale_discarded",
    "stale_assumed",
    "silent_neighbor",
    "vehicle_down",
    "vehicle_restart",
    "restart_failed",
    "deadline_miss",
    "message_late",
    "message_rejected",
)


def network_metrics(r: Result) -> dict[str, Any]:
    """``network``: the network's counters; ``faults``: fault and fallback events by kind.

    ``faults`` also counts ``updates_down`` and ``updates_missed``: controller updates
    skipped because the process was down, or because its control missed the deadline.
    """
    kinds = Counter(str(e.get("kind")) for e in r.events)
    faults: dict[str, int] = {k: int(kinds.get(k, 0)) for k in FAULT_KINDS}
    faults["updates_down"] = int(np.sum(r.statuses == "down"))
    faults["updates_missed"] = int(np.sum(r.statuses == "missed"))
    return {"network": dict(r.meta.get("network", {})), "faults": faults}
