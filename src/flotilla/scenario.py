"""Scenarios: typed, validated run descriptions (TOML in, ``--set key=value`` overrides).

Every key is documented in ``docs/scenarios.md``. Validation happens before a run:
an unknown key, a wrong type or an impossible value raises
:class:`~flotilla.errors.ScenarioError` naming the key.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_core import PydanticCustomError

from flotilla import limits, registry
from flotilla.errors import ScenarioError
from flotilla.formation.generate import (
    generate_fleet,
    generate_swap,
    generate_transitions,
    rotary_route,
    rotary_shrink_default,
)
from flotilla.world import Box, Circle, Obstacle

#: every number of a scenario is at most this in magnitude (m, s, weights...; see docs/scenarios.md)
MAX_MAGNITUDE = 1e9


class _Strict(BaseModel):
    # every float must be finite (no key documents inf or NaN), and at most MAX_MAGNITUDE in size
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    @field_validator("*", mode="after")
    @classmethod
    def _bounded(cls, v: Any) -> Any:
        _check_magnitude(v)
        return v


def _check_magnitude(v: Any) -> None:
    if isinstance(v, float) and abs(v) > MAX_MAGNITUDE:
        raise PydanticCustomError("too_large", f"must be at most {MAX_MAGNITUDE:g} in magnitude, got {v!r}")
    if isinstance(v, list | tuple):
        for x in v:
            _check_magnitude(x)
    elif isinstance(v, dict):
        for x in v.values():
            _check_magnitude(x)


class ModelSpec(_Strict):
    """``[model]``: vehicle dynamics."""

    type: Literal["double_integrator", "single_integrator", "unicycle"] = "double_integrator"
    dimension: int = Field(1, ge=1, le=3)
    #: m/s; bound on the speed: the 2-norm of the velocity of integrators (the DRHC and
    #: centralized QPs, flotilla.control.mpc.state_limits), the forward speed of unicycles
    v_max: float | None = Field(None, gt=0.0)
    #: m; ``[[xmin, xmax], [ymin, ymax], …]``: every vehicle stays in this box (integrators)
    workspace: list[list[float]] | None = None
    # unicycle only (the wheeled family, Kamel & Zhang 2015)
    omega_max: float | None = Field(None, gt=0.0)
    body_radius: float = Field(0.0, ge=0.0)


class VehicleSpec(_Strict):
    """``[[vehicles]]``: one vehicle."""

    id: str = Field(min_length=1)
    position: list[float]
    velocity: list[float] | None = None
    leader: str | None = None
    heading: float | None = None  # rad, unicycles only
    offset: list[float] | None = None  # desired q_i - q_leader in the first phase (generated fleets)
    #: m; the vehicle is a disc (ball in 3-D) of this radius for collision counts and keep-out
    radius: float = Field(0.25, gt=0.0)
    #: m; a leader's goal: its reference runs straight from ``position`` to it at ``speed``
    goal: list[float] | None = None
    #: m/s along the straight reference to ``goal`` (default ``GOAL_SPEED``)
    speed: float | None = Field(None, gt=0.0)

    @field_validator("id", "leader", mode="before")
    @classmethod
    def _ids_as_text(cls, v: Any) -> Any:
        # an id written as a bare number (e.g. --set vehicles.1.leader=3) means the same id
        return str(v) if isinstance(v, int) and not isinstance(v, bool) else v


class _PathSpec(_Strict):
    """Common keys of ``[leaders.<id>.path]`` (unicycle leaders)."""

    reverse: bool = False  # drive the path backwards (v_r < 0, θ_r turned by π)


class FigureEightPathSpec(_PathSpec):
    """``path = {type = "figure_eight", ...}``: x = c_x + a_x sin(wt + φ), y = c_y + a_y sin(2(wt + φ))."""

    type: Literal["figure_eight"]
    center: list[float]
    amplitude: list[float]
    period: float = Field(gt=0.0)
    phase: float = 0.0


class CirclePathSpec(_PathSpec):
    """``path = {type = "circle", ...}``: centre, radius, angular rate (rad/s), phase at t = 0."""

    type: Literal["circle"]
    center: list[float]
    radius: float = Field(gt=0.0)
    rate: float
    phase: float = 0.0


class EllipsePathSpec(_PathSpec):
    """``path = {type = "ellipse", ...}``: centre, semi-axes along x and y, rate, phase."""

    type: Literal["ellipse"]
    center: list[float]
    radii: list[float]
    rate: float
    phase: float = 0.0


class LinePathSpec(_PathSpec):
    """``path = {type = "line", ...}``: start position and constant velocity."""

    type: Literal["line"]
    start: list[float]
    velocity: list[float]


class SplinePathSpec(_PathSpec):
    """``path = {type = "spline", ...}``: cubic spline through ``[t, x, y]`` waypoints."""

    type: Literal["spline"]
    waypoints: list[list[float]]
    boundary: Literal["not-a-knot", "natural", "periodic"] = "not-a-knot"


class LeaderSpec(_Strict):
    """``[leaders.<id>]``: a leader's reference."""

    start: list[float] | None = None
    waypoints: list[list[float]] | None = None
    path: (
        FigureEightPathSpec | CirclePathSpec | EllipsePathSpec | LinePathSpec | SplinePathSpec | None
    ) = Field(None, discriminator="type")


class PhaseSpec(_Strict):
    """``[[formation.phases]]``: offsets and leader velocities from ``start`` on."""

    start: float = Field(ge=0.0)
    offsets: dict[str, list[float]] = Field(default_factory=dict)
    leader_velocity: dict[str, list[float]] = Field(default_factory=dict)


class FormationSpec(_Strict):
    """``[formation]``."""

    phases: list[PhaseSpec] = Field(min_length=1)
    frame: Literal["world", "leader"] = "world"  # offsets turn with the leader (unicycles)


class ConsensusSpec(_Strict):
    """``[controller.consensus]``: the consensus family (El Kamel, Beji & Abichou 2009)."""

    neighbors: dict[str, list[str]] = Field(default_factory=dict)
    configuration: dict[str, list[float]] = Field(default_factory=dict)
    gain: float = Field(1.0, ge=0.0)
    influence: float | None = Field(None, gt=0.0)
    speed_max: float | None = Field(None, gt=0.0)
    capture_radius: float = Field(0.05, gt=0.0)
    side_line: Literal["target", "goal"] = "target"

    @field_validator("neighbors", mode="before")
    @classmethod
    def _neighbor_ids_as_text(cls, v: Any) -> Any:
        # --set controller.consensus.neighbors.2=[1] means vehicle "1"
        if isinstance(v, dict):
            return {
                k: [str(x) if isinstance(x, int) and not isinstance(x, bool) else x for x in n]
                if isinstance(n, list)
                else n
                for k, n in v.items()
            }
        return v


class TargetSpec(_Strict):
    """``[target]``: the target of the consensus family, moving at a constant velocity."""

    position: list[float]
    velocity: list[float] = Field(default_factory=lambda: [0.0, 0.0])


class FBLinSpec(_Strict):
    """``[controller.fblin]``: feedback linearization + linear MPC (Kamel & Zhang 2015)."""

    prediction_horizon: int = Field(5, ge=1)
    control_horizon: int | None = Field(None, ge=1)
    Q: list[float] = Field(default_factory=lambda: [10.0, 10.0, 1.0, 1.0])
    R: list[float] = Field(default_factory=lambda: [0.1, 0.1])
    Q_follower: list[float] | None = None
    R_follower: list[float] | None = None
    u_max: float | None = Field(None, gt=0.0)
    discretization: Literal["euler", "zoh"] = "euler"
    terminal: Literal["none", "weight", "set"] = "none"
    xi_min: float = Field(0.05, gt=0.0)
    drive: Literal["free", "locked"] = "free"
    solver: Literal["auto", "daqp", "osqp", "clarabel"] = "auto"
    interior_shortcut: bool = True


