"""The MuJoCo plant: the robot against the unicycle, the wheel PIDs, the controllers in physics.

Stated tolerances (measured values in docs/physics.md):

- open loop, constant (v, ω) from rest for 8 s: the path stays within 1 cm of the commanded
  unicycle arc; after the set-point ramp (t ≥ 2 s) the body's speed and turn rate are within
  2 mm/s and 2 mrad/s of (v, ω); the position at 8 s is behind the exact unicycle by at most the
  ramp's lag (v t_ramp / 2) + 2.5 cm, the heading by at most ω t_ramp / 2 + 0.02 rad.
- the PID holds a constant set-point to 1e-4 rad/s 0.7 s after the ramp ends (1e-6 after 1.7 s),
  follows the ramp within 0.5 rad/s, never exceeds the torque limit.
- closed loop, kamel2015-triangle-mujoco: after half-time the formation error is below 5 mm and
  every follower-leader distance is 0.5 m ± 5 mm.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flotilla import scenario
from flotilla.build import build
from flotilla.cli import main

mujoco = pytest.importorskip("mujoco")

from flotilla.sim.mujoco_plant import (  # noqa: E402
    MujocoPlant,
    MujocoSettings,
    PIDGains,
    RobotSpec,
    WheelPID,
    mjcf,
    wheel_setpoints,
)
from flotilla.world import Box  # noqa: E402

STEP = 0.005


def drive(v: float, w: float, T: float = 8.0, x0=(0.3, -0.2, 0.7), **kw):
    p = MujocoPlant(np.array([x0]), STEP, MujocoSettings(**kw), record=True)
    X = [p.x[0].copy()]
    u = np.array([[v, w]])
    for _ in range(int(round(T / STEP))):
        X.append(p.advance(u)[0].copy())
    return p, np.array(X)


@pytest.mark.parametrize(("v", "w"), [(0.5, 0.0), (0.5, 0.5), (0.3, -1.0), (0.0, 1.0), (-0.4, 0.3)])
def test_open_loop_follows_the_unicycle_arc(v: float, w: float) -> None:
    T = 8.0
    p, X = drive(v, w, T)
    rb = p.settings.robot
    x0 = X[0]
    t = np.arange(len(X)) * STEP
    th0 = x0[2]
    if w != 0:
        R = v / w
        c = x0[:2] + R * np.array([-math.sin(th0), math.cos(th0)])
        radial = np.abs(np.hypot(*(X[:, :2] - c).T) - abs(R))
        exact = np.column_stack(
            [
                x0[0] + R * (np.sin(th0 + w * t) - math.sin(th0)),
                x0[1] - R * (np.cos(th0 + w * t) - math.cos(th0)),
            ]
        )
    else:
        radial = np.abs((X[:, :2] - x0[:2]) @ np.array([-math.sin(th0), math.cos(th0)]))
        exact = x0[:2] + np.outer(v * t, [math.cos(th0), math.sin(th0)])
    assert radial.max() <= 0.01
    h = p.history()
    late = h["t"] >= 2.0
    assert np.abs(h["speed"][late] - v).max() <= 2e-3
    assert np.abs(h["turn_rate"][late] - w).max() <= 2e-3
    peak = max(abs(v - w * rb.half_axle), abs(v + w * rb.half_axle)) / rb.wheel_radius
    t_ramp = peak / (rb.accel_max / rb.wheel_radius)
    assert np.hypot(*(X[-1, :2] - exact[-1])) <= abs(v) * t_ramp / 2 + 0.025
    assert abs(X[-1, 2] - (th0 + w * T)) <= abs(w) * t_ramp / 2 + 0.02


def test_pid_holds_the_wheel_speeds() -> None:
    p, _ = drive(0.6, 0.4, T=3.0)
    h = p.history()
    rb = p.settings.robot
    e = h["setpoint"] - h["wheel_speed"]
    assert np.abs(e[h["t"] >= 1.0]).max() <= 1e-4
    assert np.abs(e[h["t"] >= 2.0]).max() <= 1e-6
    assert np.abs(e).max() <= 0.5  # while the set-points ramp up
    np.testing.assert_allclose(h["setpoint"][-1], h["target"][-1])
    expected = wheel_setpoints(np.array([0.6]), np.array([0.4]), rb)[0][0]
    np.testing.assert_allclose(h["wheel_speed"][-1, 0], expected, atol=1e-6)
    assert np.abs(h["torque"]).max() <= rb.torque_max
    d = p.diagnostics()
    assert d["torque_saturated_fraction"] == 0.0
    assert d["obstacle_contact_steps"] == 0 and d["robot_contact_steps"] == 0


def test_pid_with_encoder_noise_stays_near_the_set_point() -> None:
    p, _ = drive(0.5, 0.0, T=3.0, encoder_noise_std=0.05)
    h = p.history()
    late = h["t"] >= 1.0
    e = (h["setpoint"] - h["wheel_speed"])[late]
    assert 0 < np.sqrt(np.mean(e**2)) <= 0.05


def test_wheel_pid_clips_and_does_not_wind_up() -> None:
    pid = WheelPID(PIDGains(kp=1.0, ki=10.0, kd=0.0), 0.001, 2.0, 2)
    for _ in range(1000):  # a wheel held far from its set-point: saturated, integrator frozen
        tau = pid.update(np.array([100.0, 0.1]), np.array([0.0, 0.0]))
    assert tau[0] == 2.0
    assert pid.integral[0] == pytest.approx(0.0)
    assert pid.integral[1] == pytest.approx(0.1)
    pid.reset()
    assert not pid.integral.any()


def test_wheel_setpoints_keep_the_curvature_at_the_speed_limit() -> None:
    rb = RobotSpec()
    v, w = np.array([2.0, 0.5]), np.array([1.0, 0.5])
    sp, sat = wheel_setpoints(v, w, rb)
    assert sat
    assert np.abs(sp[0]).max() == pytest.approx(rb.wheel_speed_max)
    r, b = rb.wheel_radius, rb.half_axle
    curv = (r * (sp[0, 1] - sp[0, 0]) / (2 * b)) / (r * (sp[0, 0] + sp[0, 1]) / 2)
    assert curv == pytest.approx(w[0] / v[0])
    np.testing.assert_allclose(sp[1], [(0.5 - 0.5 * b) / r, (0.5 + 0.5 * b) / r])


def test_the_robot_model_has_the_stated_masses_and_parts() -> None:
    s = MujocoSettings()
    m = mujoco.MjModel.from_xml_string(mjcf(s, np.zeros((2, 3)), [Box(np.array([3.0, 0.0]), np.array([1.0, 1.0]))]))
    assert m.nu == 4 and m.njnt == 2 * 3  # a free joint and two wheels each
    assert float(np.sum(m.body_mass)) == pytest.approx(2 * s.robot.mass)
    assert m.opt.timestep == s.timestep
    assert np.allclose(m.actuator_ctrlrange, [[-s.robot.torque_max, s.robot.torque_max]] * 4)


def test_physics_is_deterministic() -> None:
    _, a = drive(0.4, 0.3, T=1.0)
    _, b = drive(0.4, 0.3, T=1.0)
    np.testing.assert_array_equal(a, b)


def test_read_back_noise_is_seeded() -> None:
    kw = {"pose_noise_std": 0.01, "heading_noise_std": 0.01}
    p1, a = drive(0.4, 0.0, T=0.5, seed=3, **kw)
    _, b = drive(0.4, 0.0, T=0.5, seed=3, **kw)
    _, c = drive(0.4, 0.0, T=0.5, seed=4, **kw)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    dev = p1.x - p1.x_true
    assert 0 < np.abs(dev).max() < 0.06


def test_an_obstacle_stops_the_robot() -> None:
    wall = Box(np.array([1.5, 0.0]), np.array([0.2, 2.0]))
    p = MujocoPlant(np.array([[0.0, 0.0, 0.0]]), STEP, MujocoSettings(), [wall])
    for _ in range(int(4.0 / STEP)):
        p.advance(np.array([[0.5, 0.0]]))
    d = p.diagnostics()
    assert d["obstacle_contact_steps"] > 0
    assert d["first_obstacle_contact"] == pytest.approx(1.2 / 0.5 + 0.25, abs=0.3)
    assert p.x[0, 0] + RobotSpec().footprint()[1] <= 1.4 + 0.02  # front edge at the wall


def test_triangle_keeps_its_formation_in_physics() -> None:
    sc = scenario.load("kamel2015-triangle-mujoco")
    r = build(sc).simulator.run()
    assert r.meta["plant"]["type"] == "mujoco"
    half = r.times >= sc.duration / 2
    followers = [r.vehicles.index(f) for f, _ in r.meta["pairs"]]
    e = np.linalg.norm(r.errors[half][:, followers, :2], axis=2)
    assert e.max() <= 0.005
    from flotilla.families.wheeled import follower_distances

    fd = follower_distances(r)[half]
    assert np.abs(fd - 0.5).max() <= 0.005
    stats = r.meta["plant_stats"]
    assert stats["plant_steps"] == round(sc.duration / sc.plant_step)
    assert stats["obstacle_contact_steps"] == 0


@pytest.mark.parametrize("name", ["triangle", "obstacles"])
def test_physics_scenarios_are_the_kinematic_ones_on_another_plant(name: str) -> None:
    a = scenario.load(f"kamel2015-{name}").model_dump()
    b = scenario.load(f"kamel2015-{name}-mujoco").model_dump()
    assert a.pop("plant") == "kinematic" and b.pop("plant") == "mujoco"
    assert a.pop("mujoco") is None and b.pop("mujoco") is not None
    for key in ("name", "description"):
        a.pop(key)
        b.pop(key)
    assert a == b


def test_resolved_physics_scenario_writes_the_plant_out(tmp_path: Path) -> None:
    sc = scenario.load("kamel2015-triangle", ['plant="mujoco"'])
    assert sc.mujoco is not None and sc.mujoco.kp == 1.5
    text = sc.to_toml()
    assert 'plant = "mujoco"' in text and "[mujoco]" in text


def test_a_physics_run_repeats_from_its_resolved_scenario(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["run", "kamel2015-triangle-mujoco", "--out", str(a), "-q", "--no-figures", "--set", "duration=1.0"]) == 0
    assert main(["run", str(a / "scenario.toml"), "--out", str(b), "-q", "--no-figures"]) == 0
    from flotilla.sim.result import Result

    ra, rb = Result.load(a), Result.load(b)
    np.testing.assert_array_equal(ra.states, rb.states)  # MuJoCo is deterministic
    assert ra.meta["plant"] == rb.meta["plant"]


TRI = "kamel2015-triangle-mujoco"
OBS = "kamel2015-obstacles-mujoco"
BAD = [
    ("wang2011-sim1-relative", ['plant="mujoco"'], "plant: 'mujoco' drives differential-drive robots"),
    (TRI, ['plant="physics"'], "plant"),
    ("kamel2015-triangle", ["mujoco.kp=2.0"], "mujoco: only used with plant = 'mujoco'"),
    (TRI, ["mujoco.timestep=0.0007"], "mujoco.timestep: must divide"),
    (TRI, ["mujoco.timestep=0.01"], "mujoco.timestep: at most 0.005 s"),
    (TRI, ["mujoco.timestep=0.0"], "mujoco.timestep"),
    (TRI, ["mujoco.kp=-1.0"], "mujoco.kp"),
    (TRI, ["mujoco.kp=100.0"], "mujoco.kp: too large for mujoco.timestep"),
    (TRI, ["mujoco.kd=1.0"], "mujoco.kd: too large"),
    (TRI, ["mujoco.ki=-1.0"], "mujoco.ki"),
    (TRI, ["mujoco.torque_max=0.0"], "mujoco.torque_max"),
    (TRI, ["mujoco.wheel_radius=0.001"], "mujoco.wheel_radius"),
    (TRI, ["mujoco.half_axle=0.01"], "mujoco.half_axle"),
    (TRI, ["mujoco.mass=0.0"], "mujoco.mass"),
    (TRI, ["mujoco.friction=nan"], "mujoco.friction"),
    (TRI, ["mujoco.wheel_speed_max=inf"], "mujoco.wheel_speed_max: must be finite"),
    (TRI, ["mujoco.encoder_noise_std=-0.1"], "mujoco.encoder_noise_std"),
    (TRI, ["mujoco.robot_collisions=maybe"], "mujoco.robot_collisions"),
    (TRI, ["mujoco.colour=1"], "mujoco.colour: unknown key"),
    (
        TRI,
        ["mujoco.robot_collisions=true", "vehicles.2.position=[-0.5, 1.1]"],
        "vehicles[2].position: vehicle '3' starts overlapping vehicle '2'",
    ),
    # clear of the box by the body radius, but the robot's rear (0.26 m behind the axle) touches it
    (
        OBS,
        ["vehicles.0.position=[20.0, 1.28]", "vehicles.0.heading=-1.5707963"],
        "vehicles[0].position: vehicle '1' starts touching an obstacle in the physics plant",
    ),
]


@pytest.mark.parametrize(("name", "args", "expected"), BAD)
def test_bad_plant_parameters_give_one_line_and_exit_2(
    name: str, args: list[str], expected: str, capsys, tmp_path: Path
) -> None:
    sets = [x for a in args for x in ("--set", a)]
    code = main(["run", name, "--out", str(tmp_path / "o"), "-q", "--no-figures", *sets])
    err = capsys.readouterr().err
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("flotilla: error: ")
    assert expected in lines[0], lines[0]
    assert not (tmp_path / "o").exists()
