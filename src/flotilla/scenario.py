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

import tomli_w
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from flotilla.errors import ScenarioError

#: controller types that need ``controller.horizon`` and ``controller.kappa``
RECEDING_HORIZON = ("drhc", "centralized")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class ModelSpec(_Strict):
    """``[model]``: vehicle dynamics."""

    type: Literal["double_integrator", "single_integrator", "unicycle"] = "double_integrator"
    dimension: int = Field(1, ge=1, le=3)
    # unicycle only (the wheeled family, Kamel & Zhang 2015)
    v_max: float | None = Field(None, gt=0.0)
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


#: controller types of the wheeled family (unicycles)
WHEELED = ("fblin_mpc", "nmpc")


class AvoidanceSpec(_Strict):
    """``[controller.avoidance]``: keep-out of vehicles and obstacles (DRHC, see docs/avoidance.md)."""

    mode: Literal["off", "soft", "hard", "exact"] = "soft"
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
    exact_steps: int = Field(2, ge=1)
    exact_neighbors: int = Field(2, ge=1)
    big_m: float = Field(100.0, gt=0.0)  # m


class ControllerSpec(_Strict):
    """``[controller]``: the controller family and its settings."""

    type: Literal["drhc", "centralized", "consensus", "fblin_mpc", "nmpc", "fukushima"] = "drhc"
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
    consensus: ConsensusSpec | None = None
    fblin: FBLinSpec | None = None
    apf: APFSpec | None = None
    nmpc: NMPCSpec | None = None
    fukushima: FukushimaSpec | None = None
    avoidance: AvoidanceSpec | None = None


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
    #: "circle" / "sphere": ``count`` independent vehicles swapping to antipodal points
    shape: Literal["line", "grid", "v", "circle", "sphere"] = "line"
    spacing: float = Field(1.0, gt=0.0)
    jitter: float = Field(0.0, ge=0.0)
    leader_position: list[float] | None = None
    radius: float = Field(0.25, gt=0.0)  # m, every generated vehicle's ``radius``
    #: m/s, "circle" / "sphere": each goal is approached along a straight reference at this speed
    speed: float = Field(1.0, gt=0.0)


def _expand_fleet(data: Any) -> Any:
    """Before validation: replace a ``[vehicles]`` generator table by the vehicles it makes."""
    if not isinstance(data, dict):
        return data
    if "fleet" in data:
        raise ScenarioError("fleet", "is set by flotilla from a [vehicles] generator table; remove it")
    if not isinstance(data.get("vehicles"), dict):
        return data
    from flotilla.formation.generate import generate_fleet

    try:
        spec = FleetSpec.model_validate(data["vehicles"])
    except ValidationError as exc:
        err = exc.errors()[0]
        raise ScenarioError(_loc(("vehicles", *err["loc"])), _explain(dict(err))) from None
    model = data.get("model", {}) if isinstance(data.get("model"), dict) else {}
    dim = model.get("dimension", 1)
    if spec.leader_position is not None and len(spec.leader_position) != dim:
        raise ScenarioError("vehicles.leader_position", f"has {len(spec.leader_position)} components, model.dimension is {dim}")
    if spec.shape in ("circle", "sphere"):
        return _expand_swap(data, spec, int(dim))
    try:
        fleet = generate_fleet(
            spec.count, spec.topology, spec.branching, spec.shape, int(dim), spec.spacing,
            spec.jitter, None if spec.leader_position is None else spec.leader_position,
            int(data.get("seed", 0)) if isinstance(data.get("seed", 0), int) else 0,
        )
    except ValueError as exc:
        raise ScenarioError("vehicles.shape", str(exc)) from None
    vehicles = []
    for k, vid in enumerate(fleet.ids):
        v: dict[str, Any] = {"id": vid, "position": fleet.positions[k].tolist(), "radius": spec.radius}
        if fleet.leaders[k] is not None:
            v["leader"] = fleet.leaders[k]
            v["offset"] = fleet.offset(k).tolist()
        vehicles.append(v)
    return {**data, "vehicles": vehicles, "fleet": spec.model_dump()}