class APFSpec(_Strict):
    """``[controller.apf]``: potential-field obstacle avoidance (Kamel & Zhang, CCECE 2015)."""

    d_max: float = Field(2.5, gt=0.0)
    d_min: float = Field(1.2, ge=0.0)
    F_max: float = Field(2.5, gt=0.0)
    s: int = Field(3, ge=1)
    inertia: float = Field(0.15, gt=0.0)
    damping: float = Field(1.3, ge=0.0)
    stiffness: float = Field(1.2, gt=0.0)
    gain_v: float = Field(0.1, ge=0.0)
    gain_omega: float = Field(1.0, ge=0.0)


class NMPCSpec(_Strict):
    """``[controller.nmpc]``: the nonlinear MPC baseline on the unicycle (CasADi/IPOPT)."""

    prediction_horizon: int = Field(5, ge=1)
    control_horizon: int | None = Field(None, ge=1)
    Q_position: list[float] = Field(default_factory=lambda: [10.0, 10.0])
    Q_velocity: list[float] = Field(default_factory=lambda: [1.0, 1.0])
    R: list[float] = Field(default_factory=lambda: [0.01, 0.01])
    substeps: int = Field(2, ge=1)
    tol: float = Field(1e-8, gt=0.0)


class FukushimaLeaderSpec(_Strict):
    """``[controller.fukushima.leader]``: the virtual leader (a fixed pose, or a path)."""

    position: list[float] = Field(default_factory=lambda: [0.0, 0.0])
    heading: float = 0.0
    path: (
        FigureEightPathSpec | CirclePathSpec | EllipsePathSpec | LinePathSpec | SplinePathSpec | None
    ) = Field(None, discriminator="type")


class FukushimaSpec(_Strict):
    """``[controller.fukushima]``: distributed MPC with MIQP collision avoidance (Fukushima et al. 2005)."""

    horizon: int = Field(3, ge=1)  # N, steps
    lam: float = Field(0.3, gt=0.0)  # λ of ė = −λe + w, 1/s
    eta: float = Field(0.6, gt=0.0)  # ‖e‖∞ ≤ η at every predicted sample, m
    terminal_bound: float | None = Field(None, gt=0.0)  # ‖e(t+T)‖∞ ≤ η_T, m (default η)
    psi: float = Field(0.45, gt=0.0)  # ψ, m
    big_m: float = Field(30.0, gt=0.0)  # Ψ, m
    d: float = 0.15  # offset point ahead of the axle, m
    R: list[float] = Field(default_factory=lambda: [1.0, 1.0])
    w_max: float | None = Field(None, gt=0.0)  # ‖w‖∞ ≤ w_max, m/s
    collision: bool = True
    encoding: Literal["paper", "log"] = "paper"
    solver: Literal["daqp", "scip", "enumerate"] = "daqp"
    hold: Literal["exact", "linearizing"] = "exact"
    allow_unsafe: bool = False  # run (and warn) when Assumption 1 fails
    leader: FukushimaLeaderSpec = Field(default_factory=FukushimaLeaderSpec)  # type: ignore[arg-type]
    offsets: dict[str, list[float]] = Field(default_factory=dict)  # μ_i = (r_i, l_i), m

    @field_validator("offsets", mode="before")
    @classmethod
    def _offset_ids_as_text(cls, v: Any) -> Any:
        if isinstance(v, dict):
            return {str(k): x for k, x in v.items()}
        return v


class AvoidanceSpec(_Strict):
    """``[controller.avoidance]``: keep-out of vehicles and obstacles (DRHC, see docs/avoidance.md)."""

    #: None: "corridor" (linear safe corridors: hard, feasible by construction) for DRHC
    #: vehicles that plan absolute positions with bounded inputs, else "soft" (keepout_mode)
    mode: Literal["off", "soft", "hard", "exact", "corridor"] | None = None
    vehicles: bool = True
    obstacles: bool = True
    margin: float = Field(0.05, ge=0.0)  # m, added to r_i + r_j
    sensing_radius: float = Field(5.0, gt=0.0)  # m
    max_neighbors: int = Field(8, ge=1)
    penalty: float = Field(1e4, gt=0.0)  # ℓ1 weight of the slacks (soft)
    between_samples: bool = True
    rotation: float = 0.0  # degrees: every separating plane turned (passing side)
    obstacle_rotation: float = 17.0  # degrees: obstacle half-planes turned (slide around)
    stuck_time: float = Field(0.6, ge=0.0)  # s stopped short of the goal: deadlock, yield (0: never)
    yield_angle: float = -90.0  # degrees from straight back (-90: to the right)
    yield_share: float = Field(1.0, ge=0.0, le=1.0)  # probability that a vehicle in a deadlock yields
    batch_solve: bool = True  # a fleet in one process solves its row problems in one batch
    tangential_bias: float = Field(0.0, ge=0.0, le=1.0)  # right-hand rule: aim beside the goal (x distance)
    priority_share: float = Field(0.0, ge=0.0, le=0.5)  # priority by id: the larger id's extra share of a gap
    planes: Literal["predicted", "voronoi"] = "predicted"  # separating planes of the predictions, or BVC
    # deadlock rule (flotilla.control.keepout.subgoals): priority-based subgoals (LSC), the
    # right-hand perturbation (Zhou et al.), or none; None: "priority" with corridors, else
    # "right_hand" (the rule the other modes always had)
    deadlock: Literal["priority", "right_hand", "none"] | None = None
    exact_steps: int = Field(2, ge=1)
    exact_neighbors: int = Field(2, ge=1)
    big_m: float = Field(100.0, gt=0.0)  # m


class ControllerSpec(_Strict):
    """``[controller]``: the controller family and its settings."""

    #: the controller family's type (``flotilla.registry.types()``: drhc, centralized, consensus,
    #: fblin_mpc, nmpc, fukushima, and those of registered families)
    type: str = Field("drhc", min_length=1)
    model: Literal["relative", "absolute"] = "relative"
    update_period: float = Field(gt=0.0)
    horizon: float | None = Field(None, gt=0.0)
    kappa: float | None = Field(None, gt=0.0)
    Q: list[float] | None = None
    Q_rel: list[float] | None = None
    R: list[float] | None = None
    terminal_cost: Literal["paper", "riccati"] = "paper"
    P: list[float] | None = None
    terminal_set: float | None = Field(None, gt=0.0)
    u_max: float | None = Field(None, gt=0.0)
    padding: Literal["zero", "terminal"] = "zero"
    compatibility: bool = True
    preview: bool = False
    solver: Literal["auto", "daqp", "osqp", "clarabel", "casadi"] = "auto"
    batch: Literal["auto", "always", "never"] = "auto"
    formulation: Literal["auto", "condensed", "sparse"] = "auto"
    # string stability of DRHC chains and trees (flotilla.control.drhc.terms, docs/scenarios.md)
    topology: Literal["predecessor", "predecessor-leader", "bidirectional"] = "predecessor"
    Q_leader: list[float] | None = None
    move_weight: float = Field(0.0, ge=0.0)
    spacing: Literal["distance", "headway"] = "distance"
    headway: float = Field(0.0, ge=0.0)
    input_reference: Literal["none", "predecessor", "leader"] = "none"
    consensus: ConsensusSpec | None = None
    fblin: FBLinSpec | None = None
    apf: APFSpec | None = None
    nmpc: NMPCSpec | None = None
    fukushima: FukushimaSpec | None = None
    avoidance: AvoidanceSpec | None = None
    #: ``[controller.options]``: the settings of a registered family of your own (its
    #: ``check`` validates them; see docs/extending.md). Built-in families have their tables.
    options: dict[str, Any] | None = None


