"""Linear safe corridors (control/keepout/corridors.py) and the priority rule (control/keepout/subgoals.py).

- the chord's closest point against a brute-force search; the two vehicles' rows of a pair are
  one plane whose offsets add up to the keep-out;
- in every update of dense runs (a random transition of 24 vehicles in a 3 m disc, a straight
  antipodal swap of 20) each vehicle's shifted previous plan satisfies its new rows, evaluated
  here on the previous message's positions (and on the inputs, with the terminal rows); no
  local problem is infeasible; the plant's log step keeps every pair ``2 r + margin`` apart;
- obstacle rows: the closest point of a chord to a box or circle against brute force, and a
  run through obstacles with the shifted plans feasible;
- the priority order is a strict total order; the scenario resolves the default mode;
- the priority rule's seek reference (its lead, its braking), keep-right turn, predicted conflicts and
  progress timer against hand computations and a lone vehicle's run.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from flotilla import scenario as S
from flotilla.build import build
from flotilla.control.drhc import controller as drhc_module
from flotilla.control.keepout import subgoals
from flotilla.control.keepout.corridors import (
    corridor_margin,
    corridor_rows,
    obstacle_corridor_rows,
    segment_normals,
    stop_gain,
)
from flotilla.control.keepout.deadlock import seek_lead
from flotilla.control.keepout.messages import predicted_path
from flotilla.control.keepout.subgoals import (
    ANTICIPATE,
    DETOUR,
    LOOK,
    TURN,
    TURN_FADE,
    TURN_GRACE,
    TURN_RAMP,
    braking_distance,
    closing_ahead,
    detour_aims,
    higher_priority,
    keep_right,
    priority_yields,
    seek,
)
from flotilla.errors import ScenarioError
from flotilla.models import DoubleIntegrator
from flotilla.world import Box, Circle


def _chord_distance_brute(a: np.ndarray, c: np.ndarray, centre: np.ndarray) -> float:
    s = np.linspace(0.0, 1.0, 20001)[:, None]
    return float(np.sqrt((((a + s * (c - a)) - centre) ** 2).sum(axis=1)).min())


def test_segment_normals_point_at_the_chords_closest_point(rng: np.random.Generator) -> None:
    rel = rng.normal(size=(50, 6, 2)) * 2.0
    n, g = segment_normals(rel, np.tile([1.0, 0.0], (50, 1, 1)))
    for m in range(50):
        for k in range(5):
            want = _chord_distance_brute(rel[m, k], rel[m, k + 1], np.zeros(2))
            assert g[m, k] == pytest.approx(want, abs=1e-6)
            # every point of the chord is at least that far along the normal
            s = np.linspace(0, 1, 101)[:, None]
            pts = rel[m, k] + s * (rel[m, k + 1] - rel[m, k])
            assert (pts @ n[m, k]).min() >= g[m, k] - 1e-9


def test_the_two_vehicles_rows_are_one_plane_that_keeps_them_apart(rng: np.random.Generator) -> None:
    N, M, D, bend = 6, 40, 0.6, 0.01
    own = rng.normal(size=(M, N + 2, 2)) * 3
    other = rng.normal(size=(M, N + 2, 2)) * 3
    order = np.where(rng.random(M) < 0.5, 1.0, -1.0)
    ni, bi, ki = corridor_rows(own, other, np.full(M, D), bend, order, 0.2)
    nj, bj, kj = corridor_rows(other, own, np.full(M, D), bend, -order, 0.2)
    np.testing.assert_array_equal(ki, kj)
    np.testing.assert_allclose(ni, -nj, atol=1e-12)
    # i's row nᵀp_i ≥ b_i and j's row −nᵀp_j ≥ b_j add up to nᵀ(p_i − p_j) ≥ D + bend
    np.testing.assert_allclose(bi + bj, D + bend, atol=1e-9)


def test_plans_that_kept_the_corridor_satisfy_the_next_one(rng: np.random.Generator) -> None:
    """Recursive feasibility on its own: plans apart along every chord pass their next rows shifted."""
    N, D, bend = 8, 0.6, 0.01
    tried = 0
    for _ in range(300):
        a = np.cumsum(rng.normal(scale=0.2, size=(N + 3, 2)), axis=0)
        b = np.cumsum(rng.normal(scale=0.2, size=(N + 3, 2)), axis=0) + rng.normal(scale=1.5, size=2)
        rel = a - b
        _, g = segment_normals(rel[None], np.array([[[1.0, 0.0]]]))
        if g.min() < D + bend:
            continue
        tried += 1
        # the next update's rows from the plans shifted by one sample (held at the end)
        sa = np.concatenate([a[1:], a[-1:]])
        sb = np.concatenate([b[1:], b[-1:]])
        n, bb, k = corridor_rows(sa[None, : N + 2], sb[None, : N + 2], np.array([D]), bend)
        assert corridor_margin(n, bb, k, sa[None, 1 : N + 2]).min() >= -1e-9
    assert tried > 20


def test_the_stop_gain_stops_a_double_integrator_in_one_interval() -> None:
    Az, Bu = DoubleIntegrator(2).discretize(0.2)
    K = stop_gain(Az, Bu, [2, 3])
    z = np.array([1.0, -2.0, 0.7, -0.3])
    z1 = Az @ z + Bu @ (K @ z)
    np.testing.assert_allclose(z1[2:], 0.0, atol=1e-12)
    np.testing.assert_allclose(K @ z, -z[2:] / 0.2, atol=1e-12)


# -- closed loop ----------------------------------------------------------------------------------
def _transition_dict(n: int, radius: float, seed: int, duration: float) -> dict[str, Any]:
    """A random start-to-goal transition in a disc (starts and goals ≥ 0.8 m apart), 1 m/s references."""
    rng = np.random.default_rng(seed)

    def points() -> np.ndarray:
        out: list[np.ndarray] = []
        while len(out) < n:
            r, a = radius * np.sqrt(rng.random()), 2 * np.pi * rng.random()
            p = np.array([r * np.cos(a), r * np.sin(a)])
            if all(np.linalg.norm(p - q) >= 0.8 for q in out):
                out.append(p)
        return np.array(out)

    starts, goals = points(), points()
    d = S.read_dict("swap-circle")
    d.pop("vehicles")
    d["vehicles"] = [{"id": f"v{k:02d}", "position": s.tolist(), "radius": 0.25} for k, s in enumerate(starts)]
    d["leaders"] = {
        f"v{k:02d}": {"waypoints": [[0.0, *s.tolist()], [max(float(np.linalg.norm(g - s)), 1e-3), *g.tolist()]]}
        for k, (s, g) in enumerate(zip(starts, goals, strict=True))
    }
    d["duration"] = duration
    return d


def _transition(n: int, radius: float, seed: int, duration: float, extra: list[str]) -> S.Scenario:
    return S.from_dict(S.apply_overrides(_transition_dict(n, radius, seed, duration), extra))


class _Watch:
    """At every update of every vehicle: its new rows evaluated on its shifted previous plan."""

    def __init__(self) -> None:
        self.positions = np.inf  # worst nᵀp − b over the position rows, on the previous message
        self.inputs = np.inf  # worst A U − lower over all rows (terminal ones too), on the shifted inputs
        self.updates = 0


@pytest.fixture
def watch(monkeypatch: pytest.MonkeyPatch) -> Iterator[_Watch]:
    w = _Watch()
    orig = drhc_module.DRHCController.plan_steps

    def plan_steps(self: Any, t: float, obs: Any, inbox: Any) -> Any:
        shifted = self._assumed_flat.copy()
        first = self._k > 0
        la = self._avoid
        prev = predicted_path(la.last, t, la.N + 1) if la is not None else None
        gen = orig(self, t, obs, inbox)
        try:
            req = next(gen)
        except StopIteration as done:
            return done.value
        rows = req[4]
        if first and prev is not None:
            av = la.avoider
            n, b, k = av.last_half_planes
            if k.size:
                w.positions = min(w.positions, float(corridor_margin(n, b, k, prev[1:]).min()))
            w.inputs = min(w.inputs, float((rows.A @ shifted - rows.lower).min()))
            w.updates += 1
        sol = yield req
        try:
            gen.send(sol)
        except StopIteration as done:
            return done.value
        raise AssertionError("a second solve")

    monkeypatch.setattr(drhc_module.DRHCController, "plan_steps", plan_steps)
    yield w


def _pair_distance(r: Any) -> float:
    P = r.states[:, :, list(r.position_indices)]
    iu = np.triu_indices(P.shape[1], 1)
    return float(np.sqrt(((P[:, iu[0]] - P[:, iu[1]]) ** 2).sum(axis=-1)).min())


@pytest.mark.parametrize(
    "case",
    [
        ("transition", ["controller.batch=never"]),
        ("swap", ["vehicles.count=20", "vehicles.route=straight", "duration=14", "controller.batch=never"]),
        # hard speed rows and a workspace just around the starts and goals: the same QP, still feasible
        ("transition", ["controller.batch=never", "model.v_max=0.8", "BOX"]),
    ],
)
def test_every_shifted_plan_satisfies_the_next_rows_in_a_dense_run(watch: _Watch, case: tuple[str, list[str]]) -> None:
    kind, args = case
    if "BOX" in args:
        args = [a for a in args if a != "BOX"] + [_box(_transition_dict(24, 3.0, 1, 12.0))]
    sc = _transition(24, 3.0, 1, 12.0, args) if kind == "transition" else S.load("swap-circle", args)
    assert S.keepout_mode(sc) == "corridor"
    r = build(sc).simulator.run()
    assert watch.updates > 0.8 * len(sc.vehicles) * 55
    # every row of the solve (keep-out, terminal, and the state limits when set) holds at the
    # shifted plan: DAQP's primal tolerance
    assert watch.positions >= -1e-6 and watch.inputs >= -1e-6
    assert int(r.fallbacks.sum()) == 0  # never infeasible
    assert _pair_distance(r) >= 2 * 0.25 + 0.1 - 1e-6  # on the plant's log step, margin included
    _check_limits(sc, r)


def _box(d: dict[str, Any], room: float = 0.02) -> str:
    """``model.workspace`` just around a transition's starts and goals (paths that swerve press on it)."""
    pts = [v["position"] for v in d["vehicles"]] + [w["waypoints"][-1][1:] for w in d["leaders"].values()]
    w = float(np.abs(np.asarray(pts)).max()) + room
    return f"model.workspace=[[{-w}, {w}], [{-w}, {w}]]"


