"""The receding-horizon family: DRHC (Wang et al. 2011) and the centralized MPC baseline.

``controller.type = "drhc"``: one :class:`~flotilla.control.drhc.controller.DRHCController` per
vehicle (relative or absolute prediction model), or, for many followers, one
:class:`~flotilla.control.drhc.batched.BatchedDRHC` for all of them; ``"centralized"``: one
:class:`~flotilla.control.drhc.centralized.CentralizedMPC` (condensed) or
:class:`~flotilla.control.drhc.centralized.SparseCentralizedMPC` for the whole fleet.
Integrator models (``model.type = "single_integrator"`` / ``"double_integrator"``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flotilla.control.base import Controller
from flotilla.control.drhc.batched import batchable, make_batch
from flotilla.control.drhc.centralized import CentralizedMPC, SparseCentralizedMPC
from flotilla.control.drhc.controller import DRHCController
from flotilla.control.drhc.fleet import avoiding_controllers
from flotilla.control.drhc.structure import DRHCSettings, DRHCStructure, build_structure
from flotilla.control.drhc.terms import make_layout, place_offsets
from flotilla.control.keepout.avoider import Avoider
from flotilla.control.keepout.settings import AvoidanceSettings
from flotilla.control.mpc.state_limits import StateLimits
from flotilla.errors import ScenarioError
from flotilla.families.base import Family, FleetParts, check_not_unicycle
from flotilla.families.common import integrator_model, integrator_states
from flotilla.formation.graph import LeaderFollowerGraph
from flotilla.formation.reference import OffsetSchedule, PiecewiseLinearReference, Reference
from flotilla.formation.spec import Formation
from flotilla.models.base import Array, LinearModel
from flotilla.scenario import (
    STRING_KEYS,
    AvoidanceSpec,
    ControllerSpec,
    Scenario,
    goal_route,
    keepout_mode,
    make_obstacles,
)
from flotilla.sim.result import Result

#: with ``controller.batch = "auto"``, followers are batched from this many on
BATCH_MIN = 64
#: with ``controller.formulation = "auto"``, the centralized MPC is sparse above this many vehicles
SPARSE_MIN = 20


def make_formation(sc: Scenario) -> Formation:
    """Graph, leader references and offset schedule of a scenario."""
    ids = tuple(v.id for v in sc.vehicles)
    graph = LeaderFollowerGraph(ids, {v.id: v.leader for v in sc.vehicles if v.leader is not None})
    phases = sc.formation.phases
    starts = tuple(p.start for p in phases)
    d = sc.model.dimension
    offsets: list[dict[str, Array]] = []
    current: dict[str, Array] = {
        v.id: np.asarray(v.offset, float) for v in sc.vehicles if v.offset is not None
    }
    for ph in phases:
        current = {**current, **{k: np.asarray(v, float) for k, v in ph.offsets.items()}}
        offsets.append(dict(current))
    refs: dict[str, Reference] = {}
    pos0 = {v.id: v.position for v in sc.vehicles}
    by_id = {v.id: v for v in sc.vehicles}
    for leader in graph.roots:
        spec = sc.leaders.get(leader)
        rows = goal_route(by_id[leader]) or (spec.waypoints if spec is not None else None)
        if rows is not None:
            w = np.asarray(rows, float)
            refs[leader] = PiecewiseLinearReference.from_waypoints(w[:, 0], w[:, 1:])
            continue
        vel = []
        v = [0.0] * d
        for ph in phases:
            v = ph.leader_velocity.get(leader, v)
            vel.append(v)
        start = spec.start if spec is not None and spec.start is not None else pos0[leader]
        refs[leader] = PiecewiseLinearReference.from_velocity_phases(start, starts, vel)
    return Formation(graph, refs, OffsetSchedule(starts, tuple(offsets)))


def drhc_settings(sc: Scenario) -> DRHCSettings:
    """DRHC settings from ``[controller]``."""
    c = sc.controller

    def diag(v: list[float] | None) -> Array | None:
        return None if v is None else np.diag(np.asarray(v, float))

    return DRHCSettings(
        update_period=c.update_period,
        horizon_steps=sc.horizon_steps,
        kappa=c.kappa if c.kappa is not None else 0.0,
        model=c.model,
        Q=diag(c.Q),
        Q_rel=diag(c.Q_rel),
        R=diag(c.R),
        terminal_cost=c.terminal_cost,
        P=diag(c.P),
        terminal_epsilon=c.terminal_set,
        u_max=c.u_max,
        padding=c.padding,
        compatibility=c.compatibility,
        preview=c.preview,
        solver=c.solver,
        limits=state_limits(sc),
        **string_settings(c),
    )


def state_limits(sc: Scenario) -> StateLimits | None:
    """``model.v_max`` and ``model.workspace`` as :class:`StateLimits` (None without either)."""
    m = sc.model
    if m.v_max is None and m.workspace is None:
        return None
    box = None if m.workspace is None else tuple((float(a), float(b)) for a, b in m.workspace)
    return StateLimits(v_max=m.v_max, workspace=box, u_max=sc.controller.u_max)


def limits_meta(sc: Scenario) -> dict[str, Any]:
    """What the limit metrics need (:func:`flotilla.metrics.limit_metrics`)."""
    out: dict[str, Any] = {}
    if sc.model.v_max is not None:
        out["v_max"] = sc.model.v_max
    if sc.model.workspace is not None:
        out["workspace"] = sc.model.workspace
    if sc.model.type == "single_integrator":
        out["speed_is_input"] = True
    return out


def string_settings(c: ControllerSpec) -> dict[str, Any]:
    """The string-stability keys of ``[controller]`` as DRHCSettings fields."""
    return {
        "topology": c.topology,
        "Q_leader": None if c.Q_leader is None else np.diag(np.asarray(c.Q_leader, float)),
        "move_weight": c.move_weight,
        "spacing": c.spacing,
        "headway": c.headway,
        "input_reference": c.input_reference,
    }


def avoidance_settings(sc: Scenario) -> AvoidanceSettings | None:
    """``[controller.avoidance]`` (soft obstacle keep-out by default when there are obstacles)."""
    a = sc.controller.avoidance
    if a is None:
        if not sc.obstacles or sc.controller.solver == "casadi" or sc.controller.terminal_set is not None:
            return None
        a = AvoidanceSpec.model_validate({"vehicles": False})
    mode: Any = keepout_mode(sc)
    if mode == "off":
        return None
    return AvoidanceSettings(
        mode=mode, vehicles=a.vehicles, obstacles=a.obstacles, margin=a.margin,
        sensing_radius=a.sensing_radius, max_neighbors=a.max_neighbors, penalty=a.penalty,
        between_samples=a.between_samples, rotation=float(np.deg2rad(a.rotation)),
        exact_steps=a.exact_steps, exact_neighbors=a.exact_neighbors, big_m=a.big_m,
        u_max=sc.controller.u_max, double_integrator=sc.model.type == "double_integrator",
        obstacle_rotation=float(np.deg2rad(a.obstacle_rotation)), stuck_time=a.stuck_time,
        yield_angle=float(np.deg2rad(a.yield_angle)), yield_share=a.yield_share,
        batch_solve=a.batch_solve, tangential_bias=a.tangential_bias, priority_share=a.priority_share,
        planes=a.planes,
        deadlock=a.deadlock or ("priority" if mode == "corridor" else "right_hand"),
    )


def keepout_meta(sc: Scenario) -> dict[str, Any]:
    """What the keep-out metrics need: radii, obstacles, and goals when every vehicle has one."""
    out: dict[str, Any] = {"radii": sc.radii}
    if sc.obstacles:
        out["obstacles"] = [o.model_dump(exclude_none=True) for o in sc.obstacles]
    a = avoidance_settings(sc)
    out["avoidance"] = None if a is None else a.mode
    goals = []
    for v in sc.vehicles:
        spec = sc.leaders.get(v.id)
        if v.goal is not None:
            goals.append(v.goal)
            continue
        if v.leader is not None or spec is None or spec.waypoints is None:
            return out
        goals.append(spec.waypoints[-1][1:])
    out["goals"] = goals
    return out


def make_avoiders(sc: Scenario) -> dict[str, Avoider] | None:
    """Each vehicle's keep-out rows (:mod:`flotilla.control.keepout`), or None without avoidance."""
    s = avoidance_settings(sc)
    if s is None:
        return None
    radii = {v.id: v.radius for v in sc.vehicles}
    obstacles = make_obstacles(sc)
    d, dt = sc.model.dimension, sc.controller.update_period
    return {v: Avoider(v, r, radii, obstacles, s, d, dt) for v, r in radii.items()}