def _expand_swap(data: dict[str, Any], spec: FleetSpec, dim: int) -> dict[str, Any]:
    """``[vehicles]`` with ``shape = "circle" | "sphere"``: the antipodal swap (all leaders)."""
    import numpy as np

    from flotilla.formation.generate import generate_swap

    need = 2 if spec.shape == "circle" else 3
    if dim != need:
        raise ScenarioError("vehicles.shape", f"{spec.shape!r} needs model.dimension = {need}, got {dim}")
    if spec.count < 2:
        raise ScenarioError("vehicles.count", "a swap needs at least 2 vehicles")
    seed = int(data.get("seed", 0)) if isinstance(data.get("seed", 0), int) else 0
    fleet = generate_swap(spec.count, spec.shape, spec.spacing, spec.jitter, spec.leader_position, seed)
    vehicles = [
        {"id": vid, "position": fleet.positions[k].tolist(), "radius": spec.radius}
        for k, vid in enumerate(fleet.ids)
    ]
    leaders = {}
    for k, vid in enumerate(fleet.ids):
        start, goal = fleet.positions[k], fleet.goals[k]
        arrive = float(np.linalg.norm(goal - start)) / spec.speed
        leaders[vid] = {"waypoints": [[0.0, *start.tolist()], [max(arrive, 1e-3), *goal.tolist()]]}
    given_any = data.get("leaders")
    given: dict[str, Any] = given_any if isinstance(given_any, dict) else {}
    return {**data, "vehicles": vehicles, "leaders": {**leaders, **given}, "fleet": spec.model_dump()}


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
        return _expand_fleet(data)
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
            if fleet.get("shape") in ("circle", "sphere"):
                data.pop("leaders", None)  # the swap's goals: regenerated from the generator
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


def _explain(err: dict[str, Any]) -> str:
    kind = err["type"]
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "missing":
        return "required key is missing"
    got = err.get("input")
    return f"{err['msg'][0].lower()}{err['msg'][1:]} (got {got!r})"