def _check_limits(sc: S.Scenario, r: Any) -> None:
    """The plant's log step keeps ``model.v_max`` and ``model.workspace`` (when set)."""
    if sc.model.v_max is not None:
        V = r.states[:, :, list(r.velocity_indices)]
        assert float(np.sqrt((V * V).sum(axis=-1)).max()) <= sc.model.v_max + 1e-6
    if sc.model.workspace is not None:
        P = r.states[:, :, list(r.position_indices)]
        w = np.asarray(sc.model.workspace, float)
        assert (P >= w[:, 0] - 1e-6).all() and (P <= w[:, 1] + 1e-6).all()


@pytest.mark.parametrize("limits", [False, True])
def test_the_fleets_arrays_keep_a_dense_transition_apart(limits: bool) -> None:
    extra = ["model.v_max=0.8", _box(_transition_dict(30, 3.5, 2, 10.0))] if limits else []
    sc = _transition(30, 3.5, 2, 10.0, ["controller.batch=always", *extra])
    sim = build(sc).simulator
    r = sim.run()
    fleet = sim.controllers[0]
    assert fleet.arrays is not None and fleet.arrays.V == 30  # type: ignore[attr-defined]
    assert int(r.fallbacks.sum()) == 0
    assert _pair_distance(r) >= 0.6 - 1e-6
    _check_limits(sc, r)


