"""Turn a validated :class:`~flotilla.scenario.Scenario` into objects and run it."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from flotilla.control.avoid_fleet import avoiding_controllers
from flotilla.control.base import Controller
from flotilla.control.batched import BatchedDRHC, batchable
from flotilla.control.centralized import CentralizedMPC, SparseCentralizedMPC
from flotilla.control.constraints import AvoidanceSettings, Avoider
from flotilla.control.drhc import DRHCController, DRHCSettings
from flotilla.formation.graph import LeaderFollowerGraph
from flotilla.formation.reference import OffsetSchedule, PiecewiseLinearReference, Reference
from flotilla.formation.spec import Formation
from flotilla.models.base import Array, LinearModel, VehicleModel
from flotilla.models.integrators import DoubleIntegrator, SingleIntegrator
from flotilla.scenario import WHEELED, Scenario
from flotilla.sim.network import Network
from flotilla.sim.result import Result
from flotilla.sim.sensors import NoiseSpec, Sensors
from flotilla.sim.simulator import ErrorModel, Simulator

#: with ``controller.batch = "auto"``, followers are batched from this many on
BATCH_MIN = 64
#: with ``controller.formulation = "auto"``, the centralized MPC is sparse above this many vehicles
SPARSE_MIN = 20


def make_model(sc: Scenario) -> LinearModel:
    """The vehicle model of a scenario."""
    if sc.model.type == "single_integrator":
        return SingleIntegrator(sc.model.dimension)
    return DoubleIntegrator(sc.model.dimension)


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
    for leader in graph.roots:
        spec = sc.leaders.get(leader)
        if spec is not None and spec.waypoints is not None:
            w = np.asarray(spec.waypoints, float)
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
    )


def avoidance_settings(sc: Scenario) -> AvoidanceSettings | None:
    """``[controller.avoidance]`` (soft obstacle keep-out by default when there are obstacles)."""
    a = sc.controller.avoidance
    if a is None:
        if not sc.obstacles or sc.controller.solver == "casadi" or sc.controller.terminal_set is not None:
            return None
        from flotilla.scenario import AvoidanceSpec

        a = AvoidanceSpec.model_validate({"vehicles": False})
    if a.mode == "off":
        return None
    return AvoidanceSettings(
        mode=a.mode, vehicles=a.vehicles, obstacles=a.obstacles, margin=a.margin,
        sensing_radius=a.sensing_radius, max_neighbors=a.max_neighbors, penalty=a.penalty,
        between_samples=a.between_samples, rotation=float(np.deg2rad(a.rotation)),
        exact_steps=a.exact_steps, exact_neighbors=a.exact_neighbors, big_m=a.big_m,
        u_max=sc.controller.u_max, double_integrator=sc.model.type == "double_integrator",
        obstacle_rotation=float(np.deg2rad(a.obstacle_rotation)), stuck_time=a.stuck_time,
        yield_angle=float(np.deg2rad(a.yield_angle)), yield_share=a.yield_share,
    )


def keepout_meta(sc: Scenario) -> dict[str, object]:
    """What the keep-out metrics need: radii, obstacles, and goals when every vehicle has one."""
    out: dict[str, object] = {"radii": sc.radii}
    if sc.obstacles:
        out["obstacles"] = [o.model_dump(exclude_none=True) for o in sc.obstacles]
    goals = []
    for v in sc.vehicles:
        spec = sc.leaders.get(v.id)
        if v.leader is not None or spec is None or spec.waypoints is None:
            return out
        goals.append(spec.waypoints[-1][1:])
    out["goals"] = goals
    a = avoidance_settings(sc)
    out["avoidance"] = None if a is None else a.mode
    return out


def make_avoiders(sc: Scenario) -> dict[str, Avoider] | None:
    """Each vehicle's keep-out rows (:mod:`flotilla.control.constraints`), or None without avoidance."""
    s = avoidance_settings(sc)
    if s is None:
        return None
    from flotilla.scenario import make_obstacles

    radii = {v.id: v.radius for v in sc.vehicles}
    obstacles = make_obstacles(sc)
    d, dt = sc.model.dimension, sc.controller.update_period
    return {v: Avoider(v, r, radii, obstacles, s, d, dt) for v, r in radii.items()}