def make_controllers(sc: Scenario, model: LinearModel, formation: Formation) -> list[Controller]:
    """One DRHC controller per vehicle (followers batched when many), or one centralized controller.

    With keep-out (:func:`avoidance_settings`), DRHC vehicles get their rows (one
    :class:`~flotilla.control.drhc.fleet.AvoidingFleet` for many), and the centralized MPC
    is the condensed one with joint rows (the sparse one, with the same rows in OSQP's
    matrix, for ``formulation = "sparse"`` or many vehicles).
    """
    settings = drhc_settings(sc)
    g = formation.graph
    keep = avoidance_settings(sc)
    if keep is not None and sc.controller.type == "drhc":
        if not make_layout(model, settings).paper:
            raise ScenarioError(
                "controller.avoidance",
                "keep-out rows are not combined with the string-stability options yet "
                "(controller.topology, move_weight, spacing, input_reference)",
            )
        avoiders = make_avoiders(sc)
        assert avoiders is not None
        batch = "never" if sc.sim.schedule == "sequential" else sc.controller.batch
        return avoiding_controllers(
            g, model, settings, formation.references, formation.offsets, avoiders, batch, BATCH_MIN
        )
    if sc.controller.type == "centralized" and keep is not None:
        solver = "osqp" if sc.controller.solver == "auto" else sc.controller.solver
        radii = {v.id: v.radius for v in sc.vehicles}
        form = sc.controller.formulation
        if form == "sparse" or (form == "auto" and len(g.vehicles) > SPARSE_MIN):
            return [
                SparseCentralizedMPC(
                    g, model, settings, formation.references, formation.offsets,
                    avoidance=(radii, make_obstacles(sc), keep),
                    row_solver="osqp" if sc.controller.solver == "osqp" else "clarabel",
                )
            ]
        return [
            CentralizedMPC(
                g, model, settings, formation.references, formation.offsets, solver,
                avoidance=(radii, make_obstacles(sc), keep),
            )
        ]
    if sc.controller.type == "centralized":
        form = sc.controller.formulation
        if form == "sparse" or (form == "auto" and len(g.vehicles) > SPARSE_MIN):
            return [SparseCentralizedMPC(g, model, settings, formation.references, formation.offsets)]
        solver = "osqp" if sc.controller.solver == "auto" else sc.controller.solver
        return [CentralizedMPC(g, model, settings, formation.references, formation.offsets, solver)]
    out: list[Controller] = []
    batch = sc.controller.batch
    followers = [(v, g.leader_of[v]) for v in g.vehicles if not g.is_leader(v)]
    if batch == "always" and not batchable(settings):
        raise ScenarioError("controller.batch", "'always' needs no terminal set, a QP solver and no preview")
    if sc.sim.schedule == "sequential" and batch == "auto":
        batch = "never"  # one vehicle per update: nothing to batch (a batch plans per member)
    roots, places = string_wiring(settings, g, formation)
    children: dict[str, list[str]] = {}
    if settings.topology == "bidirectional":
        for f, j in g.leader_of.items():
            children.setdefault(j, []).append(f)
    structures: dict[tuple[bool, int], DRHCStructure] = {}

    def structure(leader: bool, n_succ: int = 0) -> DRHCStructure:
        key = (leader, n_succ)
        if key not in structures:
            try:
                structures[key] = build_structure(model, settings, leader, n_succ)
            except ValueError as exc:
                raise ScenarioError("controller", str(exc)) from None
        return structures[key]

    leaders_out = [
        DRHCController(v, model, settings, reference=formation.references[v], structure=structure(True))
        for v in g.roots
    ]
    structure(False)  # validates the follower settings, followers or not
    if followers and batchable(settings) and (batch == "always" or (batch == "auto" and len(followers) >= BATCH_MIN)):
        groups: dict[int, list[tuple[str, str]]] = {}
        for v, j in followers:  # one batch per number of successors (one structure each)
            groups.setdefault(len(children.get(v, ())), []).append((v, j))
        out = list(leaders_out)
        for n_succ, group in sorted(groups.items()):
            out.append(
                make_batch(
                    group, model, settings, formation.offsets,
                    roots=None if roots is None else [roots[v] for v, _ in group],
                    place_offsets=places, structure=structure(False, n_succ),
                    successors=[children.get(v, []) for v, _ in group],
                )
            )
        return out
    by_id = {c.vehicle: c for c in leaders_out}
    for v in g.vehicles:
        if g.is_leader(v):
            out.append(by_id[v])
            continue
        kids = children.get(v, [])
        out.append(
            DRHCController(
                v, model, settings, leader=g.leader_of[v], offsets=formation.offsets,
                structure=structure(False, len(kids)),
                root=None if roots is None else roots[v], place_offsets=places, successors=kids,
            )
        )
    return out