# -- obstacles ------------------------------------------------------------------------------------
def test_obstacle_rows_sit_at_the_chords_closest_point(rng: np.random.Generator) -> None:
    obs = [Circle(np.array([0.5, 0.0]), 0.7), Box(np.array([-1.0, 2.0]), np.array([1.0, 0.6]))]
    for _ in range(30):
        plan = np.cumsum(rng.normal(scale=0.3, size=(6, 2)), axis=0) + rng.normal(scale=2.5, size=2)
        if min(float(o.distance(plan).min()) for o in obs) < 0.05:
            continue
        n, b, k = obstacle_corridor_rows(plan, obs, 0.3, 0.0, 100.0)
        R = n.shape[0] // 2
        for o, (nn, bb) in zip(obs, ((n[:R], b[:R]), (n[R:], b[R:])), strict=True):
            # the row at each end of a segment: the chord's distance from the obstacle, less the clearance
            s = np.linspace(0, 1, 4001)[:, None]
            for r_, (kk, seg) in enumerate(zip(k[:R], [0, 1, 1, 2, 2, 3, 3, 4, 4], strict=True)):
                pts = plan[seg] + s * (plan[seg + 1] - plan[seg])
                gap = float(o.distance(pts).min())
                margin = float(nn[r_] @ plan[kk + 1] - bb[r_])
                assert margin >= gap - 0.3 - 1e-4  # the plane keeps at least the chord's distance