class SensorSpec(_Strict):
    """``[sensors]``: white Gaussian measurement noise (standard deviations)."""

    absolute_position_std: float = Field(0.0, ge=0.0)
    absolute_velocity_std: float = Field(0.0, ge=0.0)
    relative_position_std: float = Field(0.0, ge=0.0)
    relative_velocity_std: float = Field(0.0, ge=0.0)


class SimSpec(_Strict):
    """``[sim]``: integration and logging."""

    plant_step: float | None = Field(None, gt=0.0)
    #: who plans at each update: every controller, or one in turn (see docs/scenarios.md)
    schedule: Literal["synchronous", "sequential"] = "synchronous"
    #: keep every controller's plan at every update in the result (see docs/scenarios.md)
    keep_plans: Literal["auto", "all", "none"] = "auto"


class OutageSpec(_Strict):
    """``[[network.outages]]``: a vehicle's process killed at ``start``, restarted at ``end``."""

    vehicle: str = Field(min_length=1)
    start: float = Field(ge=0.0)
    end: float | None = None  # None: never restarted

    @field_validator("vehicle", mode="before")
    @classmethod
    def _id_as_text(cls, v: Any) -> Any:
        return str(v) if isinstance(v, int) and not isinstance(v, bool) else v


class NetworkSpec(_Strict):
    """``[network]``: faults between vehicles (the in-process simulator and ``flotilla agents``)."""

    delay: float = Field(0.0, ge=0.0)
    jitter: float = Field(0.0, ge=0.0)
    loss: float = Field(0.0, ge=0.0, lt=1.0)
    duplicate: float = Field(0.0, ge=0.0, le=1.0)
    reorder: float = Field(0.0, ge=0.0, le=1.0)
    reorder_delay: float | None = Field(None, ge=0.0)  # None: one update period
    outages: list[OutageSpec] = Field(default_factory=list)


class ObstacleSpec(_Strict):
    """``[[obstacles]]``: a circle (``radius``) or an axis-aligned box (``size``) in the plane."""

    shape: Literal["circle", "box"]
    center: list[float]
    radius: float | None = Field(None, gt=0.0)
    size: list[float] | None = None


class MujocoSpec(_Strict):
    """``[mujoco]``: the physics plant (``plant = "mujoco"``), see ``docs/physics.md``."""

    timestep: float = Field(0.001, gt=0.0)  # physics and PID period, s
    kp: float = Field(1.5, gt=0.0)  # N·m·s/rad
    ki: float = Field(20.0, ge=0.0)  # N·m/rad
    kd: float = Field(0.0, ge=0.0)  # N·m·s²/rad
    torque_max: float = Field(2.5, gt=0.0)  # N·m at the wheel
    wheel_speed_max: float = Field(12.6, gt=0.0)  # rad/s
    accel_max: float = Field(2.0, gt=0.0)  # m/s² at the rim (set-point ramp)
    wheel_radius: float = Field(0.095, gt=0.0)  # m
    half_axle: float = Field(0.16, gt=0.0)  # m
    mass: float = Field(9.0, gt=0.0)  # kg
    friction: float = Field(0.9, gt=0.0)
    encoder_noise_std: float = Field(0.0, ge=0.0)  # rad/s
    pose_noise_std: float = Field(0.0, ge=0.0)  # m
    heading_noise_std: float = Field(0.0, ge=0.0)  # rad
    obstacle_height: float = Field(0.5, gt=0.0)  # m
    robot_collisions: bool = True


class FleetSpec(_Strict):
    """``[vehicles]`` as a table: a generated leader and ``count`` followers."""

    count: int = Field(ge=1)
    topology: Literal["chain", "tree"] = "chain"
    branching: int = Field(2, ge=1)
    #: start-to-goal transitions of ``count`` independent vehicles: "swap" (antipodal points of a
    #: circle or sphere, the shapes "circle" / "sphere") or "random" (separated starts and goals
    #: uniform in the shapes "disc" / "box"); none: a formation (or the swap, with those shapes)
    transitions: Literal["random", "swap"] | None = None
    #: "circle" / "sphere": ``count`` independent vehicles swapping to antipodal points
    shape: Literal["line", "grid", "v", "circle", "sphere", "disc", "box"] = "line"
    #: m, "disc" / "box": the disc's (ball's) radius or the box's half-width (default: an area of
    #: π spacing² per vehicle, ``flotilla.formation.generate.default_extent``)
    extent: float | None = Field(None, gt=0.0)
    spacing: float = Field(1.0, gt=0.0)
    jitter: float = Field(0.0, ge=0.0)
    leader_position: list[float] | None = None
    radius: float = Field(0.25, gt=0.0)  # m, every generated vehicle's ``radius``
    #: m/s, "circle" / "sphere": each goal is approached along a straight reference at this speed
    speed: float = Field(1.0, gt=0.0)
    #: "circle" / "sphere": priority by id, vehicle k's reference is slower by up to this fraction
    #: (``speed × (1 − speed_spread × frac(k φ))``, φ the golden ratio), so they do not all meet at once
    speed_spread: float = Field(0.0, ge=0.0, lt=1.0)
    #: "circle": the references' route, "straight" to the goal or "rotary" (half a turn
    #: counter-clockwise about the centre, the ring shrinking by ``rotary_shrink`` at mid route;
    #: docs/avoidance.md)
    route: Literal["straight", "rotary"] = "straight"
    #: "rotary": the ring's shrink c at mid route (neighbours pass (1 − c) × spacing apart);
    #: default 1 − 1.25 (2 radius + margin) / spacing, at least 0
    rotary_shrink: float | None = Field(None, ge=0.0, lt=1.0)


#: m/s, a vehicle's ``speed`` to its ``goal`` when it gives none
GOAL_SPEED = 1.0
#: the default ``duration`` of vehicles with goals: this many times the longest reference's
#: time to its goal, plus ``DURATION_MARGIN`` (docs/scenarios.md)
DURATION_FACTOR = 1.2
#: s, see ``DURATION_FACTOR``
DURATION_MARGIN = 20.0


def goal_route(v: VehicleSpec) -> list[list[float]] | None:
    """A vehicle's ``goal`` as timed waypoints ``[[0, position], [t, goal]]`` at its ``speed`` (None without one)."""
    if v.goal is None:
        return None
    speed = v.speed if v.speed is not None else GOAL_SPEED
    arrive = math.dist(v.position, v.goal) / speed
    return [[0.0, *v.position], [max(arrive, 1e-3), *v.goal]]


def reference_end(
    vehicles: list[VehicleSpec], leaders: dict[str, Any], v_max: float | None = None
) -> float | None:
    """When the last leader's reference reaches its goal (a ``goal``, or ``waypoints``), s.

    With a speed bound ``v_max`` (m/s) a reference is given at least its path's length over
    ``v_max``. None when some leader has no goal (its reference never ends).
    """
    end = 0.0
    for v in vehicles:
        if v.leader is not None:
            continue
        spec = leaders.get(v.id)
        rows = goal_route(v)
        if rows is None:
            w = spec.get("waypoints") if isinstance(spec, dict) else getattr(spec, "waypoints", None)
            if not w:
                return None
            rows = w
        t = float(rows[-1][0])
        if v_max is not None:
            pts = np.asarray(rows, float)[:, 1:]
            t = max(t, float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()) / v_max)
        end = max(end, t)
    return end


