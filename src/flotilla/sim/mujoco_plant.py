"""The physics plant: differential-drive robots in MuJoCo.

Each vehicle is a two-wheeled differential-drive robot like the Pioneer 3-DX: a
box chassis on a free joint, two driven wheels on hinge joints (radius ``r``,
half axle ``b``), a passive rear caster (a frictionless ball, the way a swivel
caster acts on the floor) and a torque motor per wheel. The floor is a plane;
the scenario's obstacles become static boxes and cylinders.

The plant has the interface of :class:`flotilla.sim.plant.Plant`: :attr:`MujocoPlant.x`
holds the poses ``(x, y, θ)`` and :meth:`MujocoPlant.advance` applies every
vehicle's ``(v, ω)`` for one plant step. Inside a step::

    (v, ω) ──► set-points  ω_R = (v + ω b) / r,  ω_L = (v − ω b) / r
               (both scaled by the same factor to the motor's speed limit: the curvature is kept)
           ──► ramped at the acceleration limit (the firmware's)
           ──► PID per wheel at the physics rate, torque clipped to the motor's limit
           ──► MuJoCo steps ──► pose read back from the chassis' free joint

The pose is that of the axle midpoint; θ is the chassis yaw, unwrapped so it is
continuous like the kinematic plant's. The controllers are unchanged: they see
``(x, y, θ)`` exactly as from the kinematic plant (optionally with read-back
noise), and nothing of the wheels.

MuJoCo is imported when a plant is built, so this module (its dataclasses and
geometry) imports without it. For a fixed model and fixed inputs MuJoCo is
deterministic; the optional noise comes from a generator seeded by the run.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flotilla.models.base import Array, VehicleModel

# collision bits: robots and the world (floor, obstacles); see MujocoSettings.robot_collisions
_WORLD, _ROBOT = 1, 2


@dataclass(frozen=True)
class RobotSpec:
    """Geometry, masses, friction and motor limits of one differential-drive robot.

    The defaults are a Pioneer 3-DX-like robot (about 9 kg, 0.44 m × 0.37 m).

    Parameters
    ----------
    wheel_radius : float
        r, m.
    half_axle : float
        b, half the distance between the wheels' mid-planes, m.
    wheel_width : float
        m.
    mass : float
        Total mass, kg: 6.7 % in each wheel, 3.3 % in the caster, the rest in the chassis.
    friction : float
        Sliding friction coefficient between a wheel and the floor.
    torque_max : float
        Motor torque limit at the wheel, N·m.
    wheel_speed_max : float
        Wheel-speed limit of the set-points, rad/s.
    accel_max : float
        Ramp of the set-points, m/s² at the rim: a robot's two set-points move
        together along a straight line towards the commanded ones, the faster wheel
        by at most ``accel_max / r`` rad/s per second (so from rest the curvature is
        the commanded one all along), like the acceleration limit of a robot's motor
        firmware; it keeps the robot from pitching onto its caster and spinning its
        wheels when a command jumps.
    armature : float
        Reflected rotor inertia of motor and gearbox at the wheel, kg·m².
    damping : float
        Viscous friction of motor and gearbox at the wheel, N·m·s/rad.
    chassis_length, chassis_height : float
        Chassis box, m (its width fills the space between the wheels).
    chassis_offset : float
        x of the chassis centre ahead of the axle, m (negative: behind).
    caster_offset : float
        x of the caster ahead of the axle, m (negative: behind).
    """

    wheel_radius: float = 0.095
    half_axle: float = 0.16
    wheel_width: float = 0.045
    mass: float = 9.0
    friction: float = 0.9
    torque_max: float = 2.5
    wheel_speed_max: float = 12.6
    accel_max: float = 2.0
    armature: float = 0.005
    damping: float = 0.02
    chassis_length: float = 0.44
    chassis_height: float = 0.20
    chassis_offset: float = -0.04
    caster_offset: float = -0.20

    @property
    def wheel_mass(self) -> float:
        """Mass of one wheel, kg."""
        return 0.0667 * self.mass

    @property
    def caster_mass(self) -> float:
        """Mass of the caster, kg."""
        return 0.0333 * self.mass

    @property
    def chassis_mass(self) -> float:
        """Mass of the chassis, kg."""
        return self.mass - 2 * self.wheel_mass - self.caster_mass

    @property
    def chassis_half_width(self) -> float:
        """Half width of the chassis box (1 cm from each wheel), m."""
        return self.half_axle - 0.5 * self.wheel_width - 0.01

    @property
    def caster_radius(self) -> float:
        """Radius of the caster ball, m."""
        return 0.4 * self.wheel_radius

    def footprint(self) -> tuple[float, float, float]:
        """The robot's outline seen from above, a rectangle in its own frame.

        Returns
        -------
        back, front, half_width : float
            x of the rear and front edges (axle at 0, forward positive) and the half
            width including the wheels, m.
        """
        back = min(
            self.chassis_offset - 0.5 * self.chassis_length,
            self.caster_offset - self.caster_radius,
            -self.wheel_radius,
        )
        front = max(self.chassis_offset + 0.5 * self.chassis_length, self.wheel_radius)
        return back, front, self.half_axle + 0.5 * self.wheel_width

    def wheel_inertia(self) -> float:
        """Inertia one wheel's PID sees when the robot drives straight, kg·m².

        Half the robot's mass at the rim (``m r² / 2``), the wheel's own inertia
        and the armature.
        """
        r = self.wheel_radius
        return 0.5 * self.mass * r * r + 0.5 * self.wheel_mass * r * r + self.armature


@dataclass(frozen=True)
class PIDGains:
    """Gains of the wheel-speed PID (error in rad/s, output in N·m).

    Parameters
    ----------
    kp : float
        N·m·s/rad.
    ki : float
        N·m/rad.
    kd : float
        N·m·s²/rad (on the measured speed, so set-point steps do not kick).
    """

    kp: float = 1.5
    ki: float = 20.0
    kd: float = 0.0


@dataclass(frozen=True)
class MujocoSettings:
    """Everything the physics plant needs besides the initial poses.

    Parameters
    ----------
    robot : RobotSpec
    pid : PIDGains
    timestep : float
        Physics and PID period, s; divides the plant step.
    encoder_noise_std : float
        Std of white noise on the wheel speeds the PID measures, rad/s.
    pose_noise_std, heading_noise_std : float
        Std of white noise on the read-back position (m) and heading (rad).
    obstacle_height : float
        Height of the obstacles, m.
    robot_collisions : bool
        Robots collide with each other (they always collide with obstacles).
    settle_time : float
        Physics time before t = 0 with the wheels held at rest, s.
    seed : int
        Seeds the noise.
    """

    robot: RobotSpec = field(default_factory=RobotSpec)
    pid: PIDGains = field(default_factory=PIDGains)
    timestep: float = 0.001
    encoder_noise_std: float = 0.0
    pose_noise_std: float = 0.0
    heading_noise_std: float = 0.0
    obstacle_height: float = 0.5
    robot_collisions: bool = True
    settle_time: float = 0.2
    seed: int = 0

    @property
    def noisy(self) -> bool:
        """True when any noise is on."""
        return max(self.encoder_noise_std, self.pose_noise_std, self.heading_noise_std) > 0


# -- geometry -----------------------------------------------------------------------------
def _yaw_quat(theta: float) -> str:
    return f"{math.cos(theta / 2):.17g} 0 0 {math.sin(theta / 2):.17g}"


def mjcf(
    settings: MujocoSettings,
    x0: Array,
    obstacles: Sequence[Any] = (),
    names: Sequence[str] | None = None,
) -> str:
    """The MJCF (MuJoCo XML) of a floor, the obstacles and one robot per pose.

    Parameters
    ----------
    settings : MujocoSettings
    x0 : ndarray, shape (n_vehicles, 3)
        Initial poses ``(x, y, θ)``, m and rad.
    obstacles : sequence of flotilla.world.Circle or flotilla.world.Box
        Become cylinders and boxes of height ``settings.obstacle_height``.
    names : sequence of str, optional
        Vehicle ids (default ``0, 1, ...``), used in body and joint names.

    Returns
    -------
    str

    Examples
    --------
    >>> import numpy as np
    >>> xml = mjcf(MujocoSettings(), np.array([[0.0, 0.0, 0.0]]))
    >>> xml.count("<motor ")
    2
    """
    rb = settings.robot
    x0 = np.asarray(x0, float).reshape(-1, 3)
    ids = [str(k) for k in range(len(x0))] if names is None else [str(n) for n in names]
    r, b, w = rb.wheel_radius, rb.half_axle, rb.wheel_width
    hz = 0.5 * rb.chassis_height
    cz = 0.04 + hz - r  # chassis bottom 4 cm above the floor
    rc = rb.caster_radius
    caster_z = rc - r
    rob_bits = (_ROBOT, _WORLD) if not settings.robot_collisions else (_ROBOT | _WORLD,) * 2
    world_bits = (_WORLD, _ROBOT) if not settings.robot_collisions else (_ROBOT | _WORLD,) * 2
    fr = f"{rb.friction:.17g} 0.005 0.0001"
    lines = [
        '<mujoco model="flotilla">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{settings.timestep:.17g}" integrator="implicitfast"/>',
        "  <worldbody>",
        f'    <geom name="floor" type="plane" size="0 0 0.05" friction="{fr}" '
        f'contype="{world_bits[0]}" conaffinity="{world_bits[1]}" rgba="0.85 0.85 0.8 1"/>',
    ]
    h = 0.5 * settings.obstacle_height
    for j, ob in enumerate(obstacles):
        c = np.asarray(ob.center, float)
        bits = f'contype="{world_bits[0]}" conaffinity="{world_bits[1]}"'
        if hasattr(ob, "radius"):
            lines.append(
                f'    <geom name="obstacle{j}" type="cylinder" pos="{c[0]:.17g} {c[1]:.17g} {h:.17g}" '
                f'size="{float(ob.radius):.17g} {h:.17g}" {bits} rgba="0.5 0.5 0.5 1"/>'
            )
        else:
            s = 0.5 * np.asarray(ob.size, float)
            lines.append(
                f'    <geom name="obstacle{j}" type="box" pos="{c[0]:.17g} {c[1]:.17g} {h:.17g}" '
                f'size="{s[0]:.17g} {s[1]:.17g} {h:.17g}" {bits} rgba="0.5 0.5 0.5 1"/>'
            )
    bits = f'contype="{rob_bits[0]}" conaffinity="{rob_bits[1]}"'
    for vid, (x, y, th) in zip(ids, x0):
        n = f"robot_{vid}"
        lines += [
            f'    <body name="{n}" pos="{x:.17g} {y:.17g} {r:.17g}" quat="{_yaw_quat(float(th))}">',
            f'      <freejoint name="{n}_root"/>',
            f'      <geom name="{n}_chassis" type="box" pos="{rb.chassis_offset:.17g} 0 {cz:.17g}" '
            f'size="{0.5 * rb.chassis_length:.17g} {rb.chassis_half_width:.17g} {hz:.17g}" '
            f'mass="{rb.chassis_mass:.17g}" {bits} rgba="0.75 0.1 0.1 1"/>',
            f'      <geom name="{n}_caster" type="sphere" pos="{rb.caster_offset:.17g} 0 {caster_z:.17g}" '
            f'size="{rc:.17g}" mass="{rb.caster_mass:.17g}" condim="1" priority="1" {bits}/>',
        ]
        for side, sy in (("left", b), ("right", -b)):
            lines += [
                f'      <body name="{n}_{side}_wheel" pos="0 {sy:.17g} 0">',
                f'        <joint name="{n}_{side}" type="hinge" axis="0 1 0" '
                f'armature="{rb.armature:.17g}" damping="{rb.damping:.17g}"/>',
                f'        <geom name="{n}_{side}_tyre" type="ellipsoid" '
                f'size="{r:.17g} {0.5 * w:.17g} {r:.17g}" mass="{rb.wheel_mass:.17g}" friction="{fr}" '
                f'condim="3" {bits} rgba="0.1 0.1 0.1 1"/>',
                "      </body>",
            ]
        lines.append("    </body>")
    lines += ["  </worldbody>", "  <actuator>"]
    tm = rb.torque_max
    for vid in ids:
        for side in ("left", "right"):
            lines.append(
                f'    <motor name="robot_{vid}_{side}" joint="robot_{vid}_{side}" gear="1" '
                f'ctrlrange="{-tm:.17g} {tm:.17g}"/>'
            )
    lines += ["  </actuator>", "</mujoco>"]
    return "\n".join(lines) + "\n"


def footprints_overlap(p: Array, q: Array, spec: RobotSpec, margin: float = 0.0) -> bool:
    """Whether two robots' outlines (:meth:`RobotSpec.footprint`) at poses ``p`` and ``q`` overlap.

    Separating-axis test of the two rectangles, each grown by ``margin`` (m).

    Examples
    --------
    >>> import numpy as np
    >>> s = RobotSpec()
    >>> footprints_overlap(np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.0, 0.0]), s)
    True
    >>> footprints_overlap(np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), s)
    False
    """
    a, c = _corners(p, spec, margin), _corners(q, spec, margin)
    for poly in (a, c):
        for k in range(4):
            e = poly[(k + 1) % 4] - poly[k]
            n = np.array([-e[1], e[0]])
            pa, pc = a @ n, c @ n
            if pa.max() < pc.min() or pc.max() < pa.min():
                return False
    return True


def footprint_clearance(pose: Array, spec: RobotSpec, obstacles: Sequence[Any]) -> float:
    """Smallest distance from the robot's outline at ``pose`` to the obstacles, m.

    Measured from the outline's corners and edge midpoints (negative: a sample
    point is inside an obstacle); ``inf`` without obstacles. Conservative enough
    for a start check: it misses only an obstacle corner poking into an edge.
    """
    if not obstacles:
        return math.inf
    pts = _corners(pose, spec, 0.0)
    pts = np.vstack([pts, 0.5 * (pts + np.roll(pts, -1, axis=0)), np.asarray(pose, float)[None, :2]])
    return float(min(np.min(ob.distance(pts)) for ob in obstacles))


def _corners(pose: Array, spec: RobotSpec, margin: float) -> Array:
    back, front, hw = spec.footprint()
    local = np.array(
        [
            [back - margin, -hw - margin],
            [front + margin, -hw - margin],
            [front + margin, hw + margin],
            [back - margin, hw + margin],
        ]
    )
    x, y, th = (float(v) for v in pose[:3])
    c, s = math.cos(th), math.sin(th)
    R = np.array([[c, -s], [s, c]])
    return local @ R.T + np.array([x, y])


# -- wheels -------------------------------------------------------------------------------
def wheel_setpoints(v: Array, omega: Array, spec: RobotSpec) -> tuple[Array, bool]:
    """Wheel-speed set-points ``(ω_L, ω_R)`` (rad/s) of commands ``(v, ω)``.

    Where a wheel would exceed ``spec.wheel_speed_max`` both of the robot's
    set-points are scaled by the same factor, so the path's curvature is kept.

    Parameters
    ----------
    v, omega : ndarray, shape (n,)
        m/s and rad/s.
    spec : RobotSpec

    Returns
    -------
    setpoints : ndarray, shape (n, 2)
        Left and right, rad/s.
    saturated : bool
        True when any robot's set-points were scaled.

    Examples
    --------
    >>> import numpy as np
    >>> sp, sat = wheel_setpoints(np.array([0.95]), np.array([0.0]), RobotSpec())
    >>> sp.round(6).tolist(), sat
    ([[10.0, 10.0]], False)
    """
    r, b = spec.wheel_radius, spec.half_axle
    v = np.asarray(v, float)
    omega = np.asarray(omega, float)
    sp = np.stack([(v - omega * b) / r, (v + omega * b) / r], axis=-1)
    peak = np.abs(sp).max(axis=-1)
    over = peak > spec.wheel_speed_max
    if over.any():
        scale = np.where(over, spec.wheel_speed_max / np.where(over, peak, 1.0), 1.0)
        sp = sp * scale[:, None]
    return sp, bool(over.any())


class WheelPID:
    """Speed PID of ``n`` wheels, vectorized, with the torque clipped and the integrator clamped.

    ``τ = kp e + ki ∫e dt − kd dω/dt`` with ``e = ω_set − ω``; while the output
    is clipped and the error would drive it further, the integrator holds
    (conditional integration, so a saturated wheel does not wind up).

    Parameters
    ----------
    gains : PIDGains
    dt : float
        Period, s.
    limit : float
        Torque limit, N·m.
    n : int
        Number of wheels.

    Examples
    --------
    >>> import numpy as np
    >>> pid = WheelPID(PIDGains(kp=1.0, ki=10.0, kd=0.0), 0.001, 2.0, 2)
    >>> pid.update(np.array([1.0, 5.0]), np.array([0.0, 0.0])).tolist()
    [1.01, 2.0]
    """

    def __init__(self, gains: PIDGains, dt: float, limit: float, n: int) -> None:
        self.gains = gains
        self.dt = float(dt)
        self.limit = float(limit)
        self.integral = np.zeros(n)
        self._last: Array | None = None

    def reset(self) -> None:
        """Forget the integral and the last measurement."""
        self.integral[:] = 0.0
        self._last = None

    def update(self, setpoint: Array, measured: Array) -> Array:
        """Torques (N·m) for set-points and measured speeds (rad/s), shape (n,)."""
        g = self.gains
        e = setpoint - measured
        integral = self.integral + e * self.dt
        d = np.zeros_like(e) if self._last is None else (measured - self._last) / self.dt
        self._last = measured.copy()
        tau = g.kp * e + g.ki * integral - g.kd * d
        clipped = np.clip(tau, -self.limit, self.limit)
        windup = (clipped != tau) & (np.sign(e) == np.sign(tau))
        self.integral = np.where(windup, self.integral, integral)
        return clipped


# -- the plant ----------------------------------------------------------------------------
class MujocoPlant:
    """All vehicles as differential-drive robots in one MuJoCo world.

    Parameters
    ----------
    x0 : ndarray, shape (n_vehicles, 3)
        Initial poses ``(x, y, θ)``, m and rad.
    step : float
        Plant step, s: each :meth:`advance` holds the inputs for this long; a
        multiple of ``settings.timestep``.
    settings : MujocoSettings
    obstacles : sequence of flotilla.world.Circle or flotilla.world.Box
    names : sequence of str, optional
        Vehicle ids (for the MJCF's names).
    record : bool
        Keep the per-step history (:meth:`history`): set-points, wheel speeds,
        torques and the body's speed and turn rate.

    Attributes
    ----------
    x : ndarray, shape (n_vehicles, 3)
        The poses read back after the last step (with the read-back noise, if any).
    x_true : ndarray, shape (n_vehicles, 3)
        The same without noise.
    t : float
        Plant time, s (0 after settling).
    model, data : mujoco.MjModel, mujoco.MjData
    xml : str
        The MJCF of the world.
    """

    def __init__(
        self,
        x0: Array,
        step: float,
        settings: MujocoSettings | None = None,
        obstacles: Sequence[Any] = (),
        names: Sequence[str] | None = None,
        record: bool = False,
    ) -> None:
        import mujoco

        self._mj = mujoco
        self.settings = s = settings if settings is not None else MujocoSettings()
        x0 = np.array(x0, dtype=float).reshape(-1, 3)
        V = x0.shape[0]
        self.n_vehicles = V
        self.step = float(step)
        self.substeps = int(round(self.step / s.timestep))
        if self.substeps < 1 or abs(self.substeps * s.timestep - self.step) > 1e-9 * self.step:
            raise ValueError(
                f"the physics timestep ({s.timestep} s) must divide the plant step ({self.step} s)"
            )
        self.xml = mjcf(s, x0, obstacles, names)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        ids = [str(k) for k in range(V)] if names is None else [str(n) for n in names]
        jid = mujoco.mj_name2id
        J = mujoco.mjtObj.mjOBJ_JOINT
        roots = [jid(m, J, f"robot_{v}_root") for v in ids]
        qa = np.array([m.jnt_qposadr[j] for j in roots])
        va = np.array([m.jnt_dofadr[j] for j in roots])
        self._qxy = np.stack([qa, qa + 1], axis=1)
        self._qquat = np.stack([qa + 3, qa + 4, qa + 5, qa + 6], axis=1)
        self._vlin = np.stack([va, va + 1], axis=1)
        self._vyaw = va + 5  # angular velocity of a free joint is in the body frame
        wheels = [jid(m, J, f"robot_{v}_{side}") for v in ids for side in ("left", "right")]
        self._wdof = np.array([m.jnt_dofadr[j] for j in wheels])
        A = mujoco.mjtObj.mjOBJ_ACTUATOR
        self._act = np.array(
            [mujoco.mj_name2id(m, A, f"robot_{v}_{side}") for v in ids for side in ("left", "right")]
        )
        # who owns each geom: -1 floor, -2 obstacle, k robot k
        body_robot = np.full(m.nbody, -1, dtype=int)
        for k, v in enumerate(ids):
            root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"robot_{v}")
            body_robot[np.asarray(m.body_rootid) == root] = k
        owner = body_robot[np.asarray(m.geom_bodyid)]
        for g in range(m.ngeom):
            if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith("obstacle"):
                owner[g] = -2
        self._owner = owner
        self.pid = WheelPID(s.pid, s.timestep, s.robot.torque_max, 2 * V)
        self._sp = np.zeros(2 * V)  # the ramped set-points the PIDs track, rad/s
        self._ramp = s.robot.accel_max / s.robot.wheel_radius * s.timestep
        self._rng = np.random.default_rng(np.random.SeedSequence([s.seed, 0x4D4A]))
        self._record = record
        self._hist: dict[str, list[Any]] = {
            k: []
            for k in (
                "t", "target", "setpoint", "wheel_speed", "torque", "speed", "turn_rate", "command"
            )
        }
        self._stats = {
            "sq": 0.0,
            "n": 0,
            "max": 0.0,
            "tau_sat": 0,
            "sp_sat": 0,
            "steps": 0,
            "obstacle": 0,
            "robot": 0,
            "v_sq": 0.0,
            "w_sq": 0.0,
        }
        self._first_obstacle: float | None = None
        self._first_robot: float | None = None
        mujoco.mj_forward(self.model, self.data)
        self._theta = x0[:, 2].copy()
        self.t = -s.settle_time
        n_settle = int(round(s.settle_time / s.timestep))
        zero = np.zeros(2 * V)
        for _ in range(n_settle):
            self._physics_step(zero)
        self.pid.reset()
        self.t = 0.0
        self.x_true = self._read_pose()
        self.x = self._noisy(self.x_true)

    # -- interface of flotilla.sim.plant.Plant -------------------------------------------
    def advance(self, u: Array) -> Array:
        """Hold the inputs ``u`` (n_vehicles, 2) = ``(v, ω)`` for one plant step; return :attr:`x`."""
        s = self.settings
        u = np.asarray(u, float).reshape(self.n_vehicles, 2)
        sp2, saturated = wheel_setpoints(u[:, 0], u[:, 1], s.robot)
        sp = sp2.ravel()
        st = self._stats
        st["sp_sat"] += int(saturated)
        tau = np.zeros_like(sp)
        for _ in range(self.substeps):
            tau = self._physics_step(sp)
        self.t += self.step
        st["steps"] += 1
        self._contacts()
        self.x_true = self._read_pose()
        self.x = self._noisy(self.x_true)
        d = self.data
        vel = d.qvel[self._vlin]
        th = self.x_true[:, 2]
        speed = vel[:, 0] * np.cos(th) + vel[:, 1] * np.sin(th)
        turn = d.qvel[self._vyaw]
        st["v_sq"] += float(((speed - u[:, 0]) ** 2).sum())
        st["w_sq"] += float(((turn - u[:, 1]) ** 2).sum())
        if self._record:
            h = self._hist
            h["t"].append(self.t)
            h["setpoint"].append(self._sp.reshape(-1, 2).copy())
            h["target"].append(sp2)
            h["wheel_speed"].append(d.qvel[self._wdof].reshape(-1, 2).copy())
            h["torque"].append(tau.reshape(-1, 2).copy())
            h["speed"].append(speed)
            h["turn_rate"].append(turn.copy())
            h["command"].append(u.copy())
        return self.x

    # -- internals -----------------------------------------------------------------------
    def _physics_step(self, target: Array) -> Array:
        s = self.settings
        d = self.data
        # both wheels of a robot move along the same line towards their targets
        gap = (target - self._sp).reshape(-1, 2)
        peak = np.abs(gap).max(axis=1, keepdims=True)
        scale = np.minimum(1.0, self._ramp / np.where(peak > 0, peak, 1.0))
        sp = self._sp = self._sp + (gap * scale).ravel()
        w = d.qvel[self._wdof]
        meas = w + s.encoder_noise_std * self._rng.standard_normal(w.shape) if s.encoder_noise_std else w
        tau = self.pid.update(sp, meas)
        d.ctrl[self._act] = tau
        self._mj.mj_step(self.model, d)
        if self.t >= 0.0:
            e = sp - d.qvel[self._wdof]
            st = self._stats
            st["sq"] += float(e @ e)
            st["n"] += e.size
            st["max"] = max(st["max"], float(np.abs(e).max()))
            st["tau_sat"] += int(np.count_nonzero(np.abs(tau) >= s.robot.torque_max))
        return tau

    def _read_pose(self) -> Array:
        q = self.data.qpos
        xy = q[self._qxy]
        w, a, b, c = (q[self._qquat[:, i]] for i in range(4))
        yaw = np.arctan2(2.0 * (w * c + a * b), 1.0 - 2.0 * (b * b + c * c))
        self._theta = self._theta + (yaw - self._theta + np.pi) % (2 * np.pi) - np.pi
        return np.column_stack([xy, self._theta])

    def _noisy(self, x: Array) -> Array:
        s = self.settings
        if not (s.pose_noise_std or s.heading_noise_std):
            return x.copy()
        std = np.array([s.pose_noise_std, s.pose_noise_std, s.heading_noise_std])
        return x + std * self._rng.standard_normal(x.shape)

    def _contacts(self) -> None:
        d = self.data
        n = d.ncon
        if n == 0:
            return
        g = np.asarray(d.contact.geom[:n], dtype=int).reshape(n, 2)
        o = self._owner[g]
        obstacle = bool(np.any(((o[:, 0] == -2) & (o[:, 1] >= 0)) | ((o[:, 1] == -2) & (o[:, 0] >= 0))))
        robot = bool(np.any((o[:, 0] >= 0) & (o[:, 1] >= 0) & (o[:, 0] != o[:, 1])))
        st = self._stats
        if obstacle:
            st["obstacle"] += 1
            if self._first_obstacle is None:
                self._first_obstacle = self.t
        if robot:
            st["robot"] += 1
            if self._first_robot is None:
                self._first_robot = self.t

    # -- what happened -------------------------------------------------------------------
    def diagnostics(self) -> dict[str, Any]:
        """Summary of the run so far (JSON-ready): how well the wheels followed, contacts.

        Returns
        -------
        dict
            ``wheel_speed_error_rms``, ``wheel_speed_error_max`` (rad/s, set-point
            minus wheel speed at every physics step, transients after set-point changes
            included), ``torque_saturated_fraction`` (of wheel-steps at the motor's
            limit), ``setpoint_saturated_steps`` (plant steps where the set-points were
            scaled to the speed limit), ``speed_error_rms`` (m/s) and
            ``turn_rate_error_rms`` (rad/s) of the body against the command,
            ``obstacle_contact_steps`` and ``robot_contact_steps`` (plant steps with a
            robot touching an obstacle / another robot), ``first_obstacle_contact`` and
            ``first_robot_contact`` (s, or None), ``plant_steps``, ``physics_timestep``.
        """
        st = self._stats
        n = max(int(st["n"]), 1)
        k = max(int(st["steps"]) * self.n_vehicles, 1)
        return {
            "wheel_speed_error_rms": math.sqrt(float(st["sq"]) / n),
            "wheel_speed_error_max": float(st["max"]),
            "torque_saturated_fraction": float(st["tau_sat"]) / n,
            "setpoint_saturated_steps": int(st["sp_sat"]),
            "speed_error_rms": math.sqrt(float(st["v_sq"]) / k),
            "turn_rate_error_rms": math.sqrt(float(st["w_sq"]) / k),
            "obstacle_contact_steps": int(st["obstacle"]),
            "robot_contact_steps": int(st["robot"]),
            "first_obstacle_contact": self._first_obstacle,
            "first_robot_contact": self._first_robot,
            "plant_steps": int(st["steps"]),
            "physics_timestep": self.settings.timestep,
        }

    def history(self) -> dict[str, Array]:
        """The per-step history (``record=True``), one row per plant step.

        Returns
        -------
        dict of ndarray
            ``t`` (T,), s, at the end of each step; ``target`` (the set-points of
            the command), ``setpoint`` (the ramped set-points the PIDs track),
            ``wheel_speed``, ``torque`` (T, n_vehicles, 2), left and right (rad/s,
            N·m); ``speed``,
            ``turn_rate`` (T, n_vehicles), the body's forward speed (m/s) and yaw
            rate (rad/s); ``command`` (T, n_vehicles, 2), the ``(v, ω)`` applied.
        """
        if not self._record:
            raise RuntimeError("the plant was built with record=False")
        return {k: np.asarray(v, float) for k, v in self._hist.items()}


class MujocoPlantFactory:
    """Builds a :class:`MujocoPlant` where the simulator builds its plant.

    ``factory(model, x0, step)`` has the signature the
    :class:`~flotilla.sim.simulator.Simulator` calls its plant factory with.

    Parameters
    ----------
    settings : MujocoSettings
    obstacles : sequence of flotilla.world.Circle or flotilla.world.Box
    names : sequence of str, optional
        Vehicle ids in state order.
    """

    def __init__(
        self,
        settings: MujocoSettings,
        obstacles: Sequence[Any] = (),
        names: Sequence[str] | None = None,
    ) -> None:
        self.settings = settings
        self.obstacles = tuple(obstacles)
        self.names = None if names is None else tuple(names)

    def __call__(self, model: VehicleModel, x0: Array, step: float) -> MujocoPlant:
        """A new plant at poses ``x0`` (n_vehicles, 3) with plant step ``step`` (s)."""
        if model.n_x != 3 or model.n_u != 2 or getattr(model, "heading_index", None) != 2:
            raise ValueError("the MuJoCo plant drives unicycles: states (x, y, θ), inputs (v, ω)")
        return MujocoPlant(x0, step, self.settings, self.obstacles, self.names)


def describe(settings: MujocoSettings) -> dict[str, Any]:
    """The plant's parameters as a JSON-ready dict (for a run's ``meta["plant"]``)."""
    rb = settings.robot
    back, front, hw = rb.footprint()
    return {
        "type": "mujoco",
        "timestep": settings.timestep,
        "pid": {"kp": settings.pid.kp, "ki": settings.pid.ki, "kd": settings.pid.kd},
        "wheel_radius": rb.wheel_radius,
        "half_axle": rb.half_axle,
        "wheel_width": rb.wheel_width,
        "mass": rb.mass,
        "chassis_mass": rb.chassis_mass,
        "wheel_mass": rb.wheel_mass,
        "caster_mass": rb.caster_mass,
        "friction": rb.friction,
        "torque_max": rb.torque_max,
        "wheel_speed_max": rb.wheel_speed_max,
        "accel_max": rb.accel_max,
        "armature": rb.armature,
        "damping": rb.damping,
        "footprint": {"back": back, "front": front, "half_width": hw},
        "encoder_noise_std": settings.encoder_noise_std,
        "pose_noise_std": settings.pose_noise_std,
        "heading_noise_std": settings.heading_noise_std,
        "obstacle_height": settings.obstacle_height,
        "robot_collisions": settings.robot_collisions,
        "settle_time": settings.settle_time,
    }


__all__ = [
    "MujocoPlant",
    "MujocoPlantFactory",
    "MujocoSettings",
    "PIDGains",
    "RobotSpec",
    "WheelPID",
    "describe",
    "footprint_clearance",
    "footprints_overlap",
    "mjcf",
    "wheel_setpoints",
]
