"""Metrics of a run, computed from its :class:`~flotilla.sim.result.Result` alone."""

from __future__ import annotations

from typing import Any

import numpy as np

from flotilla.sim.result import Result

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
    """``∫ Σ_i (‖e_i‖²_Q + ‖u_i‖²_R) dt`` along the true trajectory (left Riemann sum at the plant step)."""
    Q = np.asarray(r.meta["Q"])
    Qr = np.asarray(r.meta["Q_rel"])
    R = np.asarray(r.meta["R"])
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


def lyapunov_check(r: Result) -> dict[str, Any]:
    """Updates where Σ J* rose by more than Lemma 2 of Wang et al. allows.

    Lemma 2: ``J*(t_{k+1}) − J*(t_k) ≤ −∫_{t_k}^{t_{k+1}} Σ L_i ds + ξ δ²`` with
    ``ξ = 2 T N max λ_max(Q) ρ_max κ``; ρ_max is taken a posteriori as the largest
    predicted error norm of the run. Updates whose horizon sees a phase change
    (new offsets or leader velocity) are excluded: the lemma assumes a fixed
    target. ``cost_increases`` counts every rise of Σ J* (no allowance).
    """
    J = np.nansum(r.costs, axis=1)
    stage = np.nansum(r.stage_costs, axis=1)
    dt = float(r.meta["update_period"])
    T = float(r.meta.get("horizon", 0.0))
    kappa = float(r.meta.get("kappa", 0.0))
    Q = np.asarray(r.meta["Q"])
    Qr = np.asarray(r.meta["Q_rel"])
    lam = max(np.linalg.eigvalsh(Q).max(), np.linalg.eigvalsh(Qr).max())
    rho = float(np.nanmax(r.error_norms)) if r.error_norms.size else 0.0
    n_veh = len(r.vehicles)
    xi = 2 * T * n_veh * lam * rho * kappa
    starts = [s for s in r.meta.get("phase_starts", [0.0]) if s > 0]
    increases = 0
    raw = 0
    checked = 0
    for k in range(len(J) - 1):
        t0, t1 = r.update_times[k], r.update_times[k + 1]
        if any(t0 - T - 1e-9 <= s <= t1 + T + 1e-9 for s in starts):
            continue
        checked += 1
        dJ = J[k + 1] - J[k]
        if dJ > 1e-9 * max(1.0, abs(J[k])):
            raw += 1
        if dJ > -stage[k] + xi * dt**2 + 1e-9 * max(1.0, abs(J[k])):
            increases += 1
    return {
        "lyapunov_increases": increases,
        "cost_increases": raw,
        "lyapunov_bound": {
            "form": "J*(k+1) - J*(k) <= -stage_cost(k) + xi*delta^2, xi = 2 T N lambda_max(Q) rho_max kappa",
            "xi": xi,
            "xi_delta2": xi * dt**2,
            "rho_max": rho,
            "updates_checked": checked,
        },
    }


#: controller family (``meta["family"]``) -> "module:function" adding that family's metrics.
#: The function takes the Result and returns a dict merged into (and overriding) the common ones.
FAMILY_METRICS: dict[str, str] = {
    "consensus": "flotilla.control.consensus:consensus_metrics",
    "wheeled": "flotilla.wheeled:wheeled_metrics",
    "fukushima": "flotilla.control.fukushima:fukushima_metrics",
}


def compute(r: Result) -> dict[str, Any]:
    """All metrics of a run (see ``docs/scenarios.md`` for their meaning and units)."""
    out = common(r)
    target = FAMILY_METRICS.get(str(r.meta.get("family", "")))
    if target is not None:
        import importlib

        module, func = target.split(":")
        out.update(getattr(importlib.import_module(module), func)(r))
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
    if r.meta.get("family") in ("drhc", "centralized"):
        out.update(lyapunov_check(r))
    out.update(network_metrics(r))
    from flotilla.collisions import avoidance_metrics

    out.update(avoidance_metrics(r))  # collisions on the log step, success, deadlocks
    return out


#: statuses of a controller that did not plan at an update (see flotilla.sim.simulator)
NOT_PLANNED = ("idle", "down", "missed")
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
    from collections import Counter

    kinds = Counter(str(e.get("kind")) for e in r.events)
    faults: dict[str, int] = {k: int(kinds.get(k, 0)) for k in FAULT_KINDS}
    faults["updates_down"] = int(np.sum(r.statuses == "down"))
    faults["updates_missed"] = int(np.sum(r.statuses == "missed"))
    return {"network": dict(r.meta.get("network", {})), "faults": faults}