def default_duration(reference_end: float) -> float:
    """The ``duration`` of a run whose references reach their goals at ``reference_end`` s."""
    return round(DURATION_FACTOR * reference_end + DURATION_MARGIN, 1)


def _v_max(data: dict[str, Any]) -> float | None:
    """``model.v_max`` of a scenario dict, if it is a positive number."""
    model = data.get("model")
    v = model.get("v_max") if isinstance(model, dict) else None
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) and v > 0 else None


def _default_duration(data: Any) -> Any:
    """Before validation: a list of vehicles with goals and no ``duration`` gets ``default_duration``."""
    if not isinstance(data, dict) or "duration" in data or not isinstance(data.get("vehicles"), list):
        return data
    vehicles = []
    for i, v in enumerate(data["vehicles"]):
        try:
            vehicles.append(VehicleSpec.model_validate(v))
        except ValidationError as exc:
            raise _error(exc, ("vehicles", i)) from None
    leaders_any = data.get("leaders")
    leaders: dict[str, Any] = {}
    for key, spec in (leaders_any.items() if isinstance(leaders_any, dict) else ()):
        try:
            leaders[key] = LeaderSpec.model_validate(spec)
        except ValidationError as exc:
            raise _error(exc, ("leaders", key)) from None
    end = reference_end(vehicles, leaders, _v_max(data))
    return data if end is None else {**data, "duration": default_duration(end)}


#: the DRHC scheme generated fleets default to (string stable, see docs/scenarios.md)
GENERATED_SCHEME: dict[str, Any] = {
    "topology": "predecessor-leader",
    "input_reference": "leader",
    "move_weight": 0.0,
}
#: the controller keys of the string-stable DRHC options (their defaults are the paper's scheme)
STRING_KEYS = ("topology", "Q_leader", "move_weight", "spacing", "headway", "input_reference")


def _expand_fleet(data: Any) -> Any:
    """Before validation: replace a ``[vehicles]`` generator table by the vehicles it makes."""
    if not isinstance(data, dict):
        return data
    if "fleet" in data:
        raise ScenarioError("fleet", "is set by flotilla from a [vehicles] generator table; remove it")
    if not isinstance(data.get("vehicles"), dict):
        return data
    try:
        spec = FleetSpec.model_validate(data["vehicles"])
    except ValidationError as exc:
        raise _error(exc, ("vehicles",)) from None
    try:  # the generator needs a valid dimension (the rest of [model] is validated later)
        dim = ModelSpec.model_validate(data.get("model", {})).dimension
    except ValidationError as exc:
        raise _error(exc, ("model",)) from None
    if spec.leader_position is not None and len(spec.leader_position) != dim:
        raise ScenarioError("vehicles.leader_position", f"has {len(spec.leader_position)} components, model.dimension is {dim}")
    spec = _transition_shape(spec, "shape" in data["vehicles"], int(dim))
    if spec.route != "straight" and spec.shape != "circle":
        why = " (no rotation of 3-D space takes every point of a sphere to its antipode)" if spec.shape == "sphere" else ""
        raise ScenarioError(
            "vehicles.route", f"{spec.route!r} is for shape = 'circle'{why}; use route = 'straight'"
        )
    if spec.rotary_shrink is not None and spec.route != "rotary":
        raise ScenarioError("vehicles.rotary_shrink", "is for route = 'rotary'")
    if spec.transitions == "swap":
        return _expand_swap(data, spec, int(dim))
    if spec.transitions == "random":
        return _expand_random(data, spec, int(dim))
    seed = data.get("seed", 0)
    try:
        fleet = generate_fleet(
            spec.count, spec.topology, spec.branching, spec.shape, dim, spec.spacing,
            spec.jitter, None if spec.leader_position is None else spec.leader_position,
            seed if isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0 else 0,
        )
    except ValueError as exc:
        raise ScenarioError("vehicles.shape", str(exc)) from None
    _check_start_apart(fleet.places, fleet.positions, spec, seed)
    vehicles = []
    for k, vid in enumerate(fleet.ids):
        v: dict[str, Any] = {"id": vid, "position": fleet.positions[k].tolist(), "radius": spec.radius}
        if fleet.leaders[k] is not None:
            v["leader"] = fleet.leaders[k]
            v["offset"] = fleet.offset(k).tolist()
        vehicles.append(v)
    out = {**data, "vehicles": vehicles, "fleet": spec.model_dump()}
    ctrl = data.get("controller")
    keepout = isinstance(ctrl, dict) and ("avoidance" in ctrl or bool(data.get("obstacles")))
    if (
        isinstance(ctrl, dict) and not keepout and ctrl.get("type", "drhc") == "drhc"
        and ctrl.get("model", "relative") == "relative"
    ):
        # generated fleets default to a string-stable scheme (the paper's diverges on long chains)
        scheme = dict(GENERATED_SCHEME)
        if ctrl.get("topology", scheme["topology"]) != "predecessor-leader":
            scheme["input_reference"] = "none"  # the leader's input needs the leader's broadcast
        out["controller"] = {**scheme, **ctrl}
    return out


def _check_start_apart(places: Any, positions: Any, spec: FleetSpec, seed: Any, places_checked: bool = False) -> None:
    """Refuse a generated formation whose start puts two vehicles in contact (closer than 2 radius).

    A KD-tree query of the pairs within ``2 radius``, O(N log N). The places too close is
    ``vehicles.spacing``'s fault; a start made so by the jitter is ``vehicles.jitter``'s
    (a collision study starts them apart and lets them meet: without keep-out they do).
    """
    from scipy.spatial import cKDTree

    reach = 2.0 * spec.radius
    for what, pts in (("places", places), ("start", positions)):
        if what == "places" and places_checked:
            continue  # (a swap's ring spacing is checked with its shape)
        P = np.asarray(pts, float)
        if len(P) < 2:
            return
        pairs = cKDTree(P).query_pairs(reach, output_type="ndarray")
        if pairs.size == 0:
            continue
        d = float(np.sqrt(((P[pairs[:, 0]] - P[pairs[:, 1]]) ** 2).sum(axis=1)).min())
        if what == "places":
            raise ScenarioError(
                "vehicles.spacing",
                f"{spec.spacing:g} m puts {len(pairs)} pairs of places closer than 2 radius = {reach:g} m "
                f"(closest {d:.3g} m): vehicles would start in contact",
            )
        raise ScenarioError(
            "vehicles.jitter",
            f"{spec.jitter:g} m moves {len(pairs)} pairs of vehicles closer than 2 radius = {reach:g} m at the "
            f"start (closest {d:.3g} m, seed {seed}): lower vehicles.jitter, raise vehicles.spacing, "
            "or change the seed",
        )


def _transition_shape(spec: FleetSpec, shape_given: bool, dim: int) -> FleetSpec:
    """``transitions`` and ``shape`` together: the shape a kind of transitions defaults to, checked."""
    kind = spec.transitions
    if kind is None and spec.shape in ("circle", "sphere"):
        kind = "swap"  # the antipodal swap, as before ``transitions`` existed
    if kind is None:
        if spec.shape in ("disc", "box"):
            raise ScenarioError("vehicles.shape", f"{spec.shape!r} is for transitions = 'random'")
        if spec.extent is not None:
            raise ScenarioError("vehicles.extent", "is for transitions = 'random'")
        return spec
    if spec.transitions is not None and dim not in (2, 3):
        raise ScenarioError("vehicles.transitions", f"needs model.dimension = 2 or 3, got {dim}")
    shapes = ("circle", "sphere") if kind == "swap" else ("disc", "box")
    shape = spec.shape if shape_given else {("swap", 2): "circle", ("swap", 3): "sphere"}.get((kind, dim), "disc")
    if shape not in shapes:
        raise ScenarioError(
            "vehicles.shape", f"transitions = {kind!r} takes {' or '.join(map(repr, shapes))}, got {shape!r}"
        )
    if kind == "swap" and spec.extent is not None:
        raise ScenarioError("vehicles.extent", "is for transitions = 'random' (a swap's circle follows from spacing)")
    if 2 * spec.radius > spec.spacing:
        raise ScenarioError(
            "vehicles.spacing",
            f"{spec.spacing:g} m is less than 2 radius = {2 * spec.radius:g} m: vehicles would start in contact",
        )
    return spec.model_copy(update={"transitions": kind, "shape": shape})


