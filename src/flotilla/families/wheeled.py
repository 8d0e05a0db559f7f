"""The wheeled family: unicycles with FL + linear MPC (Kamel & Zhang 2015) or the NMPC baseline.

``controller.type = "fblin_mpc"`` (feedback linearization + linear MPC, optionally
with potential-field obstacle avoidance) or ``"nmpc"`` (the nonlinear MPC baseline,
CasADi/IPOPT). Its metrics need nothing but a saved
:class:`~flotilla.sim.result.Result` (everything they use is in ``meta``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from flotilla.control.base import Controller
from flotilla.control.keepout.settings import AvoidanceSettings
from flotilla.control.wheeled.apf import APFSettings
from flotilla.control.wheeled.fblin_mpc import FBLinMPCController, FBLinMPCSettings
from flotilla.control.wheeled.nmpc import NMPCController, NMPCSettings
from flotilla.errors import ScenarioError
from flotilla.families.base import DRHC_KEYS, Family, FleetParts, check_path, controller_keys_unused
from flotilla.families.common import make_path
from flotilla.formation.leader_frame import LeaderFrameFormation, OffsetPhases
from flotilla.formation.paths import Path
from flotilla.models.unicycle import Unicycle
from flotilla.scenario import FBLinSpec, NMPCSpec, Scenario, make_obstacles
from flotilla.sim.result import Result
from flotilla.world import Box
from flotilla.world import Circle as CircleObstacle


def make_model(sc: Scenario) -> Unicycle:
    """The unicycle of a scenario, with its input limits."""
    m = sc.model
    return Unicycle(
        m.v_max if m.v_max is not None else math.inf,
        m.omega_max if m.omega_max is not None else math.inf,
    )


def make_formation(sc: Scenario) -> LeaderFrameFormation:
    """Leaders' paths, followers' offset phases, and the error model of a scenario."""
    ids = tuple(v.id for v in sc.vehicles)
    leader_of = {v.id: v.leader for v in sc.vehicles if v.leader is not None}
    paths: dict[str, Path] = {}
    reverse: dict[str, bool] = {}
    for vid, spec in sc.leaders.items():
        if spec.path is not None:
            paths[vid] = make_path(spec.path)
            reverse[vid] = bool(spec.path.reverse)
    phases = sc.formation.phases
    starts = tuple(p.start for p in phases)
    current: dict[str, tuple[float, float]] = {}
    per_phase: list[dict[str, tuple[float, float]]] = []
    for ph in phases:
        current = {**current, **{k: (float(v[0]), float(v[1])) for k, v in ph.offsets.items()}}
        per_phase.append(dict(current))
    offsets = {f: OffsetPhases(starts, tuple(pp[f] for pp in per_phase)) for f in leader_of}
    return LeaderFrameFormation(
        ids, leader_of, paths, offsets, sc.formation.frame == "leader", reverse
    )


def fblin_settings(sc: Scenario, follower: bool) -> FBLinMPCSettings:
    """The linear-MPC settings of a leader or a follower from ``[controller.fblin]``."""
    fb = sc.controller.fblin if sc.controller.fblin is not None else FBLinSpec.model_validate({})
    Q = fb.Q_follower if follower and fb.Q_follower is not None else fb.Q
    R = fb.R_follower if follower and fb.R_follower is not None else fb.R
    return FBLinMPCSettings(
        update_period=sc.controller.update_period,
        prediction_horizon=fb.prediction_horizon,
        control_horizon=fb.control_horizon,
        Q=np.diag(np.asarray(Q, float)),
        R=np.diag(np.asarray(R, float)),
        u_max=fb.u_max,
        discretization=fb.discretization,
        terminal=fb.terminal,
        xi_min=fb.xi_min,
        drive=fb.drive,
        solver=fb.solver,
        interior_shortcut=fb.interior_shortcut,
        apf=apf_settings(sc),
    )


def apf_settings(sc: Scenario) -> APFSettings | None:
    """``[controller.apf]`` as settings (None when absent)."""
    a = sc.controller.apf
    if a is None:
        return None
    return APFSettings(
        a.d_max, a.d_min, a.F_max, a.s, a.inertia, a.damping, a.stiffness, a.gain_v, a.gain_omega
    )


def make_controllers(
    sc: Scenario, model: Unicycle, formation: LeaderFrameFormation
) -> list[Controller]:
    """One controller per vehicle."""
    out: list[Controller] = []
    obstacles = make_obstacles(sc)
    if sc.controller.type == "nmpc":
        nm = sc.controller.nmpc if sc.controller.nmpc is not None else NMPCSpec.model_validate({})
        ns = NMPCSettings(
            update_period=sc.controller.update_period,
            prediction_horizon=nm.prediction_horizon,
            control_horizon=nm.control_horizon,
            Q_position=np.asarray(nm.Q_position, float),
            Q_velocity=np.asarray(nm.Q_velocity, float),
            R=np.asarray(nm.R, float),
            substeps=nm.substeps,
            tol=nm.tol,
        )
        for v in formation.vehicles:
            out.append(
                NMPCController(v, model, ns, formation.paths[v], formation.reverse.get(v, False))
            )
        return out
    keepout = _keepout(sc)
    others = None if keepout is None or not keepout[1].vehicles else keepout[0]
    for v in formation.vehicles:
        leader = formation.leader_of.get(v)
        settings = fblin_settings(sc, follower=leader is not None)
        ko = None if keepout is None else (keepout[0][v], keepout[1])
        if leader is None:
            out.append(
                FBLinMPCController(
                    v,
                    model,
                    settings,
                    path=formation.paths[v],
                    reverse=formation.reverse.get(v, False),
                    obstacles=obstacles,
                    keepout=ko,
                    others=others,
                )
            )
        else:
            out.append(
                FBLinMPCController(
                    v,
                    model,
                    settings,
                    leader=leader,
                    offsets=formation.offsets[v],
                    leader_frame=formation.leader_frame,
                    obstacles=obstacles,
                    keepout=ko,
                    others=others,
                )
            )
    return out


def initial_states(sc: Scenario, formation: LeaderFrameFormation) -> np.ndarray:
    """Initial poses, shape (n_vehicles, 3).

    A vehicle without ``heading`` starts along its path's reference heading (a
    leader) or with its leader's initial heading (a follower).
    """
    spec = {v.id: v for v in sc.vehicles}
    x0 = np.zeros((len(sc.vehicles), 3))
    heading: dict[str, float] = {}

    def head(vid: str) -> float:
        if vid in heading:
            return heading[vid]
        v = spec[vid]
        if v.heading is not None:
            h = float(v.heading)
        elif vid in formation.leader_of:
            h = head(formation.leader_of[vid])
        else:
            h = float(
                formation.paths[vid].pose(np.array([0.0]), formation.reverse.get(vid, False))[0, 2]
            )
        heading[vid] = h
        return h

    for k, v in enumerate(sc.vehicles):
        x0[k, :2] = v.position
        x0[k, 2] = head(v.id)
    return x0


def _obstacles_meta(sc: Scenario) -> list[dict[str, Any]]:
    out = []
    for ob in sc.obstacles:
        d: dict[str, Any] = {"shape": ob.shape, "center": list(ob.center)}
        if ob.radius is not None:
            d["radius"] = ob.radius
        if ob.size is not None:
            d["size"] = list(ob.size)
        out.append(d)
    return out


def _keepout(sc: Any) -> tuple[dict[str, float], Any] | None:
    """``[controller.avoidance]`` of the FL-MPC: obstacle and robot rows on its linear error model.

    Each robot's radius is ``model.body_radius`` when set, else its ``radius``. The robots keep
    out of each other with buffered Voronoi cells of their measured positions
    (:class:`~flotilla.control.wheeled.fblin_mpc.FBLinMPCController`, "Keep-out").
    """
    a = sc.controller.avoidance
    if a is None or a.mode == "off" or not (a.obstacles or a.vehicles) or sc.controller.type != "fblin_mpc":
        return None
    fb = sc.controller.fblin
    u_max = None if fb is None else fb.u_max
    ks = AvoidanceSettings(
        mode="hard" if a.mode == "hard" else "soft", vehicles=a.vehicles, obstacles=a.obstacles,
        margin=a.margin, sensing_radius=a.sensing_radius, max_neighbors=a.max_neighbors,
        penalty=a.penalty, between_samples=a.between_samples,
        rotation=float(np.deg2rad(a.rotation)), priority_share=a.priority_share, planes="voronoi",
        obstacle_rotation=float(np.deg2rad(a.obstacle_rotation)), u_max=u_max,
    )
    r = float(sc.model.body_radius)
    return {v.id: (r if r > 0 else v.radius) for v in sc.vehicles}, ks


def wheeled_parts(sc: Scenario) -> FleetParts:
    """Unicycles, the leader-frame formation, one controller per vehicle."""
    model = make_model(sc)
    formation = make_formation(sc)
    controllers = make_controllers(sc, model, formation)
    ids = formation.vehicles
    c = sc.controller
    if c.type == "nmpc":
        nm = c.nmpc if c.nmpc is not None else NMPCSpec.model_validate({})
        Wl = np.diag([*nm.Q_position, 0.0])
        Wf = Wl
        settings_meta: dict[str, Any] = nm.model_dump()
    else:
        fb = c.fblin if c.fblin is not None else FBLinSpec.model_validate({})
        Wl = np.diag([fb.Q[0], fb.Q[1], 0.0])
        Qf = fb.Q_follower if fb.Q_follower is not None else fb.Q
        Wf = np.diag([Qf[0], Qf[1], 0.0])
        settings_meta = fb.model_dump()
    pairs = [(f, j) for f, j in formation.leader_of.items()]
    pairs.sort(key=lambda p: ids.index(p[0]))
    meta: dict[str, Any] = {
        "frame": sc.formation.frame,
        "offsets": {
            f: [[float(t), *o] for t, o in zip(ph.starts, ph.offsets)]
            for f, ph in formation.offsets.items()
        },
        "paths": {
            vid: spec.path.model_dump() for vid, spec in sc.leaders.items() if spec.path is not None
        },
        "obstacles": _obstacles_meta(sc),
        "body_radius": sc.model.body_radius,
        "v_max": model.v_max if math.isfinite(model.v_max) else None,
        "omega_max": model.omega_max if math.isfinite(model.omega_max) else None,
        "settings": settings_meta,
        "apf": c.apf.model_dump() if c.apf is not None else None,
        "settle_time": 0.5 * sc.duration,
    }
    return FleetParts(
        model=model,
        errors=formation,
        vehicles=tuple(ids),
        x0=initial_states(sc, formation),
        controllers=controllers,
        pairs=pairs,
        leaders=[v for v in ids if v not in formation.leader_of],
        # position weights only: the common closed_loop_cost integrates the position error with them
        Q=Wl,
        Q_rel=Wf,
        R=np.zeros((2, 2)),
        meta=meta,
    )


# -- metrics ------------------------------------------------------------------------------
def _obstacles_from_meta(meta: dict[str, Any]) -> list[Any]:
    out: list[Any] = []
    for ob in meta.get("obstacles", []):
        c = np.asarray(ob["center"], float)
        if ob["shape"] == "circle":
            out.append(CircleObstacle(c, float(ob["radius"])))
        else:
            out.append(Box(c, np.asarray(ob["size"], float)))
    return out


def follower_distances(r: Result) -> np.ndarray:
    """``‖p_f − p_l‖`` of every leader-follower pair over time (m), shape (T, n_pairs)."""
    index = {v: k for k, v in enumerate(r.vehicles)}
    pairs = r.meta.get("pairs", [])
    if not pairs:
        return np.zeros((len(r.times), 0))
    P = r.states[:, :, :2]
    return np.stack(
        [np.linalg.norm(P[:, index[f]] - P[:, index[j]], axis=1) for f, j in pairs], axis=1
    )


def obstacle_clearance(r: Result) -> np.ndarray:
    """Distance from each body to the nearest obstacle boundary (m), shape (T, V).

    Centre distance minus ``meta["body_radius"]``; negative means a collision;
    ``inf`` without obstacles.
    """
    obstacles = _obstacles_from_meta(r.meta)
    T, V = r.states.shape[:2]
    if not obstacles:
        return np.full((T, V), np.inf)
    P = r.states[:, :, :2]
    d = np.min(np.stack([o.distance(P) for o in obstacles]), axis=0)
    return d - float(r.meta.get("body_radius", 0.0))


def _lyapunov(r: Result) -> dict[str, Any]:
    """How often a controller's J* rose; the theorem's count is left out on the plant.

    With the terminal weight and set, the *nominal* closed loop satisfies
    ``J*(k+1) − J*(k) ≤ −ℓ(k)`` (ℓ the first interval's cost); the tests check that
    on the nominal error model. On the plant (input hold, guard, potential field,
    leader motion) the premise fails and a count of "violations" fired on nearly
    every update of plain tracking, so it is not reported: only ``cost_increases``.
    """
    J = r.costs
    raw = checked = 0
    for c in range(J.shape[1]):
        for k in range(J.shape[0] - 1):
            a, b = J[k, c], J[k + 1, c]
            if not (math.isfinite(a) and math.isfinite(b)):
                continue
            checked += 1
            raw += int(b - a > 1e-9 * max(1.0, abs(a)))
    return {
        "cost_increases": raw,
        "lyapunov_bound": {
            "form": "J*(k+1) - J*(k) <= -stage_cost(k) holds on the nominal model only; not counted on the plant",
            "updates_checked": checked,
        },
    }


def wheeled_metrics(r: Result) -> dict[str, Any]:
    """Metrics of the wheeled family (see ``docs/scenarios.md``)."""
    leaders = [k for k, v in enumerate(r.vehicles) if v in set(r.meta.get("leaders", []))]
    t = r.times
    settled = t >= float(r.meta.get("settle_time", 0.0)) - 1e-9
    out: dict[str, Any] = {}
    if leaders:
        e = np.linalg.norm(r.errors[:, leaders, :2], axis=2)
        out["tracking_error_rms"] = float(np.sqrt(np.mean(e**2)))
        out["tracking_error_rms_settled"] = float(np.sqrt(np.mean(e[settled] ** 2)))
        out["tracking_error_max_settled"] = float(e[settled].max())
        out["tracking_error_final"] = float(e[-1].max())
    fd = follower_distances(r)
    if fd.size:
        out["formation_distance_min"] = float(fd.min())
        out["formation_distance_max"] = float(fd.max())
        out["formation_distance_min_settled"] = float(fd[settled].min())
        out["formation_distance_max_settled"] = float(fd[settled].max())
        fe = np.linalg.norm(
            r.errors[:, [r.vehicles.index(f) for f, _ in r.meta["pairs"]], :2], axis=2
        )
        out["formation_error_rms_settled"] = float(np.sqrt(np.mean(fe[settled] ** 2)))
    else:
        out["formation_distance_min"] = None
        out["formation_distance_max"] = None
    cl = obstacle_clearance(r)
    if np.isfinite(cl).any():
        out["min_obstacle_clearance"] = float(cl.min())
        hit = cl < 0.0
        entries = hit[1:] & ~hit[:-1]
        out["collisions"] = int(entries.sum() + hit[0].sum())
    else:
        out["min_obstacle_clearance"] = None
        out["collisions"] = 0
    u = r.inputs[:-1]
    out["speed_abs_max"] = float(np.abs(u[:, :, 0]).max()) if u.size else 0.0
    out["turn_rate_abs_max"] = float(np.abs(u[:, :, 1]).max()) if u.size else 0.0
    out.update(_lyapunov(r))
    return out


def check_wheeled(sc: Scenario) -> None:
    """Checks of the wheeled family (unicycles; ``fblin_mpc`` and ``nmpc``)."""
    c = sc.controller
    table = "fblin" if c.type == "fblin_mpc" else "nmpc"
    if sc.model.type != "unicycle":
        raise ScenarioError(
            "model.type", f"controller.type = {c.type!r} needs model.type = 'unicycle'"
        )
    if sc.model.dimension != 2:
        raise ScenarioError(
            "model.dimension", f"a unicycle moves in the plane: needs 2, got {sc.model.dimension}"
        )
    controller_keys_unused(sc, DRHC_KEYS, f"see [controller.{table}]")
    if sc.sim.schedule != "synchronous":
        raise ScenarioError(
            "sim.schedule",
            "the wheeled family updates every vehicle every period (use 'synchronous')",
        )
    other = "nmpc" if table == "fblin" else "fblin"
    if getattr(c, other) is not None:
        raise ScenarioError(f"controller.{other}", f"not used by controller.type = {c.type!r}")
    if c.type == "fblin_mpc":
        fb = c.fblin if c.fblin is not None else FBLinSpec.model_validate({})
        p, ch = fb.prediction_horizon, fb.control_horizon
        for key, vec, size in (
            ("Q", fb.Q, 4),
            ("R", fb.R, 2),
            ("Q_follower", fb.Q_follower, 4),
            ("R_follower", fb.R_follower, 2),
        ):
            if vec is None:
                continue
            if len(vec) != size:
                raise ScenarioError(
                    f"controller.fblin.{key}", f"needs {size} diagonal entries, got {len(vec)}"
                )
            if any(x < 0 or not math.isfinite(x) for x in vec):
                raise ScenarioError(
                    f"controller.fblin.{key}", "entries must be finite and non-negative"
                )
            if key.startswith("R") and min(vec) <= 0:
                raise ScenarioError(f"controller.fblin.{key}", "entries must be positive")
            if key.startswith("Q") and min(vec[:2]) <= 0:
                raise ScenarioError(
                    f"controller.fblin.{key}", "the position weights (first two) must be positive"
                )
        if ch is not None and ch > p:
            raise ScenarioError(
                "controller.fblin.control_horizon",
                f"must not exceed prediction_horizon ({p}), got {ch}",
            )
        if fb.terminal != "none" and ch is not None and ch != p:
            raise ScenarioError(
                "controller.fblin.terminal",
                "the terminal ingredients need control_horizon = prediction_horizon",
            )
        if fb.terminal == "set":
            if fb.u_max is None:
                raise ScenarioError(
                    "controller.fblin.terminal", "'set' needs the bound controller.fblin.u_max"
                )
            if fb.solver in ("daqp", "osqp"):
                raise ScenarioError(
                    "controller.fblin.solver",
                    f"{fb.solver!r} cannot impose the terminal set (use 'auto' or 'clarabel')",
                )
    else:
        nm = c.nmpc if c.nmpc is not None else NMPCSpec.model_validate({})
        if nm.control_horizon is not None and nm.control_horizon > nm.prediction_horizon:
            raise ScenarioError(
                "controller.nmpc.control_horizon",
                f"must not exceed prediction_horizon ({nm.prediction_horizon}), got {nm.control_horizon}",
            )
        for key, vec in (("Q_position", nm.Q_position), ("Q_velocity", nm.Q_velocity), ("R", nm.R)):
            if len(vec) != 2:
                raise ScenarioError(
                    f"controller.nmpc.{key}", f"needs 2 diagonal entries, got {len(vec)}"
                )
            if any(x < 0 or not math.isfinite(x) for x in vec):
                raise ScenarioError(
                    f"controller.nmpc.{key}", "entries must be finite and non-negative"
                )
        for i, v in enumerate(sc.vehicles):
            if v.leader is not None:
                raise ScenarioError(
                    f"vehicles[{i}].leader",
                    "the nmpc baseline tracks paths only (no followers); use controller.type = 'fblin_mpc'",
                )
    if c.apf is not None and c.apf.d_min >= c.apf.d_max:
        raise ScenarioError(
            "controller.apf.d_min", f"must be below d_max ({c.apf.d_max}), got {c.apf.d_min}"
        )
    for i, v in enumerate(sc.vehicles):
        if v.velocity is not None:
            raise ScenarioError(
                f"vehicles[{i}].velocity",
                "a unicycle's speed is the controller's; give a heading instead",
            )
        if v.heading is not None and not math.isfinite(v.heading):
            raise ScenarioError(f"vehicles[{i}].heading", "must be finite")
    followers = {v.id for v in sc.vehicles if v.leader is not None}
    for v in sc.vehicles:
        if v.id in followers:
            continue
        lspec = sc.leaders.get(v.id)
        if lspec is None or lspec.path is None:
            raise ScenarioError(f"leaders.{v.id}.path", f"unicycle leader {v.id!r} needs a path")
    for key, spec in sc.leaders.items():
        if spec.start is not None or spec.waypoints is not None:
            bad = "start" if spec.start is not None else "waypoints"
            raise ScenarioError(
                f"leaders.{key}.{bad}", "unicycle leaders follow a path (leaders.<id>.path)"
            )
        if spec.path is not None:
            check_path(f"leaders.{key}.path", spec.path, sc.duration)
    for k, ph in enumerate(sc.formation.phases):
        if ph.leader_velocity:
            raise ScenarioError(
                f"formation.phases[{k}].leader_velocity",
                "unicycle leaders follow a path (leaders.<id>.path)",
            )
    r = sc.model.body_radius
    if r > 0:
        obstacles = make_obstacles(sc)
        for i, v in enumerate(sc.vehicles):
            for j, ob in enumerate(obstacles):
                if float(ob.distance(np.asarray(v.position, float))) <= r:
                    raise ScenarioError(
                        f"vehicles[{i}].position",
                        f"vehicle {v.id!r} (body radius {r} m) starts touching obstacles[{j}]",
                    )


class WheeledFamily(Family):
    """Unicycles: FL + linear MPC (with potential fields) and the NMPC baseline."""

    name = "wheeled"
    controller_types = ("fblin_mpc", "nmpc")
    owns = ("controller.fblin", "controller.apf", "controller.nmpc")

    def check(self, sc: Scenario) -> None:
        """:func:`check_wheeled`."""
        check_wheeled(sc)
        if sc.model.workspace is not None:
            raise ScenarioError("model.workspace", "not used by the wheeled family (integrators only)")

    def parts(self, sc: Scenario) -> FleetParts:
        """:func:`wheeled_parts`."""
        return wheeled_parts(sc)

    def metrics(self, r: Result) -> dict[str, Any]:
        """:func:`wheeled_metrics`."""
        return wheeled_metrics(r)


FAMILY = WheeledFamily()

__all__ = [
    "FAMILY",
    "WheeledFamily",
    "check_wheeled",
    "follower_distances",
    "make_formation",
    "obstacle_clearance",
    "wheeled_metrics",
    "wheeled_parts",
]