def test_a_run_through_obstacles_keeps_the_shifted_plans_feasible(watch: _Watch) -> None:
    raw = _transition_dict(12, 3.0, 4, 10.0)
    raw["obstacles"] = [
        {"shape": "circle", "center": [0.0, 0.0], "radius": 0.4},
        {"shape": "box", "center": [1.5, -1.0], "size": [0.6, 0.4]},
    ]
    keep = [v for v in raw["vehicles"] if min(np.hypot(v["position"][0], v["position"][1]) - 0.4,
                                               np.hypot(v["position"][0] - 1.5, v["position"][1] + 1.0) - 0.5) > 0.5]
    raw["vehicles"] = keep
    raw["leaders"] = {v["id"]: raw["leaders"][v["id"]] for v in keep}
    raw["controller"]["batch"] = "never"
    sc = S.from_dict(raw)
    r = build(sc).simulator.run()
    assert watch.updates > 0 and watch.positions >= -1e-6 and watch.inputs >= -1e-6
    assert int(r.fallbacks.sum()) == 0


# -- priorities, settings -------------------------------------------------------------------------
def test_the_priority_order_is_strict_and_total(rng: np.random.Generator) -> None:
    M = 60
    tg = np.round(rng.uniform(-0.5, 3.0, size=M), 1)  # ties on purpose; negative: no goal
    names = np.array([f"v{i:02d}" for i in rng.permutation(M)], dtype=object)
    A = higher_priority(tg[:, None], names[:, None], tg[None, :], names[None, :], 0.1)
    has = tg >= 0
    sub = A[np.ix_(has, has)]
    assert not np.any(sub & sub.T)  # antisymmetric
    off = ~np.eye(sub.shape[0], dtype=bool)
    assert np.all((sub | sub.T)[off])  # total among vehicles with goals
    assert np.all(~np.diag(sub))
    assert not A[~has].any() and not A[:, ~has].any()
    # transitive: a ranking exists (count of the ones each beats is a permutation)
    assert sorted(sub.sum(axis=1).tolist()) == list(range(sub.shape[0]))


def test_a_vehicle_yields_to_the_closest_higher_priority_neighbour() -> None:
    first = np.array([0, 0, 0, 1], dtype=np.intp)
    second = np.array([0, 1, 2, 0], dtype=np.intp)
    gap = np.array([1.0, 0.5, 0.8, 0.9])
    own_tg = np.array([2.0, 0.05])  # vehicle 1 is at its goal
    names = np.array(["a", "b"], dtype=object)
    other_tg = np.array([1.0, 3.0, 1.5])  # neighbour 1 is farther from its goal: lower priority
    other_names = np.array(["x", "y", "z"], dtype=object)
    other_stuck = np.array([True, False, True])
    k = priority_yields(first, second, gap, own_tg, names, other_tg, other_names, other_stuck, 1.2, 0.1, 2)
    assert k[0] == -1  # on its way (not parked): it yields only by the right-hand rule, when stuck
    assert k[1] == 3  # parked at its goal: the stuck neighbour 0 outranks it (pair 3)
    parked = np.array([0.05, 0.05])
    k = priority_yields(first, second, gap, parked, names, other_tg, other_names, other_stuck, 1.2, 0.1, 2)
    assert k[0] == 2  # neighbours 0 and 2 outrank it and are stuck; 2 is closer
    far = priority_yields(first, second, gap, parked, names, other_tg, other_names, other_stuck, 0.7, 0.1, 2)
    assert far[0] == -1  # both beyond reach
    calm = priority_yields(first, second, gap, parked, names, other_tg, other_names, other_stuck & False, 1.2, 0.1, 2)
    assert calm[0] == -1 and calm[1] == -1  # nobody that outranks them is stuck