def _seed(data: dict[str, Any]) -> int:
    """The scenario's seed for a generator (0 until validation reports a bad one)."""
    seed = data.get("seed", 0)
    return seed if isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0 else 0


def _goal_vehicles(
    data: dict[str, Any], spec: FleetSpec, fleet: Any, routed: dict[str, Any]
) -> dict[str, Any]:
    """The vehicles of transitions: a ``goal`` and ``speed`` each (none where ``routed`` has waypoints)."""
    given_any = data.get("leaders")
    given: dict[str, Any] = given_any if isinstance(given_any, dict) else {}
    vehicles = []
    for k, vid in enumerate(fleet.ids):
        v: dict[str, Any] = {"id": vid, "position": fleet.positions[k].tolist(), "radius": spec.radius}
        if vid not in routed and vid not in given:
            v["goal"] = fleet.goals[k].tolist()
            v["speed"] = spec.speed * (1.0 - spec.speed_spread * ((k * 0.6180339887498949) % 1.0))
        vehicles.append(v)
    out = {**data, "vehicles": vehicles, "leaders": {**routed, **given}, "fleet": spec.model_dump()}
    if "duration" not in data:
        end = reference_end([VehicleSpec.model_construct(**v) for v in vehicles], out["leaders"], _v_max(data))
        if end is not None:
            out["duration"] = default_duration(end)
    return out


def _expand_random(data: dict[str, Any], spec: FleetSpec, dim: int) -> dict[str, Any]:
    """``[vehicles]`` with ``transitions = "random"``: separated random starts and goals."""
    try:
        fleet = generate_transitions(
            spec.count, spec.shape, dim, spec.spacing, spec.extent, spec.leader_position, _seed(data)
        )
    except ValueError as exc:
        raise ScenarioError("vehicles.spacing", str(exc)) from None
    return _goal_vehicles(data, spec, fleet, {})


def _expand_swap(data: dict[str, Any], spec: FleetSpec, dim: int) -> dict[str, Any]:
    """``[vehicles]`` with ``shape = "circle" | "sphere"``: the antipodal swap (all leaders)."""
    need = 2 if spec.shape == "circle" else 3
    if dim != need:
        raise ScenarioError("vehicles.shape", f"{spec.shape!r} needs model.dimension = {need}, got {dim}")
    if spec.count < 2:
        raise ScenarioError("vehicles.count", "a swap needs at least 2 vehicles")
    fleet = generate_swap(spec.count, spec.shape, spec.spacing, spec.jitter, spec.leader_position, _seed(data))
    _check_start_apart(fleet.positions, fleet.positions, spec, _seed(data), places_checked=True)
    routed = _rotary_leaders(data, spec, fleet) if spec.route == "rotary" else {}
    return _goal_vehicles(data, spec, fleet, routed)


def _rotary_leaders(data: dict[str, Any], spec: FleetSpec, fleet: Any) -> dict[str, Any]:
    """The rotary route's waypoints per vehicle (``route = "rotary"``, a circle only)."""
    if spec.speed_spread > 0:
        raise ScenarioError("vehicles.speed_spread", "must be 0 with route = 'rotary' (one schedule for all)")
    ctrl = data.get("controller")
    avoid = ctrl.get("avoidance") if isinstance(ctrl, dict) else None
    margin_any = avoid.get("margin", AvoidanceSpec.model_fields["margin"].default) if isinstance(avoid, dict) else 0.0
    margin = float(margin_any) if isinstance(margin_any, (int, float)) and not isinstance(margin_any, bool) else 0.0
    keepout = 2 * spec.radius + max(margin, 0.0)
    if spec.rotary_shrink is None:
        shrink = rotary_shrink_default(spec.spacing, keepout)
    else:
        shrink = spec.rotary_shrink
    gap = (1.0 - shrink) * spec.spacing
    if gap < keepout:
        most = 1.0 - keepout / spec.spacing
        hint = f"at most {most:.3g}" if most >= 0 else "vehicles.spacing must exceed it"
        raise ScenarioError(
            "vehicles.rotary_shrink",
            f"{shrink:g} brings the references {gap:.3g} m apart, inside the keep-out "
            f"2 radius + margin = {keepout:.3g} m ({hint})",
        )
    centre = np.asarray(spec.leader_position, float) if spec.leader_position is not None else np.zeros(2)
    times, points = rotary_route(fleet.positions, fleet.goals, centre, fleet.radius, shrink, spec.speed)
    return {
        vid: {"waypoints": np.column_stack([times, points[k]]).tolist()}
        for k, vid in enumerate(fleet.ids)
    }


class Scenario(_Strict):
    """A whole run. See ``docs/scenarios.md`` for every key."""

    name: str = "custom"
    description: str = ""
    duration: float = Field(gt=0.0)
    seed: int = Field(0, ge=0)
    model: ModelSpec = Field(default_factory=ModelSpec)  # type: ignore[arg-type]
    vehicles: list[VehicleSpec] = Field(min_length=1)
    leaders: dict[str, LeaderSpec] = Field(default_factory=dict)
    formation: FormationSpec = Field(
        default_factory=lambda: FormationSpec(phases=[PhaseSpec(start=0.0)])
    )
    controller: ControllerSpec
    sensors: SensorSpec = Field(default_factory=SensorSpec)  # type: ignore[arg-type]
    sim: SimSpec = Field(default_factory=SimSpec)  # type: ignore[arg-type]
    network: NetworkSpec = Field(default_factory=NetworkSpec)  # type: ignore[arg-type]
    obstacles: list[ObstacleSpec] = Field(default_factory=list)
    #: the generator a ``[vehicles]`` table gave (the vehicles list is its expansion)
    fleet: FleetSpec | None = None
    #: the plant the vehicles are: the kinematic model, or robots in MuJoCo (``[mujoco]``)
    plant: Literal["kinematic", "mujoco"] = "kinematic"
    mujoco: MujocoSpec | None = None

    @model_validator(mode="after")
    def _plant_defaults(self) -> Scenario:
        # the physics plant's defaults are written out in a resolved scenario
        if self.plant == "mujoco" and self.mujoco is None:
            self.mujoco = MujocoSpec.model_validate({})
        return self

    @model_validator(mode="before")
    @classmethod
    def _generate(cls, data: Any) -> Any:
        return _default_duration(_expand_fleet(data))
    target: TargetSpec | None = None

    # -- derived -------------------------------------------------------------------------
    @property
    def horizon_steps(self) -> int:
        """N = T / δ (1 for controllers without a horizon)."""
        if self.controller.horizon is None:
            return 1
        return int(round(self.controller.horizon / self.controller.update_period))

    @property
    def plant_step(self) -> float:
        """Plant step, s (default δ / 10)."""
        return (
            self.sim.plant_step
            if self.sim.plant_step is not None
            else self.controller.update_period / 10
        )

    @property
    def n_x(self) -> int:
        d = self.model.dimension
        if self.model.type == "unicycle":
            return 3
        return 2 * d if self.model.type == "double_integrator" else d

    @property
    def n_u(self) -> int:
        return self.model.dimension

    @property
    def radii(self) -> list[float]:
        """Each vehicle's ``radius`` (m), in the order of ``vehicles``."""
        return [v.radius for v in self.vehicles]

    def to_toml(self) -> str:
        """The fully resolved scenario as TOML (defaults written out)."""
        data = self.model_dump(exclude_none=True)
        fleet = data.pop("fleet", None)
        if fleet is not None:
            data["vehicles"] = fleet  # write the generator, not its ten thousand vehicles
            if fleet.get("transitions") is not None:
                data.pop("leaders", None)  # the transitions' goals: regenerated from the generator
        return tomli_w.dumps(data)


