"""The fukushima family (Fukushima, Kon & Matsuno 2005): followers of a virtual leader, MIQP collision avoidance.

``controller.type = "fukushima"``: unicycles, one
:class:`~flotilla.control.fukushima.controller.FukushimaFollower` per vehicle, usually with
``sim.schedule = "sequential"``; Assumption 1 is checked before a run.
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flotilla.control.base import Controller
from flotilla.control.fukushima.controller import (
    ASSUMPTION_1,
    COLLISION_TOL,
    FukushimaFollower,
    FukushimaFormation,
    VirtualLeader,
    assumption1,
    pair_distances_inf,
)
from flotilla.control.fukushima.settings import FukushimaSettings
from flotilla.errors import ScenarioError
from flotilla.families.base import DRHC_KEYS, Family, FleetParts, check_path, controller_keys_unused
from flotilla.families.common import make_path
from flotilla.models.base import Array
from flotilla.models.offset_point import OffsetPoint, error_model
from flotilla.models.unicycle import Unicycle
from flotilla.scenario import FukushimaLeaderSpec, Scenario, check_finite
from flotilla.sim.result import Result
from flotilla.sim.simulator import NOT_PLANNED


def leader_of_spec(spec: FukushimaLeaderSpec) -> VirtualLeader:
    """The :class:`VirtualLeader` of a ``[controller.fukushima.leader]`` table."""
    path = None
    reverse = False
    if spec.path is not None:
        path = make_path(spec.path)
        reverse = bool(spec.path.reverse)
    return VirtualLeader(
        (float(spec.position[0]), float(spec.position[1])), float(spec.heading), path, reverse
    )


def fukushima_settings(sc: Scenario, **overrides: Any) -> FukushimaSettings:
    """:class:`FukushimaSettings` from ``[controller.fukushima]`` (fields replaced by ``overrides``)."""
    f = sc.controller.fukushima
    assert f is not None  # guaranteed by scenario.check
    kw: dict[str, Any] = {
        "update_period": sc.controller.update_period,
        "horizon": f.horizon,
        "lam": f.lam,
        "eta": f.eta,
        "terminal_bound": f.terminal_bound,
        "psi": f.psi,
        "big_m": f.big_m,
        "d": f.d,
        "R": np.diag(np.asarray(f.R, float)),
        "w_max": f.w_max,
        "collision": f.collision,
        "encoding": f.encoding,
        "solver": f.solver,
        "hold": f.hold,
    }
    kw.update(overrides)
    return FukushimaSettings(**kw)


def fukushima_parts(sc: Scenario, record: bool = False, **overrides: Any) -> FleetParts:
    """The parts of a fukushima-family scenario.

    Parameters
    ----------
    sc : Scenario
    record : bool
        Controllers keep their local problems' data (for the benchmark).
    **overrides
        Replace fields of :class:`~flotilla.control.fukushima.settings.FukushimaSettings`
        (e.g. ``solver="scip"``).
    """
    spec = sc.controller.fukushima
    assert spec is not None  # guaranteed by scenario.check
    settings = fukushima_settings(sc, **overrides)
    leader = leader_of_spec(spec.leader)
    ids = tuple(v.id for v in sc.vehicles)
    offsets = {v: (float(spec.offsets[v][0]), float(spec.offsets[v][1])) for v in ids}
    L = settings.horizon + len(ids)
    controllers: list[Controller] = [
        FukushimaFollower(v, [o for o in ids if o != v], settings, leader, offsets[v], L, record)
        for v in ids
    ]
    model = Unicycle()
    x0 = np.zeros((len(ids), 3))
    for k, v in enumerate(sc.vehicles):
        x0[k, :2] = v.position
        x0[k, 2] = leader.state(0.0)[2] if v.heading is None else v.heading
    formation = FukushimaFormation(ids, leader, offsets, settings.d)
    dt = sc.controller.update_period
    n_upd = max(int(round(sc.duration / dt)), 1)
    headings = leader.headings(dt * np.arange(n_upd + L + 1))
    a1 = assumption1(offsets, settings.psi, settings.eta_terminal, headings)
    meta_warnings = []
    bad = [r for r in a1 if not r["holds"]]
    if bad and settings.collision:
        r = bad[0]
        text = (
            f"Assumption 1 ({ASSUMPTION_1}) fails for followers {r['pair'][0]!r} and "
            f"{r['pair'][1]!r}: {r['lhs']:.4g} > {r['rhs']:.4g}; running anyway "
            "(controller.fukushima.allow_unsafe = true): Theorem 1 does not apply"
        )
        warnings.warn(text, UserWarning, stacklevel=3)
        meta_warnings.append(text)
    meta: dict[str, Any] = {
        "settings": spec.model_dump(exclude={"leader", "offsets"}),
        "leader": spec.leader.model_dump(),
        "offsets": {v: list(o) for v, o in offsets.items()},
        "plan_length": L,
        "assumption1": {"condition": ASSUMPTION_1, "pairs": a1, "holds": not bad},
        "warnings": meta_warnings,
    }
    return FleetParts(
        model=model,
        errors=formation,
        vehicles=ids,
        x0=x0,
        controllers=controllers,
        pairs=[(v, "leader") for v in ids],
        # closed_loop_cost: ∫ Σ ‖z_i − z_i^r‖² + ‖(v, ω)‖² (the offset-point error, not the heading)
        Q=np.diag([1.0, 1.0, 0.0]),
        Q_rel=np.diag([1.0, 1.0, 0.0]),
        R=np.eye(2),
        meta=meta,
    )


# -- metrics (from a saved Result alone) ---------------------------------------------------------
def leader_from_meta(meta: Mapping[str, Any]) -> VirtualLeader:
    """The virtual leader of a run, from its ``meta["leader"]``."""
    return leader_of_spec(FukushimaLeaderSpec.model_validate(meta["leader"]))


def _substeps(r: Result) -> int:
    h = float(r.times[1] - r.times[0]) if len(r.times) > 1 else float(r.meta["update_period"])
    return max(int(round(float(r.meta["update_period"]) / h)), 1)


def offset_points(r: Result) -> Array:
    """Offset points of every vehicle at the log times, shape (T, V, 2), m."""
    return OffsetPoint(float(r.meta["settings"]["d"])).point(r.states)


def continuous_offset_points(r: Result, refine: int = 10) -> tuple[Array, Array]:
    """Offset points between the log times, on the exact arcs of the held inputs.

    The plant holds ``(v, ω)`` over each plant step, so each vehicle moves on a circular
    arc (and so does its offset point); this evaluates it at ``refine`` points per step.

    Returns
    -------
    times : ndarray, shape (T',)
        s.
    points : ndarray, shape (T', V, 2)
        m.
    """
    d = float(r.meta["settings"]["d"])
    X, U = r.states[:-1], r.inputs[:-1]  # (T−1, V, 3), (T−1, V, 2)
    h = np.diff(r.times)  # (T−1,)
    s = np.arange(refine) / refine  # fractions of the step
    tau = h[:, None] * s[None, :]  # (T−1, S)
    th = X[:, None, :, 2]
    v, om = U[:, None, :, 0], U[:, None, :, 1]
    half = 0.5 * om * tau[:, :, None]
    sinc = np.where(np.abs(half) < 1e-8, 1.0, np.sin(half) / np.where(half == 0, 1.0, half))
    chord = v * tau[:, :, None] * sinc
    x = X[:, None, :, 0] + chord * np.cos(th + half)
    y = X[:, None, :, 1] + chord * np.sin(th + half)
    thn = th + om * tau[:, :, None]
    P = np.stack([x + d * np.cos(thn), y + d * np.sin(thn)], axis=-1)  # (T−1, S, V, 2)
    V = r.states.shape[1]
    pts = np.concatenate([P.reshape(-1, V, 2), OffsetPoint(d).point(r.states[-1:])], axis=0)
    times = np.concatenate([(r.times[:-1, None] + tau).ravel(), r.times[-1:]])
    return times, pts


def realized_w(r: Result) -> Array:
    """The ``w`` the followers realized over each update interval, shape (K, V, 2), m/s.

    From the true offset-point errors at the update times, ``w_k = (e_{k+1} − a e_k)/b``
    (the exact ZOH of ``ė = −λe + w``): with ``hold = "exact"`` it is the commanded ``w``
    on the nominal plant.
    """
    S = _substeps(r)
    st = r.meta["settings"]
    a, b = error_model(float(st["lam"]), float(r.meta["update_period"]))
    E = r.errors[::S, :, :2]
    return np.asarray((E[1:] - a * E[:-1]) / b)


def _initial_updates(r: Result) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Masks (K, C) of each controller's first solve and of its later solves.

    The first update a controller plans at is its initialization (no solve), the second
    its initial optimization, every later one counts for Theorem 1.
    """
    planned = ~np.isin(r.statuses, NOT_PLANNED)
    order = np.cumsum(planned, axis=0) * planned  # 1 at the first planned update, 2, ...
    return order == 2, order >= 3


def fukushima_metrics(r: Result) -> dict[str, Any]:
    """Metrics of the fukushima family (see ``docs/scenarios.md``)."""
    st = r.meta["settings"]
    psi = float(st["psi"])
    S = _substeps(r)
    Z = offset_points(r)
    Ds, _ = pair_distances_inf(Z[::S])
    _, Zc = continuous_offset_points(r)
    Dc, _ = pair_distances_inf(Zc)
    first, later = _initial_updates(r)
    infeasible = r.statuses == "infeasible"
    fe = r.errors[:, :, :2]
    w = realized_w(r)
    out: dict[str, Any] = {
        "min_pair_distance_inf": {
            "samples": float(Ds.min()) if Ds.size else None,
            "continuous": float(Dc.min()) if Dc.size else None,
        },
        "collision_violations": int(np.sum(Ds < psi - COLLISION_TOL)),
        "collision_violations_continuous": int(np.sum(Dc < psi - COLLISION_TOL)),
        "infeasible": int(np.sum(infeasible & later)),
        "infeasible_initial": int(np.sum(infeasible & first)),
        "formation_error_final": float(np.linalg.norm(fe[-1], axis=1).max()),
        "formation_error_final_inf": float(np.abs(fe[-1]).max()),
        "error_inf_max_after_init": float(np.abs(r.errors[::S][2 * len(r.vehicles) :, :, :2]).max())
        if len(r.errors[::S]) > 2 * len(r.vehicles)
        else None,
        "w_abs_max": float(np.abs(w).max()) if w.size else 0.0,
        "assumption1": bool(r.meta.get("assumption1", {}).get("holds", True)),
        "miqp_solves": int(np.sum(first | later)),
    }
    out.update(_cost_decrease(r, first | later))
    return out


def _cost_decrease(r: Result, solved: NDArray[np.bool_]) -> dict[str, Any]:
    """Solves at which a follower's J* rose above what its shifted plan would cost.

    The shifted plan with ``w = 0`` appended is feasible (Theorem 1) and costs the
    previous ``J*`` minus the intervals that have elapsed, so
    ``J*(k') ≤ J*(k) − ℓ(k)`` (ℓ the first interval's cost) between two consecutive
    successful solves of the same follower, up to the solver's tolerance.
    """
    J, st = r.costs, r.stage_costs
    ok = solved & np.isin(r.statuses, ("optimal", "inaccurate"))
    inc = raw = checked = 0
    for c in range(J.shape[1]):
        ks = np.flatnonzero(ok[:, c])
        for k0, k1 in itertools.pairwise(ks):
            a, b = J[k0, c], J[k1, c]
            tol = 1e-7 * max(1.0, abs(a))
            checked += 1
            raw += int(b - a > tol)
            inc += int(b - a > -st[k0, c] + tol)
    return {
        "lyapunov_increases": inc,
        "cost_increases": raw,
        "lyapunov_bound": {
            "form": "J*(k') - J*(k) <= -stage_cost(k), consecutive solves of each follower",
            "updates_checked": checked,
        },
    }




def check_fukushima(sc: Scenario) -> None:
    """Checks of the fukushima family, Assumption 1 included (unless ``allow_unsafe``)."""
    c = sc.controller
    spec = c.fukushima
    key = "controller.fukushima"
    if spec is None:
        raise ScenarioError(key, "required table is missing (controller.type = 'fukushima')")
    if sc.model.type != "unicycle" or sc.model.dimension != 2:
        raise ScenarioError(
            "model", "the fukushima family needs model.type = 'unicycle', model.dimension = 2"
        )
    for name in ("v_max", "omega_max", "workspace"):
        if getattr(sc.model, name) is not None:
            raise ScenarioError(
                f"model.{name}",
                "not used by the fukushima family ((v, ω) follow from w; bound w with controller.fukushima.w_max)",
            )
    controller_keys_unused(sc, DRHC_KEYS, f"see [{key}]")
    if sc.leaders:
        raise ScenarioError(
            f"leaders.{next(iter(sc.leaders))}", f"the leader is virtual: set it in [{key}.leader]"
        )
    for k, ph in enumerate(sc.formation.phases):
        if ph.offsets or ph.leader_velocity or k:
            raise ScenarioError(
                f"formation.phases[{k}]", f"not used by the fukushima family (offsets: {key}.offsets)"
            )
    ids = [v.id for v in sc.vehicles]
    for i, v in enumerate(sc.vehicles):
        if v.leader is not None:
            raise ScenarioError(
                f"vehicles[{i}].leader", f"the leader is virtual ([{key}.leader]); remove the key"
            )
        if v.velocity is not None:
            raise ScenarioError(f"vehicles[{i}].velocity", "a unicycle has no velocity state")
        if v.heading is not None and not math.isfinite(v.heading):
            raise ScenarioError(f"vehicles[{i}].heading", "must be finite")
        if v.id not in spec.offsets:
            raise ScenarioError(
                f"{key}.offsets.{v.id}", f"follower {v.id!r} needs its offset (r, l) in the leader's frame"
            )
    for vid, off in spec.offsets.items():
        if vid not in ids:
            raise ScenarioError(f"{key}.offsets.{vid}", f"vehicle {vid!r} does not exist")
        if len(off) != 2:
            raise ScenarioError(f"{key}.offsets.{vid}", f"needs 2 values, got {len(off)}")
        check_finite(f"{key}.offsets.{vid}", off)
    if not (math.isfinite(spec.d) and spec.d != 0.0):
        raise ScenarioError(f"{key}.d", f"must be finite and non-zero (G(θ) is singular at d = 0), got {spec.d}")
    if len(spec.R) != 2 or any(not (x > 0 and math.isfinite(x)) for x in spec.R):
        raise ScenarioError(f"{key}.R", "needs 2 positive finite diagonal entries")
    for name in ("lam", "eta", "psi", "big_m", "terminal_bound", "w_max"):
        val = getattr(spec, name)
        if val is not None and not math.isfinite(val):
            raise ScenarioError(f"{key}.{name}", f"must be finite, got {val}")
    eta_t = spec.eta if spec.terminal_bound is None else spec.terminal_bound
    if eta_t > spec.eta:
        raise ScenarioError(f"{key}.terminal_bound", f"must not exceed eta ({spec.eta} m), got {eta_t}")
    ld = spec.leader
    if len(ld.position) != 2:
        raise ScenarioError(f"{key}.leader.position", f"needs 2 values, got {len(ld.position)}")
    check_finite(f"{key}.leader.position", ld.position)
    check_finite(f"{key}.leader.heading", [ld.heading])
    if ld.path is not None:
        check_path(f"{key}.leader.path", ld.path, sc.duration)
    if spec.solver == "enumerate" and spec.collision:
        groups = spec.horizon * (len(ids) - 1) * (4 if spec.encoding == "paper" else 2)
        if groups > 16:
            raise ScenarioError(
                f"{key}.solver",
                f"'enumerate' would solve 2^{groups} QPs per update (the oracle is for short horizons and few followers)",
            )
    leader = leader_of_spec(ld)
    n_upd = max(int(round(sc.duration / c.update_period)), 1)
    times = c.update_period * np.arange(n_upd + spec.horizon + len(ids) + 1)
    headings = leader.headings(times)
    offsets = {vid: spec.offsets[vid] for vid in ids}
    # a disjunct that is switched off must never bind: Ψ above any |Δ| that can occur
    e0 = 0.0
    for v in sc.vehicles:
        th = leader.heading if v.heading is None else v.heading
        z = np.asarray(v.position, float) + spec.d * np.array([math.cos(th), math.sin(th)])
        zr, _ = leader.reference(np.zeros(1), spec.offsets[v.id])
        e0 = max(e0, float(np.abs(z - zr[0]).max()))
    spread = max(
        (float(np.hypot(*(np.asarray(offsets[a], float) - np.asarray(offsets[b], float))))
         for a in ids for b in ids), default=0.0,
    )  # fmt: skip
    need = spec.psi + spread + 2.0 * max(spec.eta, e0)
    if spec.collision and spec.big_m < need:
        raise ScenarioError(
            f"{key}.big_m",
            f"must be at least ψ + max‖μ_i − μ_j‖₂ + 2 max(η, ‖e(0)‖∞) = {need:.4g} m so that a switched-off disjunct never binds, got {spec.big_m}",
        )
    if spec.allow_unsafe or not spec.collision:
        return
    for r in assumption1(offsets, spec.psi, eta_t, headings):
        if not r["holds"]:
            i, j = r["pair"]
            raise ScenarioError(
                key,
                f"Assumption 1 ({ASSUMPTION_1}) fails for followers {i!r} and {j!r}: "
                f"{r['lhs']:.4g} > {r['rhs']:.4g} (η_T = {eta_t:g} m, ψ = {spec.psi:g} m); "
                f"set {key}.allow_unsafe = true to run anyway",
            )


class FukushimaFamily(Family):
    """Followers of a virtual leader with MIQP collision avoidance."""

    name = "fukushima"
    controller_types = ("fukushima",)
    owns = ("controller.fukushima",)

    def check(self, sc: Scenario) -> None:
        """:func:`check_fukushima`."""
        check_fukushima(sc)

    def parts(self, sc: Scenario) -> FleetParts:
        """:func:`fukushima_parts`."""
        return fukushima_parts(sc)

    def metrics(self, r: Result) -> dict[str, Any]:
        """:func:`fukushima_metrics`."""
        return fukushima_metrics(r)


FAMILY = FukushimaFamily()

__all__ = [
    "FAMILY",
    "FukushimaFamily",
    "check_fukushima",
    "continuous_offset_points",
    "fukushima_metrics",
    "fukushima_parts",
    "fukushima_settings",
    "leader_from_meta",
    "leader_of_spec",
    "offset_points",
    "realized_w",
]
