"""Goal metrics on synthetic trajectories with known answers: unfinished, deadlocks, livelocks.

Every trajectory is written down in closed form (straight runs, stops, circles about the goal,
a jitter in place, a slow creep), so each vehicle's answer is known before the metric runs:

- ``unfinished``: farther than ``GOAL_TOLERANCE`` from the goal at the end;
- ``deadlocks``: stopped (< ``STOP_SPEED``) away from the goal for more than 5 s in one stop;
- ``livelocks``: some 5 s window away from the goal with less than 0.1 m of progress, at any speed.
"""

from __future__ import annotations

import numpy as np
import pytest

from flotilla.collisions import (
    GOAL_TOLERANCE,
    LIVELOCK_PROGRESS,
    arrival,
    deadlocks,
    livelocks,
    trajectory_metrics,
)
from flotilla.warn import check

DT = 0.02
T_END = 30.0
t = np.round(np.arange(0.0, T_END + DT / 2, DT), 10)


def straight(start: float, goal: float, speed: float, stop_at: float = 0.0, stop_for: float = 0.0) -> np.ndarray:
    """x(t) of a vehicle driving from ``start`` toward ``goal`` at ``speed``, standing still ``stop_for`` s from ``stop_at``."""
    moving = np.clip(t - np.clip(t - stop_at, 0.0, stop_for), 0.0, None)  # time spent moving
    x = start + np.sign(goal - start) * speed * moving
    return np.where(np.sign(goal - start) * (goal - x) > 0, x, goal)


def planar(x: np.ndarray, y: np.ndarray | float = 0.0) -> np.ndarray:
    return np.column_stack([x, np.broadcast_to(y, x.shape)])


def velocity(p: np.ndarray) -> np.ndarray:
    return np.gradient(p, DT, axis=0)


def fleet() -> tuple[np.ndarray, np.ndarray, dict[str, list[bool]]]:
    """Seven vehicles, 20 m apart in y, goals at x = 10 (each answer known)."""
    paths = []
    expect: dict[str, list[bool]] = {"unfinished": [], "deadlock": [], "livelock": []}

    def add(p: np.ndarray, unfinished: bool, deadlock: bool, livelock: bool) -> None:
        paths.append(p + np.array([0.0, 20.0 * len(paths)]))
        expect["unfinished"].append(unfinished)
        expect["deadlock"].append(deadlock)
        expect["livelock"].append(livelock)

    # 0: straight to the goal at 1 m/s, waits there (arrives at 10 s)
    add(planar(straight(0.0, 10.0, 1.0)), False, False, False)
    # 1: stops 4.5 s on the way: in every 5 s window it makes ≥ 0.5 m
    add(planar(straight(0.0, 10.0, 1.0, 3.0, 4.5)), False, False, False)
    # 2: stops 5.5 s on the way: a deadlock (and no progress for 5 s: a livelock too)
    add(planar(straight(0.0, 10.0, 1.0, 3.0, 5.5)), False, True, True)
    # 3: circles the goal at 2 m and 1 m/s: moving, never closer (livelock, not deadlock)
    ang = t / 2.0
    add(np.column_stack([10.0 + 2.0 * np.cos(ang), 2.0 * np.sin(ang)]), True, False, True)
    # 4: jitters in place 1.76 m from the goal at ~0.12 m/s (sideways, 0.02 m amplitude)
    add(planar(np.full(t.shape, 10.0 - 1.76), 0.02 * np.sin(6.0 * t)), True, False, True)
    # 5: creeps at 0.03 m/s (0.15 m per 5 s): stopped by speed, but progressing
    add(planar(straight(0.0, 10.0, 0.03)), True, True, False)
    # 6: arrives at 8 s and then jitters within the goal tolerance: nothing to report
    add(planar(straight(2.0, 10.0, 1.0) + 0.03 * np.sin(6.0 * t) * (t > 8.0)), False, False, False)
    P = np.stack(paths, axis=1)  # (T, V, 2)
    goals = np.array([[10.0, 20.0 * k] for k in range(len(paths))])
    return P, goals, expect


def test_the_goal_metrics_of_known_trajectories() -> None:
    P, goals, expect = fleet()
    m = trajectory_metrics(t, P, velocity(P), np.full(P.shape[1], 0.25), goals)
    assert m["unfinished"] == sum(expect["unfinished"])
    assert m["deadlocks"] == sum(expect["deadlock"])
    assert m["livelocks"] == sum(expect["livelock"])
    assert m["success_rate"] == pytest.approx(1 - sum(expect["unfinished"]) / P.shape[1])
    assert livelocks(P, goals, t).tolist() == expect["livelock"]
    assert deadlocks(P, velocity(P), goals, t).tolist() == expect["deadlock"]
    assert (~arrival(P, goals, t)[0]).tolist() == expect["unfinished"]
    assert m["vehicle_collisions"] == 0  # 20 m apart


def test_livelocks_match_the_definition_on_random_walks() -> None:
    """The running-minimum filter against the definition, window by window (O(T w) loops)."""
    rng = np.random.default_rng(3)
    tt = np.arange(0.0, 12.0 + 1e-9, 0.1)
    for trial in range(20):
        steps = rng.normal(0.0, 0.05 + 0.05 * (trial % 3), (tt.size, 6, 2))
        steps[:, :, 0] += 0.02 * (trial % 4)  # some drift toward the goal (x = 3)
        P = np.cumsum(steps, axis=0)
        goals = np.tile([3.0, 0.0], (6, 1))
        w = 50  # 5 s of 0.1 s steps
        err = np.linalg.norm(P - goals[None], axis=2)
        want = np.zeros(6, bool)
        for k in range(tt.size - w):
            win = err[k : k + w + 1]
            away = (win > GOAL_TOLERANCE).all(axis=0)
            want |= away & (win.min(axis=0) > err[k] - LIVELOCK_PROGRESS)
        assert livelocks(P, goals, tt).tolist() == want.tolist()


def test_a_run_shorter_than_the_window_has_no_livelock() -> None:
    tt = np.arange(0.0, 4.0, 0.02)
    P = np.zeros((tt.size, 1, 2))
    assert not livelocks(P, np.array([[5.0, 0.0]]), tt).any()


def test_flotilla_run_warns_once_per_goal_metric() -> None:
    P, goals, _ = fleet()
    m = trajectory_metrics(t, P, velocity(P), np.full(P.shape[1], 0.25), goals)
    found = {w["name"]: w for w in check(m)}
    assert {"unfinished", "deadlocks", "livelocks"} <= set(found)
    for word in ("unfinished", "deadlocks", "livelocks"):
        assert f"({word}" in found[word]["message"] and "\n" not in found[word]["message"]
        assert found[word]["value"] == m[word] > 0
    assert check({"unfinished": 0, "deadlocks": 0, "livelocks": 0}) == []