# -- loading ---------------------------------------------------------------------------------
def _loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def quote(value: Any, width: int = 60) -> str:
    """``repr(value)``, cut to ``width`` characters (error lines quote a value, never a whole table)."""
    text = repr(value)
    return text if len(text) <= width else text[: width - 1] + "…"


def _explain(err: dict[str, Any]) -> str:
    kind = err["type"]
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "missing":
        return "required key is missing"
    msg = f"{err['msg'][0].lower()}{err['msg'][1:]}"
    if kind == "too_large":
        return msg
    if kind == "finite_number":
        return f"must be finite, got {quote(err.get('input'))}"
    got = err.get("input")
    if isinstance(got, dict):
        return f"{msg} (got a table)"
    return f"{msg} (got {quote(got)})"


def _error(exc: ValidationError, prefix: tuple[Any, ...] = ()) -> ScenarioError:
    """The first error of a ValidationError as one ScenarioError line."""
    err = exc.errors()[0]
    inner = (err.get("ctx") or {}).get("error")
    if isinstance(inner, ScenarioError):  # raised by a validator of ours
        return ScenarioError(inner.key, inner.message)
    return ScenarioError(_loc((*prefix, *err["loc"])), _explain(dict(err)))


def from_dict(data: dict[str, Any], allow_large: bool = False) -> Scenario:
    """Validate a scenario given as a dict (as parsed from TOML).

    Parameters
    ----------
    data : dict
    allow_large : bool
        Skip the memory estimate (:func:`flotilla.limits.check`), as ``--allow-large``.

    Raises
    ------
    ScenarioError
        Naming the first offending key.
    """
    if not isinstance(data, dict):
        raise ScenarioError("", f"a scenario is a table of keys, got {quote(data)}")
    # before the vehicles of a generator are made; a default duration is at least its margin
    limits.check(data if "duration" in data else {**data, "duration": DURATION_MARGIN}, allow_large)
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as exc:
        raise _error(exc) from None
    if "duration" not in data:  # the default duration (the references' end): before the log is made
        limits.check({**data, "duration": sc.duration}, allow_large)
    check(sc)
    return sc


def parse_value(text: str) -> Any:
    """Parse a ``--set`` value as a TOML value; a bare word is a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``key=value`` overrides (dotted keys; integers index lists) to a scenario dict."""
    for item in overrides:
        if "=" not in item:
            raise ScenarioError(item, "an override must look like key=value")
        key, text = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not all(p.strip() for p in parts):
            raise ScenarioError("--set", f"an override must look like key=value with a dotted key, got {quote(item)}")
        node: Any = data
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise ScenarioError(key, f"no list element {part!r}")
                if last:
                    node[int(part)] = parse_value(text)
                else:
                    node = node[int(part)]
            elif isinstance(node, dict):
                if last:
                    node[part] = parse_value(text)
                else:
                    node = node.setdefault(part, {})
            else:
                raise ScenarioError(key, f"{'.'.join(parts[:i])} is not a table")
    return data