def test_the_default_mode_is_corridor_where_it_applies_and_refused_where_not() -> None:
    assert S.keepout_mode(S.load("swap-circle")) == "corridor"
    assert S.keepout_mode(S.load("swap-sphere")) == "corridor"
    assert S.keepout_mode(S.load("formation-through-obstacles", ["controller.avoidance.mode=soft"])) == "soft"
    with pytest.raises(ScenarioError, match=r"controller\.avoidance\.mode"):
        S.load("formation-through-obstacles", ["controller.avoidance.mode=corridor"])
    raw = S.read_dict("swap-circle")
    del raw["controller"]["u_max"]
    raw["controller"]["avoidance"]["mode"] = "corridor"
    with pytest.raises(ScenarioError, match="u_max"):
        S.from_dict(raw)


# -- the priority rule's subgoals -------------------------------------------------------------------
def test_a_parked_neighbour_on_the_line_is_passed_beside_it() -> None:
    D = 0.6
    own, goal = np.array([[0.0, 0.0]]), np.array([[5.0, 0.0]])
    others = np.array([[1.0, 0.1], [1.5, -0.2], [-1.0, 0.0], [1.2, 2.0], [4.0, 0.0]])
    parked = np.array([True, True, True, True, True])
    first = np.zeros(5, dtype=np.intp)
    aim = detour_aims(first, np.arange(5, dtype=np.intp), own, goal, others, parked, D, 1)[0]
    # the nearest ahead within 1.05 D of the line and 3 D ahead is neighbour 0 (1 m ahead, 0.1 m
    # to the left): pass it on the right, DETOUR × D beside it
    np.testing.assert_allclose(aim, [1.0, 0.1 - DETOUR * D], atol=1e-12)
    # moving neighbours are left to the corridors; behind, far to the side or too far ahead: none
    moving = np.array([False, False, True, True, True])
    assert np.isnan(detour_aims(first, np.arange(5, dtype=np.intp), own, goal, others, moving, D, 1)).all()


