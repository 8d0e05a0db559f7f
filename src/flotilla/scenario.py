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
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from flotilla.errors import ScenarioError

#: controller types that need ``controller.horizon`` and ``controller.kappa``
RECEDING_HORIZON = ("drhc", "centralized")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class ModelSpec(_Strict):
    """``[model]``: vehicle dynamics."""

    type: Literal["double_integrator", "single_integrator"] = "double_integrator"
    dimension: int = Field(1, ge=1, le=3)


class VehicleSpec(_Strict):
    """``[[vehicles]]``: one vehicle."""

    id: str = Field(min_length=1)
    position: list[float]
    velocity: list[float] | None = None
    leader: str | None = None

    @field_validator("id", "leader", mode="before")
    @classmethod
    def _ids_as_text(cls, v: Any) -> Any:
        # an id written as a bare number (e.g. --set vehicles.1.leader=3) means the same id
        return str(v) if isinstance(v, int) and not isinstance(v, bool) else v


class LeaderSpec(_Strict):
    """``[leaders.<id>]``: a leader's reference."""

    start: list[float] | None = None
    waypoints: list[list[float]] | None = None


class PhaseSpec(_Strict):
    """``[[formation.phases]]``: offsets and leader velocities from ``start`` on."""

    start: float = Field(ge=0.0)
    offsets: dict[str, list[float]] = Field(default_factory=dict)
    leader_velocity: dict[str, list[float]] = Field(default_factory=dict)


class FormationSpec(_Strict):
    """``[formation]``."""

    phases: list[PhaseSpec] = Field(min_length=1)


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


class ControllerSpec(_Strict):
    """``[controller]``: the controller family and its settings."""

    type: Literal["drhc", "centralized", "consensus"] = "drhc"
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
    consensus: ConsensusSpec | None = None


class SensorSpec(_Strict):
    """``[sensors]``: white Gaussian measurement noise (standard deviations)."""

    absolute_position_std: float = Field(0.0, ge=0.0)
    absolute_velocity_std: float = Field(0.0, ge=0.0)
    relative_position_std: float = Field(0.0, ge=0.0)
    relative_velocity_std: float = Field(0.0, ge=0.0)


class SimSpec(_Strict):
    """``[sim]``: integration and logging."""

    plant_step: float | None = Field(None, gt=0.0)


class ObstacleSpec(_Strict):
    """``[[obstacles]]``: a circle (``radius``) or an axis-aligned box (``size``) in the plane."""

    shape: Literal["circle", "box"]
    center: list[float]
    radius: float | None = Field(None, gt=0.0)
    size: list[float] | None = None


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
    obstacles: list[ObstacleSpec] = Field(default_factory=list)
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
        return 2 * d if self.model.type == "double_integrator" else d

    @property
    def n_u(self) -> int:
        return self.model.dimension

    def to_toml(self) -> str:
        """The fully resolved scenario as TOML (defaults written out)."""
        return tomli_w.dumps(self.model_dump(exclude_none=True))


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
    for i, v in enumerate(sc.vehicles):
        path = [v.id]
        j = v.id
        while j in leader_of:
            j = leader_of[j]
            if j in path:
                cycle = " -> ".join([*path[path.index(j) :], j])
                raise ScenarioError(
                    f"vehicles[{i}].leader", f"the leader graph has a cycle: {cycle}"
                )
            path.append(j)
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
    for vid in sorted(followers):
        if vid not in phases[0].offsets:
            raise ScenarioError(
                f"formation.phases[0].offsets.{vid}",
                f"follower {vid!r} needs a desired offset in the first phase",
            )
    _check_obstacles(sc)
    _check_consensus(sc)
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
