"""The MuJoCo plant's part of a scenario: its settings from ``[mujoco]`` and their checks.

Shared by every family (the default :meth:`~flotilla.families.base.Family.check_plant`) and by
:func:`flotilla.build.plant_factory`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from flotilla.errors import ScenarioError
from flotilla.scenario import MujocoSpec, Scenario, make_obstacles
from flotilla.sim.mujoco_plant import (
    MujocoSettings,
    PIDGains,
    RobotSpec,
    footprint_clearance,
    footprints_overlap,
)


def mujoco_settings(sc: Scenario) -> MujocoSettings:
    """The :class:`~flotilla.sim.mujoco_plant.MujocoSettings` of ``[mujoco]`` (defaults without one)."""
    m = sc.mujoco if sc.mujoco is not None else MujocoSpec.model_validate({})
    robot = RobotSpec(
        wheel_radius=m.wheel_radius,
        half_axle=m.half_axle,
        mass=m.mass,
        friction=m.friction,
        torque_max=m.torque_max,
        wheel_speed_max=m.wheel_speed_max,
    )
    return MujocoSettings(
        robot=robot,
        pid=PIDGains(m.kp, m.ki, m.kd),
        timestep=m.timestep,
        encoder_noise_std=m.encoder_noise_std,
        pose_noise_std=m.pose_noise_std,
        heading_noise_std=m.heading_noise_std,
        obstacle_height=m.obstacle_height,
        robot_collisions=m.robot_collisions,
        seed=sc.seed,
    )


def check_mujoco(sc: Scenario) -> None:
    """Checks of ``[mujoco]``: values, timestep, PID stability, start poses (``plant = "mujoco"``)."""
    if sc.plant != "mujoco":
        return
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
    rb = mujoco_settings(sc).robot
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