def builtin_names() -> list[str]:
    """Names of the scenarios shipped with flotilla."""
    root = resources.files("flotilla") / "scenarios"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def read_dict(source: str | Path) -> dict[str, Any]:
    """Parse a built-in scenario name or a TOML file path into a dict."""
    src = str(source)
    if src in builtin_names():
        text = (resources.files("flotilla") / "scenarios" / f"{src}.toml").read_text()
        origin = src
    else:
        path = Path(src)
        if path.is_dir():
            raise ScenarioError("", f"{src!r} is a folder, not a scenario file")
        if not path.is_file():
            raise ScenarioError(
                "", f"no built-in scenario or file named {src!r} (see `flotilla list`)"
            )
        origin = str(path)
        try:
            text = path.read_bytes().decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ScenarioError("", f"{origin}: not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
        except OSError as exc:
            raise ScenarioError("", f"{origin}: cannot read: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("", f"{origin}: not valid TOML: {exc}") from None


def load(
    source: str | Path,
    overrides: list[str] | None = None,
    seed: int | None = None,
    allow_large: bool = False,
) -> Scenario:
    """Read, override and validate a scenario.

    Parameters
    ----------
    source : str or Path
        A built-in name (``flotilla list``) or a TOML file.
    overrides : list of str, optional
        ``key=value`` items.
    seed : int, optional
        Replaces ``seed``.
    allow_large : bool
        Skip the memory estimate (``--allow-large``).
    """
    data = read_dict(source)
    if overrides:
        apply_overrides(data, overrides)
    if seed is not None:
        data["seed"] = seed
    return from_dict(data, allow_large)


# -- cross-field checks ------------------------------------------------------------------------
def check(sc: Scenario) -> None:
    """Checks that involve several keys. Raises ScenarioError naming the key."""
    c = sc.controller
    d = sc.model.dimension
    family = _family(c.type)
    for key in family.requires:
        if getattr(c, key) is None:
            raise ScenarioError(
                f"controller.{key}", f"required key is missing (controller.type = {c.type!r})"
            )
    if c.horizon is not None:
        _check_horizon(c.horizon, c.update_period)
    if sc.duration < c.update_period:
        raise ScenarioError(
            "duration", f"must be at least controller.update_period, got {sc.duration}"
        )
    ps = sc.plant_step
    if (
        ps > c.update_period + 1e-12
        or abs(c.update_period / ps - round(c.update_period / ps)) > 1e-9
    ):
        raise ScenarioError(
            "sim.plant_step",
            f"must divide controller.update_period ({c.update_period} s), got {ps}",
        )
    ids = [v.id for v in sc.vehicles]
    seen: set[str] = set()
    for i, v in enumerate(sc.vehicles):
        if v.id in seen:
            raise ScenarioError(f"vehicles[{i}].id", f"duplicate vehicle id {v.id!r}")
        seen.add(v.id)
        if len(v.position) != d:
            raise ScenarioError(
                f"vehicles[{i}].position",
                f"has {len(v.position)} components, model.dimension is {d}",
            )
        if v.velocity is not None:
            if sc.model.type == "single_integrator":
                raise ScenarioError(
                    f"vehicles[{i}].velocity", "a single integrator has no velocity state"
                )
            if len(v.velocity) != d:
                raise ScenarioError(
                    f"vehicles[{i}].velocity",
                    f"has {len(v.velocity)} components, model.dimension is {d}",
                )
        check_finite(f"vehicles[{i}].position", v.position)
        if v.goal is not None:
            if len(v.goal) != d:
                raise ScenarioError(f"vehicles[{i}].goal", f"has {len(v.goal)} components, model.dimension is {d}")
            check_finite(f"vehicles[{i}].goal", v.goal)
            if v.leader is not None:
                raise ScenarioError(f"vehicles[{i}].goal", f"vehicle {v.id!r} follows {v.leader!r}; only leaders have a goal")
            if v.id in sc.leaders:
                raise ScenarioError(f"vehicles[{i}].goal", f"give either a goal or [leaders.{v.id}], not both")
        elif v.speed is not None:
            raise ScenarioError(f"vehicles[{i}].speed", "is the speed to the vehicle's goal: give a goal")
    for i, v in enumerate(sc.vehicles):
        if v.leader is not None:
            if v.leader not in seen:
                raise ScenarioError(f"vehicles[{i}].leader", f"vehicle {v.leader!r} does not exist")
            if v.leader == v.id:
                raise ScenarioError(
                    f"vehicles[{i}].leader", f"vehicle {v.id!r} cannot follow itself"
                )
    leader_of = {v.id: v.leader for v in sc.vehicles if v.leader is not None}
    rooted: set[str] = set()  # vehicles known to reach a root
    for i, v in enumerate(sc.vehicles):
        path = [v.id]
        on_path = {v.id}
        j = v.id
        while j in leader_of and j not in rooted:
            j = leader_of[j]
            if j in on_path:
                cycle = " -> ".join([*path[path.index(j) :], j])
                raise ScenarioError(
                    f"vehicles[{i}].leader", f"the leader graph has a cycle: {cycle}"
                )
            path.append(j)
            on_path.add(j)
        rooted.update(path)
    followers = set(leader_of)
    roots = [x for x in ids if x not in followers]
    for key, spec in sc.leaders.items():
        if key not in seen:
            raise ScenarioError(f"leaders.{key}", f"vehicle {key!r} does not exist")
        if key in followers:
            raise ScenarioError(f"leaders.{key}", f"vehicle {key!r} is a follower, not a leader")
        if spec.start is not None and len(spec.start) != d:
            raise ScenarioError(
                f"leaders.{key}.start", f"has {len(spec.start)} components, model.dimension is {d}"
            )
        if spec.waypoints is not None:
            if not spec.waypoints:
                raise ScenarioError(f"leaders.{key}.waypoints", "needs at least one waypoint")
            last = -math.inf
            for r, row in enumerate(spec.waypoints):
                if len(row) != d + 1:
                    raise ScenarioError(
                        f"leaders.{key}.waypoints[{r}]", f"must be [t, position ({d} values)]"
                    )
                if row[0] <= last:
                    raise ScenarioError(f"leaders.{key}.waypoints[{r}]", "times must increase")
                last = row[0]
            if spec.start is not None:
                raise ScenarioError(
                    f"leaders.{key}.start", "give either start (with phase velocities) or waypoints"
                )
    phases = sc.formation.phases
    if phases[0].start != 0.0:
        raise ScenarioError(
            "formation.phases[0].start", f"the first phase must start at 0, got {phases[0].start}"
        )
    for k, ph in enumerate(phases):
        if k and ph.start <= phases[k - 1].start:
            raise ScenarioError(f"formation.phases[{k}].start", "phase starts must increase")
        for vid, off in ph.offsets.items():
            if vid not in followers:
                raise ScenarioError(
                    f"formation.phases[{k}].offsets.{vid}", f"vehicle {vid!r} is not a follower"
                )
            if len(off) != d:
                raise ScenarioError(
                    f"formation.phases[{k}].offsets.{vid}",
                    f"has {len(off)} components, model.dimension is {d}",
                )
            check_finite(f"formation.phases[{k}].offsets.{vid}", off)
        for vid, vel in ph.leader_velocity.items():
            if vid not in roots:
                raise ScenarioError(
                    f"formation.phases[{k}].leader_velocity.{vid}",
                    f"vehicle {vid!r} is not a leader",
                )
            if len(vel) != d:
                raise ScenarioError(
                    f"formation.phases[{k}].leader_velocity.{vid}",
                    f"has {len(vel)} components, model.dimension is {d}",
                )
            spec2 = sc.leaders.get(vid)
            if spec2 is not None and spec2.waypoints is not None:
                raise ScenarioError(
                    f"formation.phases[{k}].leader_velocity.{vid}",
                    "leader follows waypoints; remove its phase velocities",
                )
    given = {v.id: v.offset for v in sc.vehicles if v.offset is not None}
    for i, v in enumerate(sc.vehicles):
        if v.offset is not None:
            if v.leader is None:
                raise ScenarioError(f"vehicles[{i}].offset", f"vehicle {v.id!r} is a leader; only followers have an offset")
            if len(v.offset) != d:
                raise ScenarioError(f"vehicles[{i}].offset", f"has {len(v.offset)} components, model.dimension is {d}")
    for vid in sorted(followers):
        if vid not in phases[0].offsets and vid not in given:
            raise ScenarioError(
                f"formation.phases[0].offsets.{vid}",
                f"follower {vid!r} needs a desired offset in the first phase",
            )
    _check_obstacles(sc)
    _check_workspace(sc)
    _check_avoidance(sc)
    _check_owned_keys(sc)
    _check_options(sc, family)
    family.check(sc)
    _check_network(sc)
    _check_plant(sc)
    family.check_plant(sc)
    nx, nu = sc.n_x, sc.n_u
    for key, vec, size in (
        ("Q", c.Q, nx), ("Q_rel", c.Q_rel, nx), ("Q_leader", c.Q_leader, nx), ("P", c.P, nx), ("R", c.R, nu)
    ):
        if vec is None:
            continue
        if len(vec) != size:
            raise ScenarioError(
                f"controller.{key}", f"needs {size} diagonal entries, got {len(vec)}"
            )
        if any(x < 0 or not math.isfinite(x) for x in vec):
            raise ScenarioError(f"controller.{key}", "entries must be finite and non-negative")
    if c.R is not None and min(c.R) <= 0:
        raise ScenarioError("controller.R", "entries must be positive")
    if c.P is not None and min(c.P) <= 0 and c.terminal_set is not None:
        raise ScenarioError("controller.P", "must be positive definite with a terminal set")
    if c.terminal_set is not None and c.solver in ("daqp", "osqp"):
        raise ScenarioError(
            "controller.solver",
            f"{c.solver!r} cannot impose controller.terminal_set (use 'clarabel', 'casadi' or 'auto')",
        )


def _family(kind: str) -> Any:
    """The registered family of ``controller.type``."""
    try:
        return registry.get(kind)
    except KeyError:
        known = ", ".join(repr(t) for t in registry.types())
        raise ScenarioError("controller.type", f"unknown controller type {kind!r} (known: {known})") from None


def _check_owned_keys(sc: Scenario) -> None:
    """Keys that belong to another family than the scenario's are errors."""
    c = sc.controller
    for fam in registry.families():
        if c.type in fam.controller_types:
            continue
        for key in fam.owns:
            node: Any = sc
            for part in key.split("."):
                if isinstance(node, list):  # a key of list items (``vehicles.goal``): set in any
                    node = next((x for x in (getattr(n, part, None) for n in node) if x is not None), None)
                else:
                    node = getattr(node, part, None)
            if node is not None:
                kinds = " or ".join(repr(t) for t in fam.controller_types)
                raise ScenarioError(key, f"only used with controller.type = {kinds} (got {c.type!r})")


def _check_options(sc: Scenario, family: Any) -> None:
    """``[controller.options]`` against the family's ``options`` model (none: the table is an error)."""
    c = sc.controller
    spec = getattr(family, "options", None)
    if spec is None:
        if c.options is not None:
            raise ScenarioError("controller.options", f"not used by controller.type = {c.type!r}")
        return
    try:
        spec.model_validate(c.options or {})
    except ValidationError as exc:
        err = exc.errors()[0]
        raise ScenarioError(_loc(("controller", "options", *err["loc"])), _explain(dict(err))) from None


def _check_plant(sc: Scenario) -> None:
    """``plant`` and ``[mujoco]`` together; the plant's own checks are the family's (``check_plant``)."""
    if sc.plant != "mujoco":
        if sc.mujoco is not None:
            raise ScenarioError("mujoco", f"only used with plant = 'mujoco' (got {sc.plant!r})")
        return
    if sc.model.type != "unicycle":
        raise ScenarioError(
            "plant",
            f"'mujoco' drives differential-drive robots: needs model.type = 'unicycle' (got {sc.model.type!r})",
        )


def corridor_obstacle(sc: Scenario) -> str | None:
    """Why linear safe corridors cannot keep this scenario's vehicles apart (None: they can)."""
    c = sc.controller
    if c.type != "drhc":
        return f"'corridor' is built for controller.type = 'drhc', not {c.type!r}"
    if c.model == "relative" and any(v.leader is not None for v in sc.vehicles):
        return "'corridor' needs every vehicle to plan absolute positions: followers with controller.model = 'absolute'"
    if sc.model.type == "double_integrator" and c.u_max is None:
        return "'corridor' of double integrators needs an input bound, controller.u_max"
    if sc.model.type not in ("double_integrator", "single_integrator"):
        return f"'corridor' is built for integrator models, not {sc.model.type!r}"
    return None


def keepout_mode(sc: Scenario) -> str:
    """``controller.avoidance.mode`` as resolved: the given one, else "corridor" where it applies, else "soft"."""
    a = sc.controller.avoidance
    if a is not None and a.mode is not None:
        return a.mode
    return "corridor" if corridor_obstacle(sc) is None else "soft"


def _check_avoidance(sc: Scenario) -> None:
    """``[controller.avoidance]``: the DRHC family, with a QP solver and no terminal set."""
    a = sc.controller.avoidance
    if a is None or a.mode == "off":
        return
    if a.mode == "corridor":
        why = corridor_obstacle(sc)
        if why is not None:
            raise ScenarioError("controller.avoidance.mode", why)
    if keepout_mode(sc) == "corridor" and a.planes != "predicted" and "planes" in a.model_fields_set:
        raise ScenarioError(
            "controller.avoidance.planes", "is for the modes 'soft', 'hard' and 'exact' (corridors build their own planes)"
        )
    c = sc.controller
    if c.type == "fblin_mpc":
        if a.vehicles and a.planes == "predicted" and "planes" in a.model_fields_set:
            raise ScenarioError("controller.avoidance.planes", "the FL-MPC sends no predictions: its robots keep out with 'voronoi' cells")
        if a.mode == "exact":
            raise ScenarioError("controller.avoidance.mode", "'exact' is for DRHC; the FL-MPC takes 'soft' or 'hard'")
        return
    if c.type not in ("drhc", "centralized"):
        raise ScenarioError("controller.avoidance", f"keep-out rows are built for controller.type = 'drhc', 'centralized' or 'fblin_mpc', not {c.type!r}")
    if c.solver == "casadi":
        raise ScenarioError("controller.solver", "'casadi' cannot impose controller.avoidance (use a QP solver)")
    if c.terminal_set is not None:
        raise ScenarioError("controller.terminal_set", "cannot be combined with controller.avoidance")


def _check_workspace(sc: Scenario) -> None:
    """``model.workspace``: one ``[min, max]`` per axis, min < max, every start inside."""
    w = sc.model.workspace
    if w is None:
        return
    key, d = "model.workspace", sc.model.dimension
    if len(w) != d or any(len(a) != 2 for a in w):
        raise ScenarioError(key, f"needs one [min, max] per axis ({d} for model.dimension = {d}), got {quote(w)}")
    for a, (lo, hi) in enumerate(w):
        if not lo < hi:
            raise ScenarioError(key, f"axis {a}: min must be below max, got [{lo}, {hi}]")
    for i, v in enumerate(sc.vehicles):
        if any(not lo <= p <= hi for p, (lo, hi) in zip(v.position, w)):
            raise ScenarioError(key, f"does not contain vehicle {v.id!r}'s start {quote(v.position)} (vehicles[{i}])")


def _check_obstacles(sc: Scenario) -> None:
    for i, ob in enumerate(sc.obstacles):
        key = f"obstacles[{i}]"
        if sc.model.dimension != 2:
            raise ScenarioError(
                key,
                f"obstacles need a planar model (model.dimension = 2), got {sc.model.dimension}",
            )
        if len(ob.center) != 2:
            raise ScenarioError(f"{key}.center", f"needs 2 values, got {len(ob.center)}")
        if ob.shape == "circle":
            if ob.radius is None:
                raise ScenarioError(f"{key}.radius", "a circle needs a radius")
            if ob.size is not None:
                raise ScenarioError(f"{key}.size", "a circle has a radius, not a size")
        else:
            if ob.size is None or len(ob.size) != 2 or min(ob.size) <= 0:
                raise ScenarioError(
                    f"{key}.size", "a box needs size = [width, height], both positive"
                )
            if ob.radius is not None:
                raise ScenarioError(f"{key}.radius", "a box has a size, not a radius")
    for i, v in enumerate(sc.vehicles):
        for j, shape in enumerate(make_obstacles(sc)):
            if float(shape.distance(np.asarray(v.position[:2], float))) <= 0.0:
                raise ScenarioError(
                    f"vehicles[{i}].position", f"vehicle {v.id!r} starts inside obstacles[{j}]"
                )


def make_obstacles(sc: Scenario) -> list[Obstacle]:
    """The scenario's obstacles as :mod:`flotilla.world` objects."""
    out: list[Obstacle] = []
    for ob in sc.obstacles:
        c = np.asarray(ob.center, float)
        if ob.shape == "circle":
            assert ob.radius is not None
            out.append(Circle(c, float(ob.radius)))
        else:
            assert ob.size is not None
            out.append(Box(c, np.asarray(ob.size, float)))
    return out


def _check_network(sc: Scenario) -> None:
    """Checks of ``[network]``: finite values, outages of existing vehicles, in order."""
    net = sc.network
    for key in ("delay", "jitter", "reorder_delay"):
        v = getattr(net, key)
        if v is not None and not math.isfinite(v):
            raise ScenarioError(f"network.{key}", f"must be finite, got {v}")
    ids = {v.id for v in sc.vehicles}
    last: dict[str, float] = {}
    for i, o in enumerate(net.outages):
        key = f"network.outages[{i}]"
        if o.vehicle not in ids:
            raise ScenarioError(f"{key}.vehicle", f"vehicle {o.vehicle!r} does not exist")
        if not math.isfinite(o.start) or o.start >= sc.duration:
            raise ScenarioError(f"{key}.start", f"must be before the end of the run ({sc.duration} s), got {o.start}")
        if o.end is not None and not (math.isfinite(o.end) and o.end > o.start):
            raise ScenarioError(f"{key}.end", f"must be after start ({o.start} s), got {o.end}")
        if o.start < last.get(o.vehicle, -math.inf):
            raise ScenarioError(f"{key}.start", f"overlaps an earlier outage of vehicle {o.vehicle!r}")
        last[o.vehicle] = math.inf if o.end is None else o.end


def _check_horizon(horizon: float, update_period: float) -> None:
    if horizon < update_period - 1e-12:
        raise ScenarioError(
            "controller.horizon",
            f"must be at least controller.update_period ({update_period} s), got {horizon}",
        )
    ratio = horizon / update_period
    if abs(ratio - round(ratio)) > 1e-9:
        raise ScenarioError(
            "controller.horizon",
            f"must be a whole number of update periods ({update_period} s), got {horizon}",
        )


def check_finite(key: str, values: list[float]) -> None:
    """Raise ScenarioError naming ``key`` unless every value is finite."""
    if not all(math.isfinite(x) for x in values):
        raise ScenarioError(key, "values must be finite")
