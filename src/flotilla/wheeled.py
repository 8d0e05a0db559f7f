"""The wheeled family: unicycle scenarios into simulators, and their metrics.

``controller.type = "fblin_mpc"`` (feedback linearization + linear MPC, optionally
with potential-field obstacle avoidance, Kamel & Zhang 2015) or ``"nmpc"`` (the
nonlinear MPC baseline). :func:`build_wheeled` is what :func:`flotilla.build.build`
calls for them; :func:`wheeled_metrics` is registered in
:data:`flotilla.metrics.FAMILY_METRICS` under ``"wheeled"`` and needs nothing but
a saved :class:`~flotilla.sim.result.Result` (everything it uses is in ``meta``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from flotilla.build import Run, make_sensors
from flotilla.control.apf import APFSettings
from flotilla.control.base import Controller
from flotilla.control.fblin_mpc import FBLinMPCController, FBLinMPCSettings
from flotilla.formation.leader_frame import LeaderFrameFormation, OffsetPhases
from flotilla.formation.paths import Circle, Ellipse, FigureEight, Line, Path, WaypointSpline
from flotilla.models.unicycle import Unicycle
from flotilla.scenario import FBLinSpec, NMPCSpec, Scenario, make_obstacles
from flotilla.sim.network import Network
from flotilla.sim.result import Result
from flotilla.sim.simulator import Simulator
from flotilla.world import Box
from flotilla.world import Circle as CircleObstacle


def make_path(spec: Any) -> Path:
    """The :class:`~flotilla.formation.paths.Path` of a ``[leaders.<id>.path]`` table."""
    t = spec.type
    if t == "figure_eight":
        return FigureEight(tuple(spec.center), tuple(spec.amplitude), spec.period, spec.phase)
    if t == "circle":
        return Circle(tuple(spec.center), spec.radius, spec.rate, spec.phase)
    if t == "ellipse":
        return Ellipse(tuple(spec.center), tuple(spec.radii), spec.rate, spec.phase)
    if t == "line":
        return Line(tuple(spec.start), tuple(spec.velocity))
    if t == "spline":
        w = np.asarray(spec.waypoints, float)
        return WaypointSpline(tuple(w[:, 0]), tuple(map(tuple, w[:, 1:])), spec.boundary)
    raise ValueError(f"unknown path type {t!r}")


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
        from flotilla.control.nmpc import NMPCController, NMPCSettings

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
    """``[controller.avoidance]`` of the FL-MPC: obstacle rows on its linear error model.

    Each robot's radius is ``model.body_radius`` when set, else its ``radius``.
    """
    a = sc.controller.avoidance
    if a is None or a.mode == "off" or not a.obstacles or sc.controller.type != "fblin_mpc":
        return None
    from flotilla.control.constraints import AvoidanceSettings

    fb = sc.controller.fblin
    u_max = None if fb is None else fb.u_max
    ks = AvoidanceSettings(
        mode="hard" if a.mode == "hard" else "soft", vehicles=False, margin=a.margin,
        sensing_radius=a.sensing_radius, penalty=a.penalty, between_samples=a.between_samples,
        obstacle_rotation=float(np.deg2rad(a.obstacle_rotation)), u_max=u_max,
    )
    r = float(sc.model.body_radius)
    return {v.id: (r if r > 0 else v.radius) for v in sc.vehicles}, ks


def build_wheeled(sc: Scenario) -> Run:
    """Build the simulator of a wheeled-family scenario (nothing runs yet)."""
    model = make_model(sc)
    formation = make_formation(sc)
    controllers = make_controllers(sc, model, formation)
    ids = formation.vehicles
    sensors = make_sensors(sc, model, ids)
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
    pairs = [[f, j] for f, j in formation.leader_of.items()]
    pairs.sort(key=lambda p: ids.index(p[0]))
    meta: dict[str, Any] = {
        "scenario": sc.name,
        "seed": sc.seed,
        "controller": c.type,
        "family": "wheeled",
        "update_period": c.update_period,
        "duration": sc.duration,
        "pairs": pairs,
        "leaders": [v for v in ids if v not in formation.leader_of],
        # position weights only: common() integrates the position error with them
        "Q": Wl.tolist(),
        "Q_rel": Wf.tolist(),
        "R": np.zeros((2, 2)).tolist(),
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
    sim = Simulator(
        model,
        formation,
        ids,
        initial_states(sc, formation),
        controllers,
        sensors,
        Network(),
        sc.duration,
        c.update_period,
        sc.plant_step,
        meta=meta,
    )
    return Run(sc, model, formation, sim)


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
    """Updates at which a controller's J* rose by more than the theorem allows.

    With the terminal weight and set, the nominal closed loop satisfies
    ``J*(k+1) − J*(k) ≤ −ℓ(k)`` (ℓ the first interval's cost); the plant differs
    from the nominal model (input hold, guard, potential field, leader motion), so
    this is a diagnostic, not a guarantee, for every other setting.
    """
    J, st = r.costs, r.stage_costs
    inc = raw = checked = 0
    for c in range(J.shape[1]):
        for k in range(J.shape[0] - 1):
            a, b = J[k, c], J[k + 1, c]
            if not (math.isfinite(a) and math.isfinite(b)):
                continue
            checked += 1
            tol = 1e-9 * max(1.0, abs(a))
            s = st[k, c] if math.isfinite(st[k, c]) else 0.0
            raw += int(b - a > tol)
            inc += int(b - a > -s + tol)
    return {
        "lyapunov_increases": inc,
        "cost_increases": raw,
        "lyapunov_bound": {
            "form": "J*(k+1) - J*(k) <= -stage_cost(k), per controller",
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


__all__ = [
    "build_wheeled",
    "follower_distances",
    "make_formation",
    "make_path",
    "obstacle_clearance",
    "wheeled_metrics",
]


# -- benchmark ----------------------------------------------------------------------------
def bench_steps(quick: bool) -> list[Any]:
    """Per-update times of FL + linear MPC and of the NMPC baseline (``flotilla bench wheeled``).

    Both run ``kamel2015-tracking`` (figure-eight, Ts = 0.05 s, p = c = 5): the controller's
    own update time (measurement to applied input, diagnostics excluded), and the whole
    ``plan`` call timed from outside.

    Returns
    -------
    list of flotilla.bench.Record
        ``fblin_mpc.step``, ``fblin_mpc.step_daqp`` (the backend solves every update),
        ``fblin_mpc.plan_call``, ``fblin_mpc.terminal_set.step`` and ``nmpc.step``
        (metrics ``median``, ``p95``; unit ``us``).
    """
    import gc
    import time

    from flotilla import scenario
    from flotilla.bench import Record
    from flotilla.build import build

    def timed(name: str, overrides: list[str], reps: int) -> tuple[np.ndarray, np.ndarray]:
        inner: list[np.ndarray] = []
        outer: list[float] = []
        for _ in range(reps + 1):  # the first run warms up
            run = build(scenario.load(name, overrides))
            ctrl = run.simulator.controllers[0]
            plan = ctrl.plan
            calls: list[float] = []

            def wrapped(
                t: float, obs: Any, inbox: Any, plan: Any = plan, calls: Any = calls
            ) -> Any:
                t0 = time.perf_counter()
                out = plan(t, obs, inbox)
                calls.append(time.perf_counter() - t0)
                return out

            ctrl.plan = wrapped  # type: ignore[method-assign,assignment]
            gc.disable()
            try:
                r = run.simulator.run()
            finally:
                gc.enable()
            inner.append(r.solve_times.ravel())
            outer.extend(calls)
        return 1e6 * np.concatenate(inner[1:]), 1e6 * np.asarray(outer[len(outer) // (reps + 1) :])

    out: list[Any] = []
    short = ["duration=5.0"] if quick else []
    reps = 1 if quick else 5
    fl, call = timed("kamel2015-tracking", short, reps)
    dq, _ = timed("kamel2015-tracking", [*short, "controller.fblin.interior_shortcut=false"], reps)
    ts, _ = timed(
        "kamel2015-tracking",
        [*short, "controller.fblin.discretization=zoh", "controller.fblin.terminal=set"],
        1,
    )
    nm, _ = timed("kamel2015-tracking-nmpc", short, 1 if quick else 2)
    for name, t in (
        ("fblin_mpc.step", fl),
        ("fblin_mpc.step_daqp", dq),
        ("fblin_mpc.plan_call", call),
        ("fblin_mpc.terminal_set.step", ts),
        ("nmpc.step", nm),
    ):
        out.append(Record(name, "median", float(np.median(t)), "us"))
        out.append(Record(name, "p95", float(np.percentile(t, 95)), "us"))
    return out
