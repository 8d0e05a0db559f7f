"""The family interface: what a controller family gives :func:`flotilla.build.build`.

A family turns a validated :class:`~flotilla.scenario.Scenario` into
:class:`FleetParts` (model, error model, vehicles, initial states, controllers and the
family's part of ``meta``); :func:`flotilla.build.build` adds what every family shares
(sensors, network, schedule, plant) and makes one
:class:`~flotilla.sim.simulator.Simulator`. The family also checks the scenario keys
that only it reads (:meth:`Family.check`, run by :func:`flotilla.scenario.check`), adds
its metrics to the common ones (:meth:`Family.metrics`, run by
:func:`flotilla.metrics.compute` from a saved Result alone) and may name benchmark
suites (:meth:`Family.bench_suites`, run by ``flotilla bench``).

A family is registered once (:func:`flotilla.registry.register`, or an entry point in
the group ``flotilla.families``); ``controller.type`` picks it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import BaseModel

from flotilla.control.base import Controller
from flotilla.errors import ScenarioError
from flotilla.families.physics import check_mujoco
from flotilla.models.base import Array, VehicleModel
from flotilla.scenario import ControllerSpec, Scenario, check_finite
from flotilla.sim.result import Result
from flotilla.sim.simulator import ErrorModel


@dataclass
class FleetParts:
    """What a family builds from a scenario; :func:`flotilla.build.build` does the rest.

    Parameters
    ----------
    model : VehicleModel
        Every vehicle's dynamics.
    errors : ErrorModel
        The true error of each vehicle, for the log (a
        :class:`~flotilla.formation.spec.Formation` for leader-follower families).
    vehicles : tuple of str
        Vehicle ids in state order.
    x0 : ndarray, shape (n_vehicles, n_x)
        Initial states.
    controllers : list of Controller
        Together they command every vehicle exactly once.
    pairs : list of (str, str)
        ``(follower, leader)`` pairs whose relative error the formation metrics measure.
    leaders : list of str
        Vehicles weighted with ``Q`` (the others with ``Q_rel``) in ``closed_loop_cost``.
    Q, Q_rel : ndarray, shape (n_e, n_e), optional
        Weights of a leader's / a follower's error in ``closed_loop_cost`` (default:
        the identity, ``n_e`` the size of an error row).
    R : ndarray, shape (n_u, n_u), optional
        Weight of the inputs in ``closed_loop_cost`` (default: the identity).
    meta : dict
        The family's own entries of the run's ``meta`` (JSON-ready), read back by its
        metrics; they override the common ones.
    family : str, optional
        ``meta["family"]`` (default: the family's name).
    """

    model: VehicleModel
    errors: ErrorModel
    vehicles: tuple[str, ...]
    x0: Array
    controllers: list[Controller]
    pairs: list[tuple[str, str]] = field(default_factory=list)
    leaders: list[str] = field(default_factory=list)
    Q: Array | None = None
    Q_rel: Array | None = None
    R: Array | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    family: str | None = None


def offset_steps(sc: Scenario) -> dict[str, list[float]]:
    """Per follower, the phase starts at which its own desired offset changes (s); only followers that step.

    A phase that names no offset for a follower keeps the one before (the first phase's
    offset may come from the vehicle's ``offset``). The string gain leaves these steps out
    (:func:`flotilla.formation_metrics.string_gain`): a follower's own step is not an error
    passed down the chain.
    """
    formation = getattr(sc, "formation", None)
    phases = list(getattr(formation, "phases", None) or [])
    if not phases:
        return {}
    current: dict[str, list[float]] = {v.id: list(v.offset) for v in sc.vehicles if v.offset is not None}
    current.update({k: list(v) for k, v in phases[0].offsets.items()})
    out: dict[str, list[float]] = {}
    for ph in phases[1:]:
        for vid, off in ph.offsets.items():
            if vid in current and list(off) != current[vid]:
                out.setdefault(vid, []).append(float(ph.start))
            current[vid] = list(off)
    return out


def make_meta(sc: Scenario, family: Family, parts: FleetParts) -> dict[str, Any]:
    """A run's ``meta``: the common entries from the scenario and the parts, then the family's.

    Every metric of :mod:`flotilla.metrics` reads only this (and the Result's arrays),
    so a run made by hand with :class:`~flotilla.sim.simulator.Simulator` gets the
    same metrics when it is given ``make_meta`` of its parts.
    """
    n_e = int(np.asarray(parts.x0).shape[1])
    n_u = int(parts.model.n_u)
    eye_e, eye_u = np.eye(n_e), np.eye(n_u)

    def weight(W: Array | None, eye: Array) -> list[list[float]]:
        return (eye if W is None else np.asarray(W, float)).tolist()

    meta: dict[str, Any] = {
        "scenario": sc.name,
        "seed": sc.seed,
        "controller": sc.controller.type,
        "family": parts.family if parts.family is not None else family.name,
        "update_period": sc.controller.update_period,
        "duration": sc.duration,
        "pairs": [[f, j] for f, j in parts.pairs],
        "offset_steps": offset_steps(sc),
        "leaders": list(parts.leaders),
        "Q": weight(parts.Q, eye_e),
        "Q_rel": weight(parts.Q_rel, eye_e),
        "R": weight(parts.R, eye_u),
    }
    # the bounds a figure draws (|u_i| <= u_max, the speed <= v_max), where the scenario has them
    u_max = getattr(sc.controller, "u_max", None)
    if isinstance(u_max, int | float):
        meta["u_max"] = float(u_max)
    if sc.model.v_max is not None:
        meta["v_max"] = float(sc.model.v_max)
    meta.update(parts.meta)
    return meta


class Family:
    """A controller family: subclass it, set the class attributes, override what you need.

    Attributes
    ----------
    name : str
        The family's name (``meta["family"]`` of its runs by default).
    controller_types : tuple of str
        The ``controller.type`` values it builds.
    owns : tuple of str
        Dotted scenario keys only this family reads (``"controller.consensus"``,
        ``"target"``): :func:`flotilla.scenario.check` rejects them, set, in a
        scenario of another family.
    requires : tuple of str
        Keys of ``[controller]`` it needs (``"horizon"``): a missing one is an error
        naming it.
    options : pydantic model class, optional
        The schema of ``[controller.options]``, the settings of a family that has no
        table of its own in :mod:`flotilla.scenario` (none: the table is an error).
        Validated with the scenario; read with :meth:`settings`.
    headline : tuple of str
        The metrics a sweep's grid table shows by default (``flotilla sweep``; ``--show``
        picks others), those a run has.
    """

    name: str = ""
    controller_types: tuple[str, ...] = ()
    owns: tuple[str, ...] = ()
    requires: tuple[str, ...] = ()
    options: type[BaseModel] | None = None
    headline: tuple[str, ...] = (
        "formation_error_final", "place_error_final", "vehicle_collisions", "obstacle_collisions", "unfinished",
        "fallbacks",
    )

    def settings(self, sc: Scenario) -> Any:
        """``[controller.options]`` validated by :attr:`options` (defaults filled in)."""
        if self.options is None:
            raise ValueError(f"family {self.name!r} declares no options")
        return self.options.model_validate(sc.controller.options or {})

    def check(self, sc: Scenario) -> None:
        """Cross-key checks of a scenario of this family; raise ScenarioError naming the key."""

    def check_plant(self, sc: Scenario) -> None:
        """Checks of ``plant`` and ``[mujoco]`` (the MuJoCo plant's by default)."""
        check_mujoco(sc)

    def parts(self, sc: Scenario) -> FleetParts:
        """Model, error model, vehicles, initial states, controllers and meta of a scenario."""
        raise NotImplementedError(f"family {self.name!r} does not build runs")

    def metrics(self, r: Result) -> dict[str, Any]:
        """The family's metrics from a Result alone (merged into and overriding the common ones)."""
        return {}

    def bench_suites(self) -> Mapping[str, Callable[[bool], list[Any]]]:
        """Benchmark suites ``name -> suite(quick) -> list of Record`` (none by default)."""
        return {}


# -- checks several families share ------------------------------------------------------------
def controller_keys_unused(sc: Scenario, keys: Sequence[str], where: str) -> None:
    """Reject ``[controller]`` keys given a non-default value that the family does not read.

    A resolved ``scenario.toml`` writes defaults out: only a non-default value is an error.
    """
    c = sc.controller
    for key in keys:
        if key in c.model_fields_set and getattr(c, key) != ControllerSpec.model_fields[key].default:
            raise ScenarioError(f"controller.{key}", f"not used by controller.type = {c.type!r} ({where})")


#: ``[controller]`` keys of the receding-horizon (DRHC, centralized) family
DRHC_KEYS = (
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
    # string stability (flotilla.control.drhc.terms)
    "topology",
    "Q_leader",
    "move_weight",
    "spacing",
    "headway",
    "input_reference",
)


def check_path(key: str, path: Any, duration: float) -> None:
    """Geometry of one ``[leaders.<id>.path]`` (or a virtual leader's path)."""
    vectors: dict[str, list[float]] = {}
    for name in ("center", "amplitude", "radii", "start", "velocity"):
        if hasattr(path, name):
            vectors[name] = getattr(path, name)
    for name, vec in vectors.items():
        if len(vec) != 2:
            raise ScenarioError(f"{key}.{name}", f"needs 2 values, got {len(vec)}")
        check_finite(f"{key}.{name}", vec)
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
            check_finite(f"{key}.waypoints[{r}]", row)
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


def check_no_state_limits(sc: Scenario, where: str) -> None:
    """``model.v_max`` and ``model.workspace`` in a family whose problems have no state limits."""
    for key in ("v_max", "workspace"):
        if getattr(sc.model, key) is not None:
            raise ScenarioError(f"model.{key}", f"not used by {where}")


def check_not_unicycle(sc: Scenario) -> None:
    """Keys of unicycles (heading, paths, leader frame, turn-rate limit) in a non-unicycle family."""
    c = sc.controller
    if sc.model.type == "unicycle":
        raise ScenarioError(
            "model.type",
            f"a unicycle needs controller.type = 'fblin_mpc' or 'nmpc' (got {c.type!r})",
        )
    from_model = type(sc.model).model_fields
    for key in ("omega_max", "body_radius"):
        # a resolved scenario.toml writes defaults out: only a non-default value is an error
        if getattr(sc.model, key) != from_model[key].default:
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