def string_wiring(
    settings: DRHCSettings, g: LeaderFollowerGraph, formation: Formation
) -> tuple[dict[str, str] | None, OffsetSchedule | None]:
    """Root leader and place offsets of every follower (``topology = "predecessor-leader"``)."""
    if settings.topology != "predecessor-leader":
        return None, None
    lf = dict(g.leader_of)
    roots: dict[str, str] = {}
    for v in g.vehicles:  # iterative: deep chains would exceed the recursion limit
        if v in roots or v not in lf:
            continue
        path = []
        j = v
        while j in lf and j not in roots:
            path.append(j)
            j = lf[j]
        r = roots.get(j, j) if j in lf else j
        for u in path:
            roots[u] = r
    return roots, place_offsets(formation.offsets, lf)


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


def check_string(sc: Scenario) -> None:
    """The string-stability keys of ``[controller]``: only DRHC's relative model uses them."""
    c = sc.controller
    changed = [
        k for k in STRING_KEYS
        if k in c.model_fields_set and getattr(c, k) != ControllerSpec.model_fields[k].default
    ]
    if not changed:
        return
    key = f"controller.{changed[0]}"
    if c.type != "drhc":
        raise ScenarioError(key, f"not used by controller.type = {c.type!r} (DRHC only)")
    paper = (
        c.topology == "predecessor" and c.move_weight == 0 and c.spacing == "distance"
        and c.input_reference == "none"
    )
    if paper:
        return
    if c.model != "relative":
        raise ScenarioError(key, "needs controller.model = 'relative'")
    if c.preview:
        raise ScenarioError(key, "needs controller.preview = false")
    if c.solver == "casadi":
        raise ScenarioError(key, "needs a QP solver (not 'casadi')")
    if c.spacing == "headway" and c.headway <= 0:
        raise ScenarioError("controller.headway", "must be positive with controller.spacing = 'headway'")
    if c.spacing == "headway" and sc.model.type == "single_integrator":
        raise ScenarioError("controller.spacing", "a time headway needs velocities (model.type = 'double_integrator')")
    if c.input_reference == "leader" and c.topology != "predecessor-leader":
        raise ScenarioError("controller.input_reference", "'leader' needs controller.topology = 'predecessor-leader'")