def make_controllers(sc: Scenario, model: LinearModel, formation: Formation) -> list[Controller]:
    """One DRHC controller per vehicle, or one centralized controller."""
    settings = drhc_settings(sc)
    g = formation.graph
    avoiders = make_avoiders(sc) if sc.controller.type == "drhc" else None
    if avoiders is not None:
        batch = "never" if sc.sim.schedule == "sequential" else sc.controller.batch
        return avoiding_controllers(
            g, model, settings, formation.references, formation.offsets, avoiders, batch, BATCH_MIN
        )
    if sc.controller.type == "centralized":
        keep = avoidance_settings(sc)
        if keep is not None:  # keep-out rows: the condensed problem (the rows act on its inputs)
            from flotilla.scenario import make_obstacles

            solver = "osqp" if sc.controller.solver == "auto" else sc.controller.solver
            radii = {v.id: v.radius for v in sc.vehicles}
            return [
                CentralizedMPC(
                    g, model, settings, formation.references, formation.offsets, solver,
                    avoidance=(radii, make_obstacles(sc), keep),
                )
            ]
        form = sc.controller.formulation
        if form == "sparse" or (form == "auto" and len(g.vehicles) > SPARSE_MIN):
            return [SparseCentralizedMPC(g, model, settings, formation.references, formation.offsets)]
        solver = "osqp" if sc.controller.solver == "auto" else sc.controller.solver
        return [CentralizedMPC(g, model, settings, formation.references, formation.offsets, solver)]
    out: list[Controller] = []
    batch = sc.controller.batch
    followers = [(v, g.leader_of[v]) for v in g.vehicles if not g.is_leader(v)]
    if batch == "always" and not batchable(settings):
        from flotilla.errors import ScenarioError

        raise ScenarioError("controller.batch", "'always' needs no terminal set, a QP solver and no preview")
    if batch == "always" and sc.sim.schedule == "sequential":
        from flotilla.errors import ScenarioError

        raise ScenarioError("controller.batch", "'always' cannot be combined with sim.schedule = 'sequential'")
    if sc.sim.schedule == "sequential":
        batch = "never"  # the schedule updates one vehicle at a time
    if followers and batchable(settings) and (batch == "always" or (batch == "auto" and len(followers) >= BATCH_MIN)):
        out = [
            DRHCController(v, model, settings, reference=formation.references[v])
            for v in g.roots
        ]
        out.append(BatchedDRHC(followers, model, settings, formation.offsets))
        return out
    like: dict[bool, DRHCController] = {}
    for v in g.vehicles:
        if g.is_leader(v):
            c = DRHCController(
                v, model, settings, reference=formation.references[v], like=like.get(True)
            )
        else:
            c = DRHCController(
                v, model, settings, leader=g.leader_of[v], offsets=formation.offsets,
                like=like.get(False),
            )
        like.setdefault(g.is_leader(v), c)
        out.append(c)
    return out


def initial_states(sc: Scenario, model: LinearModel) -> Array:
    """Initial states, shape (n_vehicles, n_x)."""
    x0 = np.zeros((len(sc.vehicles), model.n_x))
    for k, v in enumerate(sc.vehicles):
        x0[k, list(model.position_indices)] = v.position
        if v.velocity is not None:
            x0[k, list(model.velocity_indices)] = v.velocity
    return x0


@dataclass
class Run:
    """Everything built from one scenario."""

    scenario: Scenario
    model: VehicleModel  # a LinearModel for the integrator families
    formation: ErrorModel  # a Formation for the leader-follower families
    simulator: Simulator