def test_seeking_a_goal_runs_at_the_speed_then_brakes_into_it() -> None:
    own = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    target = np.array([[10.0, 0.0], [0.0, 0.3], [0.02, 0.0]])
    e = np.sqrt((target**2).sum(axis=1))
    pos, vel = seek(own, target, e, np.full(3, 1.0), 0.5, 0.05, True, 1.0)
    speed = np.sqrt((vel**2).sum(axis=1))
    np.testing.assert_allclose(speed[:2], [1.0, np.sqrt(2 * 0.5 * 0.3)], atol=1e-12)
    np.testing.assert_allclose(vel[0] / speed[0], [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(pos[0], [1.0, 0.0], atol=1e-12)  # the lead (1 s) at the speed
    np.testing.assert_allclose(pos[1], [0.0, min(0.3, 1.0 * speed[1])], atol=1e-12)
    np.testing.assert_allclose(pos[2], target[2])  # within the hold distance: the goal, at rest
    np.testing.assert_allclose(vel[2], 0.0)


def test_a_held_back_vehicle_keeps_right_after_the_grace_and_turns_back_when_free() -> None:
    own, target = np.zeros((1, 2)), np.array([[10.0, 0.0]])
    D, dt, far = 0.6, 0.2, np.array([10.0])
    crowded = np.array([True])
    level, turns = np.zeros(1), []
    for _ in range(int(round((TURN_GRACE + TURN_RAMP + 1.0) / dt))):  # stopped among moving neighbours
        level, turn = keep_right(level, own, target, np.zeros((1, 2)), np.ones(1), crowded, dt, far, D)
        turns.append(float(turn[0]))
    k_grace = int(round(TURN_GRACE / dt))
    assert max(turns[:k_grace]) == 0.0  # nothing within the grace
    assert turns[k_grace] == pytest.approx(TURN * dt / TURN_RAMP)  # then ramping up
    assert turns[-1] == pytest.approx(TURN)  # up to the full turn, no further
    assert level[0] == pytest.approx(TURN_GRACE + TURN_RAMP)
    # turned by TURN and running at full speed along the turned direction: not held back any more
    run = np.array([[np.cos(TURN), -np.sin(TURN)]])
    level2, turn2 = keep_right(level, own, target, run, np.ones(1), crowded, dt, far, D)
    assert level2[0] == pytest.approx(level[0] - dt) and turn2[0] < turns[-1]
    # no moving neighbour: it turns back; near the goal the turn fades out
    assert keep_right(level, own, target, np.zeros((1, 2)), np.ones(1), ~crowded, dt, far, D)[0][0] < level[0]
    half = np.array([0.5 * TURN_FADE * D])
    assert keep_right(level, own, target, np.zeros((1, 2)), np.ones(1), crowded, dt, half, D)[1][0] == pytest.approx(0.5 * TURN)
    # the seek direction is turned clockwise (to the right) by the turn
    _, vel = seek(own, target, far, np.ones(1), 0.5, 0.05, True, 1.0, np.array([np.pi / 2]))
    np.testing.assert_allclose(vel[0], [0.0, -1.0], atol=1e-12)


def test_a_conflict_ahead_is_the_truncated_velocity_obstacle_of_the_wanted_velocity() -> None:
    """Own vehicle at the origin, seeking +x at 1 m/s; neighbours given by position and velocity,
    the expected answer from the closest approach worked out by hand (D = 0.6 m, δ = 0.2 s)."""
    D, dt = 0.6, 0.2
    assert ANTICIPATE == 1.5 and LOOK * D >= 3.0  # the cases below are written for these
    cases = [  # (position, velocity, moving, conflict)
        ((2.0, 0.3), (-1.0, 0.0), True, True),  # head-on: closest at t* = 1 s, 0.3 m < D
        ((2.0, 0.7), (-1.0, 0.0), True, False),  # passes 0.7 m beside
        ((2.0, 0.3), (-1.0, 0.0), False, False),  # parked at its goal: the detours pass it
        ((4.0, 0.0), (-1.0, 0.0), True, False),  # closest at t* = 2 s > ANTICIPATE
        ((-1.0, 0.0), (2.0, 0.0), True, False),  # behind
        ((1.0, 0.0), (1.0, 0.0), True, False),  # ahead at the same velocity: never closer
        ((1.0, 0.2), (0.0, 0.0), True, True),  # standing 1 m ahead (not parked): t* = 1 s, 0.2 m
        ((1.0, 1.0), (0.0, -1.0), True, True),  # crossing from the left: c = (-1, -1), t* = 1 s, miss 0
    ]
    for pos, vel, moving, want in cases:
        other = np.array([pos])
        nxt = other + dt * np.array([vel])
        got = closing_ahead(
            np.zeros(1, dtype=np.intp), np.zeros(1, dtype=np.intp), np.zeros((1, 2)), np.array([[10.0, 0.0]]),
            np.ones(1), other, nxt, np.array([moving]), D, dt, 1,
        )
        assert bool(got[0]) is want, (pos, vel, moving)
    # a predicted conflict skips the grace: the turn ramps from the first update
    level, turn = keep_right(
        np.zeros(1), np.zeros((1, 2)), np.array([[10.0, 0.0]]), np.array([[1.0, 0.0]]), np.ones(1),
        np.array([False]), dt, np.array([10.0]), D, np.array([True]),
    )
    assert level[0] == pytest.approx(TURN_GRACE + dt) and turn[0] == pytest.approx(TURN * dt / TURN_RAMP)


def test_the_progress_timer_counts_the_time_since_the_vehicle_got_closer() -> None:
    """Distances to the goal over five updates (δ = 0.2 s), the timer worked out by hand: closer by more
    than PROGRESS = 0.1 m restarts it, at the goal it is 0, otherwise it counts up."""
    assert subgoals.PROGRESS == 0.1
    dt, tol = 0.2, 0.1
    seq = [5.0, 4.95, 4.85, 4.89, 4.70, 0.05]  # first; 0.05 closer; 0.15 closer than the best; back; 0.15; at the goal
    want_best = [5.0, 5.0, 4.85, 4.85, 4.70, 0.05]
    want_idle = [0.0, 0.2, 0.0, 0.2, 0.0, 0.0]
    best, idle = np.array([np.inf]), np.array([0.0])
    for e, wb, wi in zip(seq, want_best, want_idle, strict=True):
        best, idle = subgoals.progress(best, idle, np.array([e]), tol, dt)
        assert best[0] == pytest.approx(wb) and idle[0] == pytest.approx(wi), e
    # getting nowhere for IDLE_TIME: the messages tell the neighbours it is stuck
    best, idle = np.array([3.0]), np.array([0.0])
    for _ in range(int(round(subgoals.IDLE_TIME / dt))):
        best, idle = subgoals.progress(best, idle, np.array([3.0]), tol, dt)
    assert idle[0] == pytest.approx(subgoals.IDLE_TIME)


def test_the_goal_is_held_at_rest_once_the_vehicle_must_brake() -> None:
    own = np.zeros((3, 2))
    goal = np.array([[0.7, 0.0], [0.7, 0.0], [0.3, 0.0]])
    velocity = np.array([[1.0, 0.0], [-1.0, 0.0], [0.5, 0.0]])  # toward, away, slower toward
    brake = braking_distance(own, goal, velocity, 1.0, 0.2)
    np.testing.assert_allclose(brake, [1.0 / 2.0 + 0.2, 0.0, 0.25 / 2.0 + 0.1], atol=1e-12)
    e = np.sqrt((goal**2).sum(axis=1))
    pos, vel = seek(own, goal, e, np.ones(3), 0.5, 0.05, True, 1.0, None, brake)
    np.testing.assert_allclose(pos[0], goal[0])  # 0.7 m away at 1 m/s: brake now, the goal at rest
    np.testing.assert_allclose(vel[0], 0.0)
    assert vel[1, 0] > 0 and vel[2, 0] > 0  # moving away, or slow enough: still pulled in


def _lone(extra: list[str]) -> Any:
    sets = ["vehicles.route=straight", "vehicles.transitions=random", "vehicles.shape=disc", "vehicles.count=2",
            "vehicles.spacing=15", "seed=0", "duration=14", *extra]
    return S.load("swap-circle", sets)


def test_the_seek_lead_is_the_controllers_cruise_equilibrium() -> None:
    # ℓ1-soft rows: no stop input, and the controller propagates the reference at its velocity,
    # so a reference starting at the vehicle's own position is already consistent: lead 0
    soft = build(_lone(["controller.avoidance.mode=soft", "controller.avoidance.deadlock=priority"]))
    assert abs(seek_lead(soft.simulator.controllers[0], 1.0)) < 1e-9
    # corridors end every plan at rest: the equilibrium reference sits behind the vehicle
    sc = _lone([])
    ctrl = build(sc).simulator.controllers[0]
    lead = seek_lead(ctrl, 1.0)
    assert -1.0 < lead < 0.0
    # with the speed bound at the seek speed, half the horizon: the bound holds the vehicle
    assert seek_lead(build(_lone(["model.v_max=1.0"])).simulator.controllers[0], 1.0) == pytest.approx(1.0)
    # a lone vehicle without a speed bound cruises at its 1 m/s (half the horizon: 1.7 m/s)
    r = build(sc).simulator.run()
    V = r.states[:, :, list(r.velocity_indices)]
    top = float(np.sqrt((V * V).sum(axis=-1)).max())
    assert 0.95 < top <= 1.0 + 1e-3
    assert subgoals.SEEK_DECEL > 0