def from_dict(data: dict[str, Any]) -> Scenario:
    """Validate a scenario given as a dict (as parsed from TOML).

    Raises
    ------
    ScenarioError
        Naming the first offending key.
    """
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise ScenarioError(_loc(tuple(err["loc"])), _explain(dict(err))) from None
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
        if not path.is_file():
            raise ScenarioError(
                "", f"no built-in scenario or file named {src!r} (see `flotilla list`)"
            )
        text = path.read_text()
        origin = str(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("", f"{origin}: not valid TOML: {exc}") from None


def load(
    source: str | Path, overrides: list[str] | None = None, seed: int | None = None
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
    """
    data = read_dict(source)
    if overrides:
        apply_overrides(data, overrides)
    if seed is not None:
        data["seed"] = seed
    return from_dict(data)


# -- cross-field checks ------------------------------------------------------------------------
def check(sc: Scenario) -> None:
    """Checks that involve several keys. Raises ScenarioError naming the key."""
    c = sc.controller
    d = sc.model.dimension
    if c.type in RECEDING_HORIZON:
        for key in ("horizon", "kappa"):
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
        _finite(f"vehicles[{i}].position", v.position)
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
            _finite(f"formation.phases[{k}].offsets.{vid}", off)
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
    _check_avoidance(sc)
    _check_consensus(sc)
    _check_wheeled(sc)
    _check_fukushima(sc)
    _check_network(sc)
    _check_plant(sc)
    nx, nu = sc.n_x, sc.n_u
    for key, vec, size in (("Q", c.Q, nx), ("Q_rel", c.Q_rel, nx), ("P", c.P, nx), ("R", c.R, nu)):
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
    if c.type == "centralized" and c.terminal_set is not None:
        raise ScenarioError(
            "controller.terminal_set", "not supported by the centralized controller"
        )


def _check_avoidance(sc: Scenario) -> None:
    """``[controller.avoidance]``: the DRHC family, with a QP solver and no terminal set."""
    a = sc.controller.avoidance
    if a is None or a.mode == "off":
        return
    c = sc.controller
    if c.type == "fblin_mpc":
        if a.vehicles:
            raise ScenarioError("controller.avoidance.vehicles", "the FL-MPC keeps out of obstacles only: set it to false")
        if a.mode == "exact":
            raise ScenarioError("controller.avoidance.mode", "'exact' is for DRHC; the FL-MPC takes 'soft' or 'hard'")
        return
    if c.type not in ("drhc", "centralized"):
        raise ScenarioError("controller.avoidance", f"keep-out rows are built for controller.type = 'drhc', 'centralized' or 'fblin_mpc', not {c.type!r}")
    if c.solver == "casadi":
        raise ScenarioError("controller.solver", "'casadi' cannot impose controller.avoidance (use a QP solver)")
    if c.terminal_set is not None:
        raise ScenarioError("controller.terminal_set", "cannot be combined with controller.avoidance")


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
        for j, ob in enumerate(make_obstacles(sc)):
            import numpy as np

            if float(ob.distance(np.asarray(v.position[:2], float))) <= 0.0:
                raise ScenarioError(
                    f"vehicles[{i}].position", f"vehicle {v.id!r} starts inside obstacles[{j}]"
                )


def _check_consensus(sc: Scenario) -> None:
    """Checks of the consensus family: graph, configuration, target and obstacles."""
    import numpy as np

    from flotilla.formation.digraph import TARGET, TargetDigraph

    c = sc.controller
    if c.type != "consensus":
        if c.consensus is not None:
            raise ScenarioError("controller.consensus", f"only used with controller.type = 'consensus' (got {c.type!r})")
        if sc.target is not None:
            raise ScenarioError("target", f"only used with controller.type = 'consensus' (got {c.type!r})")
        return
    if sc.model.type != "single_integrator" or sc.model.dimension != 2:
        raise ScenarioError("model", "the consensus family needs model.type = 'single_integrator', model.dimension = 2")
    spec, tgt = c.consensus, sc.target
    if spec is None:
        raise ScenarioError("controller.consensus", "required table is missing (controller.type = 'consensus')")
    if tgt is None:
        raise ScenarioError("target", "required table is missing (controller.type = 'consensus')")
    if c.u_max is not None:
        raise ScenarioError("controller.u_max", "not used by the consensus family; bound the speed with controller.consensus.speed_max")
    for key, vec in (("target.position", tgt.position), ("target.velocity", tgt.velocity)):
        if len(vec) != 2:
            raise ScenarioError(key, f"needs 2 values, got {len(vec)}")
        _finite(key, vec)
    ids = [v.id for v in sc.vehicles]
    for i, v in enumerate(sc.vehicles):
        if v.id == TARGET:
            raise ScenarioError(f"vehicles[{i}].id", f"{TARGET!r} names the target node; choose another id")
        if v.leader is not None:
            raise ScenarioError(f"vehicles[{i}].leader", "not used by the consensus family (the graph is controller.consensus.neighbors)")
    phases = sc.formation.phases
    if len(phases) > 1 or phases[0].offsets or phases[0].leader_velocity:
        raise ScenarioError("formation", "not used by the consensus family (the configuration is controller.consensus.configuration)")
    for me, nbrs in spec.neighbors.items():
        key = f"controller.consensus.neighbors.{me}"
        if me not in ids:
            raise ScenarioError(key, f"vehicle {me!r} does not exist")
        for nb in nbrs:
            if nb == me:
                raise ScenarioError(key, f"vehicle {me!r} cannot listen to itself")
            if nb != TARGET and nb not in ids:
                raise ScenarioError(key, f"{nb!r} is neither a vehicle nor {TARGET!r}")
        if len(set(nbrs)) != len(nbrs):
            raise ScenarioError(key, "lists a neighbour twice")
    missing = TargetDigraph(tuple(ids), spec.neighbors).unreached()
    if missing:
        who = ", ".join(repr(m) for m in missing)
        raise ScenarioError(
            "controller.consensus.neighbors",
            f"no directed spanning tree rooted at the target: {who} "
            f"{'gets' if len(missing) == 1 else 'get'} no information from it, directly or through neighbours",
        )
    for vid, k in spec.configuration.items():
        key = f"controller.consensus.configuration.{vid}"
        if vid not in ids:
            raise ScenarioError(key, f"vehicle {vid!r} does not exist")
        if len(k) != 2:
            raise ScenarioError(key, f"needs 2 values, got {len(k)}")
        _finite(key, k)
    for vid in ids:
        if vid not in spec.configuration:
            raise ScenarioError(f"controller.consensus.configuration.{vid}", f"vehicle {vid!r} needs its desired offset k from the target")
    c0, vel = np.asarray(tgt.position, float), np.asarray(tgt.velocity, float)
    for j, ob in enumerate(sc.obstacles):
        if ob.shape != "circle" or ob.radius is None:
            raise ScenarioError(f"obstacles[{j}].shape", "the consensus family avoids circles only (circumscribe a box by a circle)")
        o, r = np.asarray(ob.center, float), float(ob.radius)
        if np.linalg.norm(c0 - o) <= r:
            raise ScenarioError("target.position", f"the target starts inside obstacles[{j}]")
        for vid in ids:
            a = c0 + np.asarray(spec.configuration[vid], float)
            d = vel * sc.duration
            tau = float(np.clip((o - a) @ d / (d @ d), 0.0, 1.0)) if d @ d > 0 else 0.0
            if np.linalg.norm(a + tau * d - o) <= r:
                where = "is inside" if tau == 0.0 else f"enters, at t = {tau * sc.duration:.3g} s,"
                raise ScenarioError(
                    f"controller.consensus.configuration.{vid}",
                    f"the desired place of vehicle {vid!r} (target + k = ({a[0]:g}, {a[1]:g})) {where} obstacles[{j}]",
                )


def _check_wheeled(sc: Scenario) -> None:
    """Checks of the wheeled family (unicycles; ``fblin_mpc`` and ``nmpc``)."""
    c = sc.controller
    uni = sc.model.type == "unicycle"
    if c.type not in WHEELED:
        for key in ("fblin", "apf", "nmpc"):
            if getattr(c, key) is not None:
                raise ScenarioError(
                    f"controller.{key}",
                    f"only used with controller.type = 'fblin_mpc' or 'nmpc' (got {c.type!r})",
                )
        if c.type == "fukushima":
            return  # unicycles of the fukushima family: see _check_fukushima
        if uni:
            raise ScenarioError(
                "model.type",
                f"a unicycle needs controller.type = 'fblin_mpc' or 'nmpc' (got {c.type!r})",
            )
        for key in ("v_max", "omega_max", "body_radius"):
            # a resolved scenario.toml writes defaults out: only a non-default value is an error
            if getattr(sc.model, key) != ModelSpec.model_fields[key].default:
                raise ScenarioError(f"model.{key}", "only used with model.type = 'unicycle'")
        if sc.formation.frame != "world":
            raise ScenarioError("formation.frame", "'leader' needs model.type = 'unicycle'")
        for i, v in enumerate(sc.vehicles):
            if v.heading is not None:
                raise ScenarioError(f"vehicles[{i}].heading", "only unicycles have a heading")
        for key, spec in sc.leaders.items():
            if spec.path is not None:
                raise ScenarioError(
                    f"leaders.{key}.path",
                    "paths are for unicycle leaders (use waypoints or phase velocities)",
                )
        return
    table = "fblin" if c.type == "fblin_mpc" else "nmpc"
    if not uni:
        raise ScenarioError(
            "model.type", f"controller.type = {c.type!r} needs model.type = 'unicycle'"
        )
    if sc.model.dimension != 2:
        raise ScenarioError(
            "model.dimension", f"a unicycle moves in the plane: needs 2, got {sc.model.dimension}"
        )
    drhc_only = (
        "model",
        "horizon",
        "kappa",
        "Q",
        "Q_rel",
        "R",
        "terminal_cost",
        "P",
        "terminal_set",
        "u_max",
        "padding",
        "compatibility",
        "preview",
        "solver",
    )
    for key in drhc_only:
        # a resolved scenario.toml writes defaults out: only a non-default value is an error
        if key in c.model_fields_set and getattr(c, key) != ControllerSpec.model_fields[key].default:
            raise ScenarioError(
                f"controller.{key}",
                f"not used by controller.type = {c.type!r} (see [controller.{table}])",
            )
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
            _check_path(f"leaders.{key}.path", spec.path, sc.duration)
    for k, ph in enumerate(sc.formation.phases):
        if ph.leader_velocity:
            raise ScenarioError(
                f"formation.phases[{k}].leader_velocity",
                "unicycle leaders follow a path (leaders.<id>.path)",
            )
    r = sc.model.body_radius
    if r > 0:
        import numpy as np

        obstacles = make_obstacles(sc)
        for i, v in enumerate(sc.vehicles):
            for j, ob in enumerate(obstacles):
                if float(ob.distance(np.asarray(v.position, float))) <= r:
                    raise ScenarioError(
                        f"vehicles[{i}].position",
                        f"vehicle {v.id!r} (body radius {r} m) starts touching obstacles[{j}]",
                    )


def _check_fukushima(sc: Scenario) -> None:
    """Checks of the fukushima family, Assumption 1 included (unless ``allow_unsafe``)."""
    c = sc.controller
    if c.type != "fukushima":
        if c.fukushima is not None:
            raise ScenarioError(
                "controller.fukushima", f"only used with controller.type = 'fukushima' (got {c.type!r})"
            )
        return
    spec = c.fukushima
    key = "controller.fukushima"
    if spec is None:
        raise ScenarioError(key, "required table is missing (controller.type = 'fukushima')")
    if sc.model.type != "unicycle" or sc.model.dimension != 2:
        raise ScenarioError(
            "model", "the fukushima family needs model.type = 'unicycle', model.dimension = 2"
        )
    for name in ("v_max", "omega_max"):
        if getattr(sc.model, name) is not None:
            raise ScenarioError(
                f"model.{name}",
                "not used by the fukushima family ((v, ω) follow from w; bound w with controller.fukushima.w_max)",
            )
    for name in ("model", "horizon", "kappa", "Q", "Q_rel", "R", "terminal_cost", "P",
                 "terminal_set", "u_max", "padding", "compatibility", "preview", "solver"):  # fmt: skip
        # a resolved scenario.toml writes defaults out: only a non-default value is an error
        if name in c.model_fields_set and getattr(c, name) != ControllerSpec.model_fields[name].default:
            raise ScenarioError(
                f"controller.{name}", f"not used by controller.type = 'fukushima' (see [{key}])"
            )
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
        _finite(f"{key}.offsets.{vid}", off)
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
    _finite(f"{key}.leader.position", ld.position)
    _finite(f"{key}.leader.heading", [ld.heading])
    if ld.path is not None:
        _check_path(f"{key}.leader.path", ld.path, sc.duration)
    if spec.solver == "enumerate" and spec.collision:
        groups = spec.horizon * (len(ids) - 1) * (4 if spec.encoding == "paper" else 2)
        if groups > 16:
            raise ScenarioError(
                f"{key}.solver",
                f"'enumerate' would solve 2^{groups} QPs per update (the oracle is for short horizons and few followers)",
            )
    import numpy as np

    from flotilla.control.fukushima import ASSUMPTION_1, assumption1, leader_of_spec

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


def _check_path(key: str, path: Any, duration: float) -> None:
    """Geometry of one ``[leaders.<id>.path]``."""
    vectors: dict[str, list[float]] = {}
    for name in ("center", "amplitude", "radii", "start", "velocity"):
        if hasattr(path, name):
            vectors[name] = getattr(path, name)
    for name, vec in vectors.items():
        if len(vec) != 2:
            raise ScenarioError(f"{key}.{name}", f"needs 2 values, got {len(vec)}")
        _finite(f"{key}.{name}", vec)
    if path.type == "ellipse" and min(path.radii) <= 0:
        raise ScenarioError(f"{key}.radii", "semi-axes must be positive")
    if path.type in ("circle", "ellipse") and path.rate == 0:
        raise ScenarioError(
            f"{key}.rate", "must not be 0 (a unicycle cannot track a standing point)"
        )
    if path.type == "line" and path.velocity[0] == 0 and path.velocity[1] == 0:
        raise ScenarioError(
            f"{key}.velocity", "must not be zero (a unicycle cannot track a standing point)"
        )
    if path.type == "figure_eight" and path.amplitude[0] == 0 and path.amplitude[1] == 0:
        raise ScenarioError(f"{key}.amplitude", "must not be zero")
    if path.type == "spline":
        rows = path.waypoints
        if len(rows) < 2:
            raise ScenarioError(f"{key}.waypoints", f"needs at least 2 waypoints, got {len(rows)}")
        last = -math.inf
        for r, row in enumerate(rows):
            if len(row) != 3:
                raise ScenarioError(f"{key}.waypoints[{r}]", "must be [t, x, y]")
            _finite(f"{key}.waypoints[{r}]", row)
            if row[0] <= last:
                raise ScenarioError(f"{key}.waypoints[{r}]", "times must increase")
            last = row[0]
        if rows[0][0] > 0:
            raise ScenarioError(
                f"{key}.waypoints[0]", f"the first time must be <= 0, got {rows[0][0]}"
            )
        if rows[-1][0] < duration:
            raise ScenarioError(
                f"{key}.waypoints[{len(rows) - 1}]",
                f"the last time must be >= duration ({duration} s), got {rows[-1][0]}",
            )
        if path.boundary == "periodic" and rows[0][1:] != rows[-1][1:]:
            raise ScenarioError(
                f"{key}.boundary", "'periodic' needs the first and last positions equal"
            )


def make_obstacles(sc: Scenario) -> list[Any]:
    """The scenario's obstacles as :mod:`flotilla.world` objects."""
    import numpy as np

    from flotilla.world import Box, Circle

    out: list[Any] = []
    for ob in sc.obstacles:
        c = np.asarray(ob.center, float)
        if ob.shape == "circle":
            assert ob.radius is not None
            out.append(Circle(c, float(ob.radius)))
        else:
            assert ob.size is not None
            out.append(Box(c, np.asarray(ob.size, float)))
    return out


def _check_plant(sc: Scenario) -> None:
    """Checks of ``plant`` and ``[mujoco]``: values, timestep, PID stability, start poses."""
    if sc.plant != "mujoco":
        if sc.mujoco is not None:
            raise ScenarioError("mujoco", f"only used with plant = 'mujoco' (got {sc.plant!r})")
        return
    if sc.model.type != "unicycle":
        raise ScenarioError(
            "plant",
            f"'mujoco' drives differential-drive robots: needs model.type = 'unicycle' (got {sc.model.type!r})",
        )
    m = sc.mujoco if sc.mujoco is not None else MujocoSpec.model_validate({})
    for key in MujocoSpec.model_fields:
        value = getattr(m, key)
        if isinstance(value, float) and not math.isfinite(value):
            raise ScenarioError(f"mujoco.{key}", f"must be finite, got {value}")
    if m.timestep > 0.005:
        raise ScenarioError(
            "mujoco.timestep",
            f"at most 0.005 s (the contacts and the wheel PIDs need a fine step), got {m.timestep}",
        )
    ps = sc.plant_step
    ratio = ps / m.timestep
    if abs(ratio - round(ratio)) > 1e-6:
        raise ScenarioError(
            "mujoco.timestep", f"must divide the plant step sim.plant_step ({ps:g} s), got {m.timestep}"
        )
    if not 0.02 <= m.wheel_radius <= 0.5:
        raise ScenarioError("mujoco.wheel_radius", f"must be within [0.02, 0.5] m, got {m.wheel_radius}")
    if not 0.05 <= m.half_axle <= 2.0:
        raise ScenarioError("mujoco.half_axle", f"must be within [0.05, 2] m, got {m.half_axle}")
    import numpy as np

    from flotilla.sim.mujoco_plant import (
        footprint_clearance,
        footprints_overlap,
        settings_from_scenario,
    )

    rb = settings_from_scenario(sc).robot
    J = rb.wheel_inertia()
    if m.kp * m.timestep / J > 1.0:
        raise ScenarioError(
            "mujoco.kp",
            f"too large for mujoco.timestep: kp·timestep/J = {m.kp * m.timestep / J:.3g} > 1 "
            f"(J = {J:.3g} kg·m² per wheel); the discrete speed loop would go unstable",
        )
    if m.kd / (m.timestep * J) > 0.5:
        raise ScenarioError(
            "mujoco.kd",
            f"too large for mujoco.timestep: kd/(timestep·J) = {m.kd / (m.timestep * J):.3g} > 0.5 "
            f"(J = {J:.3g} kg·m² per wheel); the derivative term would go unstable",
        )
    back, front, hw = rb.footprint()
    R = math.hypot(max(-back, front), hw)  # circumscribed circle about the axle midpoint
    obstacles = make_obstacles(sc)
    poses: list[Any] = []
    for i, v in enumerate(sc.vehicles):
        p = np.array([*v.position, 0.0 if v.heading is None else v.heading], float)
        poses.append(p)
        if v.heading is not None:
            gap = footprint_clearance(p, rb, obstacles)
        else:
            gap = min((float(o.distance(p[:2])) - R for o in obstacles), default=math.inf)
        if gap <= 0:
            raise ScenarioError(
                f"vehicles[{i}].position",
                f"vehicle {v.id!r} starts touching an obstacle in the physics plant "
                f"(robot outline {front - back:.3g} m × {2 * hw:.3g} m)",
            )
        for j in range(i if m.robot_collisions else 0):
            w = sc.vehicles[j]
            if v.heading is not None and w.heading is not None:
                hit = footprints_overlap(p, poses[j], rb)
            else:
                hit = bool(np.hypot(*(p[:2] - poses[j][:2])) < 2 * R)
            if hit:
                raise ScenarioError(
                    f"vehicles[{i}].position",
                    f"vehicle {v.id!r} starts overlapping vehicle {w.id!r} in the physics plant "
                    f"(robot outline {front - back:.3g} m × {2 * hw:.3g} m)",
                )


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


def _finite(key: str, values: list[float]) -> None:
    if not all(math.isfinite(x) for x in values):
        raise ScenarioError(key, "values must be finite")