def make_sensors(sc: Scenario, model: VehicleModel, vehicles: Sequence[str]) -> Sensors:
    """The sensors of a scenario (``[sensors]``), each vehicle's noise seeded from ``seed``."""
    s = sc.sensors
    return Sensors(
        model,
        vehicles,
        absolute=NoiseSpec(s.absolute_position_std, s.absolute_velocity_std),
        relative=NoiseSpec(s.relative_position_std, s.relative_velocity_std),
        seed=sc.seed,
    )


def make_network(sc: Scenario) -> Network:
    """The network of a scenario: ``[network]`` faults, fates seeded by the run's seed."""
    from flotilla.sim.network import FaultModel, Outage

    n = sc.network
    faults = FaultModel(
        delay=n.delay,
        jitter=n.jitter,
        loss=n.loss,
        duplicate=n.duplicate,
        reorder=n.reorder,
        reorder_delay=sc.controller.update_period if n.reorder_delay is None else n.reorder_delay,
        outages=tuple(
            Outage(o.vehicle, o.start, float("inf") if o.end is None else o.end)
            for o in n.outages
        ),
    )
    return Network(faults, seed=sc.seed)


def build(sc: Scenario) -> Run:
    """Build the simulator of a scenario (nothing runs yet).

    Every family's simulator gets the scenario's network (``[network]``),
    schedule (``sim.schedule``) and plant (``plant``, ``[mujoco]``) here, so a
    family's own builder need not know them.
    """
    run = _build_family(sc)
    run.simulator.network = make_network(sc)
    run.simulator.schedule = sc.sim.schedule
    if sc.plant == "mujoco":
        from flotilla.sim.mujoco_plant import describe, plant_factory

        factory = plant_factory(sc)
        run.simulator.plant_factory = factory
        run.simulator.meta["plant"] = describe(factory.settings)
    return run


def _build_family(sc: Scenario) -> Run:
    """The family's own builder: its simulator, with the ideal network."""
    if sc.controller.type == "consensus":
        from flotilla.control.consensus import build_consensus

        return build_consensus(sc)
    if sc.controller.type in WHEELED:
        from flotilla.wheeled import build_wheeled

        return build_wheeled(sc)
    if sc.controller.type == "fukushima":
        from flotilla.control.fukushima import build_fukushima

        run: Run = build_fukushima(sc)
        return run
    model = make_model(sc)
    formation = make_formation(sc)
    controllers = make_controllers(sc, model, formation)
    sensors = make_sensors(sc, model, formation.graph.vehicles)
    settings = drhc_settings(sc)
    meta = {
        "scenario": sc.name,
        "seed": sc.seed,
        "controller": sc.controller.type,
        "model": sc.controller.model,
        "family": sc.controller.type,
        "kappa": sc.controller.kappa,
        "horizon": sc.controller.horizon,
        "update_period": sc.controller.update_period,
        "pairs": [list(p) for p in formation.graph.pairs],
        "leaders": list(formation.graph.roots),
        "Q": (settings.Q if settings.Q is not None else np.eye(model.n_x)).tolist(),
        "Q_rel": (settings.Q_rel if settings.Q_rel is not None else np.eye(model.n_x)).tolist(),
        "R": (settings.R if settings.R is not None else np.eye(model.n_u)).tolist(),
        "phase_starts": list(formation.offsets.starts),
        **keepout_meta(sc),
    }
    sim = Simulator(
        model,
        formation,
        formation.graph.vehicles,
        initial_states(sc, model),
        controllers,
        sensors,
        Network(),
        sc.duration,
        sc.controller.update_period,
        sc.plant_step,
        meta=meta,
    )
    return Run(sc, model, formation, sim)


def simulate(sc: Scenario, progress: Callable[[int, int], None] | None = None) -> Result:
    """Build and run a scenario."""
    return build(sc).simulator.run(progress)
