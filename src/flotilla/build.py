"""Turn a validated :class:`~flotilla.scenario.Scenario` into a simulator: one :func:`build`.

The scenario's family (``controller.type``, looked up in :mod:`flotilla.registry`)
makes the :class:`~flotilla.families.base.FleetParts`; everything the families share
is added here: the sensors (``[sensors]``), the network (``[network]``), the schedule
(``sim.schedule``), the plant (``plant``, ``[mujoco]``) and the run's ``meta``
(:func:`~flotilla.families.base.make_meta`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from flotilla import registry
from flotilla.families.base import Family, FleetParts, make_meta
from flotilla.families.physics import mujoco_settings
from flotilla.models.base import VehicleModel
from flotilla.scenario import Scenario, make_obstacles
from flotilla.sim.mujoco_plant import MujocoPlantFactory, describe
from flotilla.sim.network import FaultModel, Network, Outage
from flotilla.sim.result import Result
from flotilla.sim.sensors import NoiseSpec, Sensors
from flotilla.sim.simulator import ErrorModel, Simulator


@dataclass
class Run:
    """Everything built from one scenario."""

    scenario: Scenario
    model: VehicleModel
    formation: ErrorModel  # a Formation for the leader-follower families
    simulator: Simulator
    parts: FleetParts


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


def plant_factory(sc: Scenario) -> MujocoPlantFactory:
    """The plant factory of a scenario with ``plant = "mujoco"``."""
    return MujocoPlantFactory(
        mujoco_settings(sc), make_obstacles(sc), [v.id for v in sc.vehicles]
    )


def family_of(sc: Scenario) -> Family:
    """The registered family of ``controller.type``."""
    family: Family = registry.get(sc.controller.type)
    return family


def build(sc: Scenario, parts: FleetParts | None = None) -> Run:
    """Build the simulator of a scenario (nothing runs yet).

    Parameters
    ----------
    sc : Scenario
        Validated (:func:`flotilla.scenario.load`).
    parts : FleetParts, optional
        The family's parts, when the caller made them itself (e.g. with recording
        controllers); default ``family.parts(sc)``.
    """
    family = family_of(sc)
    if parts is None:
        parts = family.parts(sc)
    meta = make_meta(sc, family, parts)
    meta.setdefault("radii", sc.radii)  # collisions and min_pair_distance (flotilla.formation_metrics)
    factory = None
    if sc.plant == "mujoco":
        factory = plant_factory(sc)
        meta["plant"] = describe(factory.settings)
    sim = Simulator(
        parts.model,
        parts.errors,
        parts.vehicles,
        parts.x0,
        parts.controllers,
        make_sensors(sc, parts.model, parts.vehicles),
        make_network(sc),
        sc.duration,
        sc.controller.update_period,
        sc.plant_step,
        meta=meta,
        schedule=sc.sim.schedule,
        plant_factory=factory,
        keep_plans=sc.sim.keep_plans,
    )
    return Run(sc, parts.model, parts.errors, sim, parts)


def simulate(sc: Scenario, progress: Callable[[int, int], None] | None = None) -> Result:
    """Build and run a scenario."""
    return build(sc).simulator.run(progress)
