"""Metrics of a run, computed from its :class:`~flotilla.sim.result.Result` alone."""

from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np

from flotilla import registry, warn
from flotilla.collisions import avoidance_metrics
from flotilla.formation_metrics import formation_metrics
from flotilla.pairs import min_pair_distance
from flotilla.sim.result import Result
from flotilla.sim.simulator import NOT_PLANNED

#: Tolerance on the compatibility bound (solver feasibility tolerance), m/s².
COMPAT_TOL = 1e-6
#: Tolerance on ``model.v_max`` (m/s) and ``model.workspace`` (m) when counting violations.
LIMIT_TOL = 1e-6


def fleet_update_times(solve_times: np.ndarray, planned: np.ndarray) -> np.ndarray:
    """Compute per update of the whole fleet, s: the planned solves of each update summed.

    Parameters
    ----------
    solve_times : ndarray, shape (K, C)
        Each controller's compute at each update (``Result.solve_times``), s.
    planned : ndarray of bool, shape (K * C,) or (K, C)
        Where the controller planned (not down, not skipped).

    Returns
    -------
    ndarray, shape (K',)
        One total per update at which some controller planned.
    """
    t = np.asarray(solve_times, float)
    mask = np.asarray(planned, bool).reshape(t.shape)
    per_update = np.where(mask, t, 0.0).sum(axis=1)
    return per_update[mask.any(axis=1)]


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
    lead = np.flatnonzero([vid in leaders for vid in r.vehicles])

    def gram(X: np.ndarray) -> np.ndarray:
        """``Σ_t dt_t Σ_i x_ti x_tiᵀ`` over the log steps (no copy of the whole log)."""
        G = np.zeros((X.shape[2], X.shape[2]))
        for k in range(dt.size):
            G += dt[k] * (X[k].T @ X[k])
        return G

    Ge, Gu = gram(r.errors), gram(r.inputs)  # every vehicle
    Gel = gram(r.errors[:, lead])  # the leaders
    # Σ e_iᵀ W e_i = Σ W ∘ (e eᵀ): leaders weigh Q, followers Q_rel; every input R
    total = float(np.sum(Q * Gel) + np.sum(Qr * (Ge - Gel)) + np.sum(R * Gu))
    return total


def compute(r: Result) -> dict[str, Any]:
    """All metrics of a run (see ``docs/scenarios.md`` for their meaning and units).

    The common ones (:func:`common`), then those of the run's family
    (``meta["family"]``, looked up in :mod:`flotilla.registry`), which override them,
    then ``warnings``: the checks of :mod:`flotilla.warn` that fired on them.
    """
    out = common(r)
    name = str(r.meta.get("family", ""))
    if name:
        try:
            family = registry.get(name)
        except KeyError:
            family = None  # a family that is not installed here: the common metrics only
        if family is not None:
            out.update(family.metrics(r))
    out["warnings"] = warn.check(out)
    return out


def common(r: Result) -> dict[str, Any]:
    """Metrics every run has."""
    fe = formation_errors(r)
    pos = list(r.position_indices)
    dmin = min_pair_distance(r.states[:, :, pos])  # KD-tree per log step, O(N log N)
    excess = r.compat_excess[np.isfinite(r.compat_excess)]
    statuses = r.statuses.ravel()
    planned = ~np.isin(statuses, NOT_PLANNED)  # updates at which the controller did not plan
    out: dict[str, Any] = {
        "formation_error_final": float(fe[-1].max()) if fe.size else 0.0,
        "formation_error_rms": float(np.sqrt(np.mean(fe**2))) if fe.size else 0.0,
        "cost_mean": float(np.mean(np.nansum(r.costs, axis=1))),
        "closed_loop_cost": closed_loop_cost(r),
        "solve_time_ms": _stats_ms(r.solve_times.ravel()[planned]),
        "update_time_ms": _stats_ms(fleet_update_times(r.solve_times, planned)),
        "solves": int(r.meta.get("solves", r.costs.size)),
        "infeasible": int(np.sum(statuses == "infeasible")),
        "failed": int(np.sum(planned & ~np.isin(statuses, ["optimal", "inaccurate"]))),
        "fallbacks": int(r.fallbacks.sum()),
        "compat_violations": int(np.sum(excess > COMPAT_TOL)),
        "compat_max_excess": float(excess.max()) if excess.size else None,
        "min_pair_distance": dmin,
    }
    out.update(formation_metrics(r))  # place errors along the tree, string gain
    out.update(network_metrics(r))
    out.update(avoidance_metrics(r))  # collisions on the log step, success, deadlocks
    out.update(limit_metrics(r))
    if "vehicle_collisions" in out:
        out["collisions"] = out["vehicle_collisions"]  # pairs closer than r_i + r_j (flotilla run warns)
    return out


def speeds(r: Result) -> np.ndarray:
    """‖v‖ of every vehicle at every log step, shape (T, V): the velocity states, or a single
    integrator's (held) input; empty without either."""
    vel = list(r.velocity_indices)
    if vel:
        V = r.states[:, :, vel]
    elif r.meta.get("speed_is_input"):
        V = r.inputs
    else:
        return np.zeros((len(r.times), 0))
    return np.sqrt((V * V).sum(axis=2))


def limit_metrics(r: Result) -> dict[str, Any]:
    """With ``model.v_max`` (``meta["v_max"]``): ``speed_max`` (m/s) and the log steps × vehicles
    over ``v_max`` by more than :data:`LIMIT_TOL`, ``speed_violations``; with ``model.workspace``
    (``meta["workspace"]``): ``workspace_violations`` and ``workspace_excess`` (m). Nothing without
    them: every other run's metrics stay as they were."""
    out: dict[str, Any] = {}
    vmax = r.meta.get("v_max")
    sp = speeds(r) if vmax is not None else np.zeros((0, 0))
    if vmax is not None and sp.size:
        out["speed_max"] = float(sp.max())
        out["speed_violations"] = int(np.sum(sp > float(vmax) + LIMIT_TOL))
    box = r.meta.get("workspace")
    if box is not None:
        w = np.asarray(box, float)
        P = r.states[:, :, list(r.position_indices)]
        over = np.maximum(np.maximum(w[:, 0] - P, P - w[:, 1]), 0.0).max(axis=2)
        out["workspace_violations"] = int(np.sum(over > LIMIT_TOL))
        out["workspace_excess"] = float(over.max()) if over.size else 0.0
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
    "agent_stalled",
)


def network_metrics(r: Result) -> dict[str, Any]:
    """``network``: the network's counters; ``faults``: fault and fallback events by kind.

    ``faults`` also counts ``updates_down`` and ``updates_missed``: controller updates
    skipped because the process was down, or because its control missed the deadline.
    """
    kinds = Counter(str(e.get("kind")) for e in r.events)
    faults: dict[str, int] = {k: int(kinds.get(k, 0)) for k in FAULT_KINDS}
    # counted per vehicle of a batched group by the simulator (statuses are per controller)
    faults["updates_down"] = int(r.meta.get("updates_down", np.sum(r.statuses == "down")))
    faults["updates_missed"] = int(np.sum(r.statuses == "missed"))
    return {"network": dict(r.meta.get("network", {})), "faults": faults}
