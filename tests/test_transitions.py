"""Transitions as scenarios: per-vehicle goals, the seeded generators, the default duration.

Checked against independent computations: the separation and the region of the generated
points with ``scipy.spatial.distance.pdist``, their spread with a Kolmogorov–Smirnov test,
a goal's reference against the two-point waypoints it replaces (the same run, bit for bit),
and the default duration against the rotary route's own schedule.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.distance import pdist

from flotilla import scenario as S
from flotilla.build import build
from flotilla.cli import main
from flotilla.formation.generate import default_extent, generate_transitions, rotary_route

RANDOM = ["vehicles.route=straight", "vehicles.transitions=random", "vehicles.shape=disc"]


@pytest.mark.parametrize(("shape", "dim"), [("disc", 2), ("box", 2), ("disc", 3), ("box", 3)])
def test_random_transitions_are_separated_and_inside(shape: str, dim: int) -> None:
    f = generate_transitions(400, shape, dim, spacing=1.0, seed=5)
    for pts in (f.positions, f.goals):
        assert pts.shape == (400, dim)
        assert pdist(pts).min() >= 1.0
        if shape == "disc":
            assert np.linalg.norm(pts, axis=1).max() <= f.extent + 1e-12
        else:
            assert np.abs(pts).max() <= f.extent + 1e-12
    assert f.extent == pytest.approx(default_extent(400, shape, dim, 1.0))
    # the same seed gives the same transitions, another seed others
    again = generate_transitions(400, shape, dim, spacing=1.0, seed=5)
    assert np.array_equal(again.positions, f.positions) and np.array_equal(again.goals, f.goals)
    assert not np.allclose(generate_transitions(400, shape, dim, spacing=1.0, seed=6).positions, f.positions)


def test_random_starts_are_uniform_in_the_disc() -> None:
    """Sparse (the separation rarely binds): r² / R² and the angle are uniform (KS tests)."""
    f = generate_transitions(2000, "disc", 2, spacing=0.2, extent=50.0, seed=1)
    r2 = (np.linalg.norm(f.positions, axis=1) / 50.0) ** 2
    ang = (np.arctan2(f.positions[:, 1], f.positions[:, 0]) + np.pi) / (2 * np.pi)
    assert stats.kstest(r2, "uniform").pvalue > 1e-3
    assert stats.kstest(ang, "uniform").pvalue > 1e-3


def test_ten_thousand_transitions_build() -> None:
    sc = S.load("swap-circle", [*RANDOM, "vehicles.count=10000", "duration=1.0"])
    starts = np.array([v.position for v in sc.vehicles])
    goals = np.array([v.goal for v in sc.vehicles], float)
    assert len(sc.vehicles) == 10000 and pdist(goals).min() >= 1.0 and pdist(starts).min() >= 1.0
    # same density as N = 100 in a 10 m disc: the radius grows as √N
    assert np.linalg.norm(goals, axis=1).max() == pytest.approx(100.0, rel=0.01)


def two_vehicles(goal_form: bool) -> dict:
    base: dict = {
        "duration": 4.0,
        "model": {"type": "double_integrator", "dimension": 2},
        "controller": {"type": "drhc", "update_period": 0.2, "horizon": 1.0, "kappa": 25.0, "u_max": 1.0},
    }
    starts, goals, speeds = [[0.0, 0.0], [3.0, 1.0]], [[4.0, 0.5], [-1.0, 1.0]], [1.0, 0.5]
    if goal_form:
        base["vehicles"] = [
            {"id": str(k), "position": starts[k], "goal": goals[k], "speed": speeds[k]} for k in range(2)
        ]
    else:
        base["vehicles"] = [{"id": str(k), "position": starts[k]} for k in range(2)]
        base["leaders"] = {
            str(k): {"waypoints": [[0.0, *starts[k]], [math.dist(starts[k], goals[k]) / speeds[k], *goals[k]]]}
            for k in range(2)
        }
    return base


def test_a_goal_is_the_two_point_waypoints_it_replaces() -> None:
    a = build(S.from_dict(two_vehicles(True))).simulator.run()
    b = build(S.from_dict(two_vehicles(False))).simulator.run()
    assert np.array_equal(a.states, b.states)
    assert a.meta["goals"] == [[4.0, 0.5], [-1.0, 1.0]] == b.meta["goals"]


def test_the_default_duration_follows_the_longest_reference() -> None:
    data = two_vehicles(True)
    del data["duration"]
    sc = S.from_dict(data)
    longest = max(math.dist([0, 0], [4, 0.5]) / 1.0, math.dist([3, 1], [-1, 1]) / 0.5)
    assert sc.duration == pytest.approx(round(S.DURATION_FACTOR * longest + S.DURATION_MARGIN, 1))
    # the rotary swap: the route's own schedule, at any size
    for n in (20, 100, 400):
        sc = S.load("swap-circle", [f"vehicles.count={n}"])
        R = 1.0 / (2 * math.sin(math.pi / n))
        goal = np.array([[-R, 0.0]])
        t, _ = rotary_route(-goal, goal, np.zeros(2), R, 0.25, 1.0)
        assert sc.duration == pytest.approx(round(S.DURATION_FACTOR * t[-1] + S.DURATION_MARGIN, 1))
    # the straight swap and random transitions: the longest straight line at vehicles.speed
    for sets in (["vehicles.route=straight", "vehicles.speed=0.5"], [*RANDOM, "seed=3"]):
        sc = S.load("swap-circle", ["vehicles.count=50", *sets])
        speed = 0.5 if "vehicles.speed=0.5" in sets else 1.0
        far = max(math.dist(v.position, v.goal) for v in sc.vehicles if v.goal is not None)
        assert sc.duration == pytest.approx(round(S.DURATION_FACTOR * far / speed + S.DURATION_MARGIN, 1))
    # the resolved scenario repeats it
    assert S.from_dict(S.tomllib.loads(sc.to_toml())).duration == sc.duration


def test_swap_circle_finishes_at_its_default_duration(tmp_path: Path) -> None:
    """``flotilla run swap-circle --set vehicles.count=N`` with no duration: everybody arrives."""
    out = tmp_path / "run"
    assert main(["run", "swap-circle", "--set", "vehicles.count=8", "--out", str(out), "-q", "--no-figures"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["unfinished"] == 0 and m["success"] and m["vehicle_collisions"] == 0


BAD = [
    (["vehicles.0.goal=[1.0]"], "vehicles[0].goal"),
    (["vehicles.1.goal=[1.0, 2.0]", "vehicles.1.leader=0", "vehicles.1.offset=[1.0, 0.0]"], "vehicles[1].goal: vehicle '1' follows"),
    (["vehicles.0.speed=2.0"], "vehicles[0].speed"),
    (["vehicles.0.goal=[1.0, 2.0]", "leaders.0.waypoints=[[0.0, 0.0, 0.0]]"], "vehicles[0].goal"),
]


def _bad_line(argv: list[str], capsys: pytest.CaptureFixture[str], tmp_path: Path) -> str:
    code = main(["run", *argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert not (tmp_path / "o").exists()
    return lines[0]


@pytest.mark.parametrize(
    ("sets", "key"),
    [
        (["vehicles.transitions=walk"], "vehicles.transitions"),
        ([*RANDOM, "vehicles.shape=circle"], "vehicles.shape"),
        (["vehicles.shape=disc"], "vehicles.shape"),  # disc without transitions = "random"
        (["vehicles.extent=3.0"], "vehicles.extent"),  # a swap's circle follows from spacing
        ([*RANDOM, "vehicles.extent=1.0"], "vehicles.spacing"),  # too full to place them
        ([*RANDOM, "vehicles.spacing=0.3"], "vehicles.spacing"),  # closer than 2 radii
        ([*RANDOM, "vehicles.extent=-1.0"], "vehicles.extent"),
        ([*RANDOM, "vehicles.count=100000000"], "vehicles, duration"),  # the memory estimate
        (["model.dimension=1", "vehicles.transitions=random"], "vehicles.transitions"),
    ],
)
def test_bad_transition_keys_exit_2(sets: list[str], key: str, capsys, tmp_path: Path) -> None:
    argv = ["swap-circle"]
    for s in sets:
        argv += ["--set", s]
    assert _bad_line(argv, capsys, tmp_path).startswith(f"flotilla: error: {key}")


@pytest.mark.parametrize(("sets", "key"), BAD)
def test_bad_goal_keys_exit_2(sets: list[str], key: str, capsys, tmp_path: Path) -> None:
    path = tmp_path / "two.toml"
    path.write_text(S.tomli_w.dumps(two_vehicles(False) | {"leaders": {}}))
    argv = [str(path)]
    for s in sets:
        argv += ["--set", s]
    assert key in _bad_line(argv, capsys, tmp_path)


def test_a_goal_belongs_to_the_receding_horizon_family() -> None:
    data = two_vehicles(True)
    data["controller"] = {"type": "consensus", "update_period": 0.2}
    with pytest.raises(S.ScenarioError, match=r"vehicles.goal: only used with controller.type = 'drhc'"):
        S.from_dict(data)
