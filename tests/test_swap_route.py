"""The rotary route of the swap and the deadlock metric.

The rotary references are one rotation and scaling of the starting ring at every time, so
two references never come closer than ``(1 − c) × spacing`` (checked here on the waypoints'
linear interpolation, independently of how the generator built them); a small swap on them
arrives without deadlock or collision; bad route keys are one line and exit 2.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from flotilla import scenario as S
from flotilla.build import build
from flotilla.cli import main
from flotilla.collisions import avoidance_metrics, deadlocks, longest_stops


def _references(sc: S.Scenario, times: np.ndarray) -> np.ndarray:
    """Every leader's waypoints, interpolated linearly at ``times``: shape (T, V, 2)."""
    out = np.empty((len(times), len(sc.vehicles), 2))
    for v, veh in enumerate(sc.vehicles):
        w = np.asarray(sc.leaders[veh.id].waypoints, float)  # type: ignore[arg-type]
        for d in range(2):
            out[:, v, d] = np.interp(times, w[:, 0], w[:, 1 + d])
    return out


@pytest.mark.parametrize(("n", "shrink"), [(12, None), (40, 0.4), (200, None)])
def test_rotary_references_keep_neighbours_apart_at_every_time(n: int, shrink: float | None) -> None:
    sets = [f"vehicles.count={n}", "vehicles.route=rotary"]
    if shrink is not None:
        sets.append(f"vehicles.rotary_shrink={shrink}")
    sc = S.load("swap-circle", sets)
    assert sc.fleet is not None
    c = 1.0 - 1.25 * (2 * 0.25 + 0.1) / 1.0 if shrink is None else shrink
    knots = np.asarray(sc.leaders["0"].waypoints, float)[:, 0]  # type: ignore[arg-type]
    # every knot, and 40 times between each two (the closest point of a segment lies between)
    times = np.unique(np.concatenate([np.linspace(a, b, 41) for a, b in itertools.pairwise(knots)]))
    P = _references(sc, times)
    closest = min(float(cKDTree(P[k]).query(P[k], k=2)[0][:, 1].min()) for k in range(len(times)))
    assert closest >= (1.0 - c) * sc.fleet.spacing - 1e-9
    # and it is reached (the ring does shrink by c at mid route)
    assert closest <= (1.0 - c) * sc.fleet.spacing + 0.01
    # from the start to the antipode, counter-clockwise (the angle grows by π, never falls)
    start = np.array([v.position for v in sc.vehicles])
    np.testing.assert_allclose(P[0], start, atol=1e-12)
    np.testing.assert_allclose(P[-1], -start, atol=1e-9)
    ang = np.unwrap(np.arctan2(P[:, :, 1], P[:, :, 0]), axis=0)
    assert np.all(np.diff(ang, axis=0) >= -1e-12)
    np.testing.assert_allclose(ang[-1] - ang[0], np.pi, atol=1e-9)


def test_a_small_rotary_swap_arrives_without_deadlock_or_collision() -> None:
    sc = S.load("swap-circle", ["vehicles.count=16", "vehicles.jitter=0.05", "duration=30"])
    assert sc.fleet is not None and sc.fleet.route == "rotary"  # the built-in's route
    m = avoidance_metrics(build(sc).simulator.run())
    assert m["vehicle_collisions"] == 0 and m["min_vehicle_clearance"] > 0.0
    assert m["success"] and m["deadlocks"] == 0
    assert m["longest_stop"] < 1.0  # nobody waits, beyond the start


@pytest.mark.parametrize(
    ("sets", "key"),
    [
        (["vehicles.route=roundabout"], "vehicles.route"),
        (["vehicles.rotary_shrink=0.5"], "vehicles.rotary_shrink"),  # references 0.5 m apart < 0.6 m
        (["vehicles.rotary_shrink=1.0"], "vehicles.rotary_shrink"),
        (["vehicles.route=straight", "vehicles.rotary_shrink=0.1"], "vehicles.rotary_shrink"),
        (["vehicles.speed_spread=0.3"], "vehicles.speed_spread"),
        (["vehicles.spacing=0.55"], "vehicles.rotary_shrink"),  # the ring itself is inside the keep-out
    ],
)
def test_bad_route_keys_are_one_line_and_exit_2(sets: list[str], key: str, capsys, tmp_path: Path) -> None:
    args = [x for s in sets for x in ("--set", s)]
    code = main(["run", "swap-circle", "--out", str(tmp_path / "o"), *args])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1, err
    assert lines[0].startswith(f"flotilla: error: {key}")


def test_a_rotary_sphere_is_refused_with_the_reason(capsys, tmp_path: Path) -> None:
    code = main(["run", "swap-sphere", "--out", str(tmp_path / "o"), "--set", "vehicles.route=rotary"])
    err = capsys.readouterr().err
    assert code == 2 and "vehicles.route" in err and "antipode" in err and len(err.strip().splitlines()) == 1


def test_a_deadlock_is_a_stop_short_of_the_goal_for_more_than_5_s() -> None:
    """Four vehicles on a 0.02 s log: circling slowly, stopped 6 s, stopped 4 s, waiting at the goal."""
    times = np.arange(0.0, 20.0 + 1e-9, 0.02)
    T = len(times)
    P = np.zeros((T, 4, 2))
    Vel = np.zeros((T, 4, 2))
    goals = np.array([[10.0, 0.0], [10.0, 0.0], [10.0, 0.0], [0.0, 0.0]])
    w = 0.06  # m/s along a circle of 1 m: slow, never stopped
    P[:, 0] = np.column_stack([np.cos(w * times), np.sin(w * times)])
    Vel[:, 0] = w * np.column_stack([-np.sin(w * times), np.cos(w * times)])
    moving = lambda t: (t < 5.0) | (t > 11.0)  # noqa: E731
    Vel[:, 1, 0] = np.where(moving(times), 1.0, 0.0)  # stopped on [5, 11]: 6 s
    Vel[:, 2, 0] = np.where((times < 5.0) | (times > 9.0), 1.0, 0.0)  # stopped 4 s
    P[:, 1:3, 0] = np.cumsum(Vel[:, 1:3, 0], axis=0) * 0.02 * 0.1  # short of x = 10 all along
    stops = longest_stops(P, Vel, goals, times)
    assert stops[0] == 0.0 and stops[3] == 0.0  # moving slowly / waiting at its goal: no stop
    assert stops[1] == pytest.approx(6.0, abs=0.021) and stops[2] == pytest.approx(4.0, abs=0.021)
    assert deadlocks(P, Vel, goals, times).tolist() == [False, True, False, False]


def test_a_study_size_past_the_memory_limit_is_refused_before_it_runs(capsys, tmp_path: Path) -> None:
    """Only the study's own sizes skip the memory estimate: 20,000 vehicles are refused in one line."""
    code = main(["reproduce", "swap", "--sizes", "20000", "--out", str(tmp_path / "o"), "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "would allocate" in err[0]
    assert not (tmp_path / "o").exists()