class DRHCFamily(Family):
    """DRHC and the centralized baseline on integrators (leader-follower trees)."""

    name = "drhc"
    controller_types = ("drhc", "centralized")
    owns = ("vehicles.goal",)  # a leader's straight reference to its goal
    requires = ("horizon", "kappa")

    def check(self, sc: Scenario) -> None:
        """Unicycle keys are errors; the centralized MPC has no terminal set."""
        check_not_unicycle(sc)
        check_string(sc)
        if sc.controller.solver == "casadi":
            for key in ("v_max", "workspace"):
                if getattr(sc.model, key) is not None:
                    raise ScenarioError(f"model.{key}", "needs a QP solver (controller.solver is 'casadi')")
        if sc.controller.type == "centralized" and sc.controller.terminal_set is not None:
            raise ScenarioError(
                "controller.terminal_set", "not supported by the centralized controller"
            )

    def parts(self, sc: Scenario) -> FleetParts:
        """Integrators, the leader-follower formation, DRHC or centralized controllers."""
        model = integrator_model(sc)
        formation = make_formation(sc)
        settings = drhc_settings(sc)
        c = sc.controller
        g = formation.graph
        return FleetParts(
            model=model,
            errors=formation,
            vehicles=g.vehicles,
            x0=integrator_states(sc, model),
            controllers=make_controllers(sc, model, formation),
            pairs=[(f, j) for f, j in g.pairs],
            leaders=list(g.roots),
            Q=settings.Q,
            Q_rel=settings.Q_rel,
            R=settings.R,
            meta={
                "model": c.model,
                "kappa": c.kappa,
                "horizon": c.horizon,
                "phase_starts": list(formation.offsets.starts),
                "string_scheme": {k: v for k, v in string_settings(c).items() if k != "Q_leader"},
                **keepout_meta(sc),
                **limits_meta(sc),
            },
            family=c.type,
        )

    def metrics(self, r: Result) -> dict[str, Any]:
        """The Lyapunov check of Lemma 2 (Wang et al.), noted when the run's scheme is not the paper's."""
        out = lyapunov_check(r)
        scheme = r.meta.get("string_scheme")
        if scheme and (scheme.get("topology") != "predecessor" or scheme.get("move_weight")
                       or scheme.get("spacing") != "distance" or scheme.get("input_reference") != "none"):
            out["lyapunov_bound"]["note"] = "Lemma 2 is proved for the paper's scheme; this run uses other cost terms"
        return out


FAMILY = DRHCFamily()

__all__ = [
    "BATCH_MIN",
    "FAMILY",
    "SPARSE_MIN",
    "DRHCFamily",
    "avoidance_settings",
    "check_string",
    "drhc_settings",
    "keepout_meta",
    "limits_meta",
    "lyapunov_check",
    "make_avoiders",
    "make_controllers",
    "make_formation",
    "state_limits",
    "string_settings",
    "string_wiring",
]
