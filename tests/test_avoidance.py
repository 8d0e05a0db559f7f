"""Keep-out of vehicles and obstacles (flotilla.control.keepout).

- geometry: two vehicles that both satisfy their separating planes are at least D apart;
  a point on the safe side of an obstacle row is at least the keep-out from the obstacle;
- between samples: a quadratic path whose samples keep ``D_s`` keeps ``D`` at every time;
- the ℓ1 penalty is exact: the soft solution equals the hard one (and a second solver's);
- closed loop, on the plant's log step: a small swap has no collision and arrives, a
  formation crossing obstacles never touches one, and without avoidance both fail;
- the fleet runner (one KD-tree per update) equals one controller per vehicle.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from flotilla import scenario as S
from flotilla.build import build
from flotilla.collisions import avoidance_metrics
from flotilla.control.keepout.geometry import keepout_rows, obstacle_rows, sample_distance
from flotilla.control.keepout.rows import Rows, solve_with_rows
from flotilla.control.keepout.settings import AvoidanceSettings
from flotilla.solvers.base import QP, make_solver
from flotilla.world import Box, Circle


def test_two_vehicles_on_their_sides_of_the_plane_are_apart(rng: np.random.Generator) -> None:
    s = AvoidanceSettings(between_samples=False)
    D = 0.55
    for _ in range(200):
        a, b = rng.normal(size=2), rng.normal(size=2)
        if np.linalg.norm(a - b) < D:
            continue
        ni, bi = keepout_rows(a, a[None], b[None], b[None, None], np.array([D]), s, 0.2)
        nj, bj = keepout_rows(b, b[None], a[None], a[None, None], np.array([D]), s, 0.2)
        assert ni[0, 0] @ a >= bi[0, 0] - 1e-12  # the previous predictions satisfy the rows
        np.testing.assert_allclose(ni[0, 0], -nj[0, 0])  # one plane, two sides
        p = a + rng.normal(scale=1.0, size=(500, 2))
        q = b + rng.normal(scale=1.0, size=(500, 2))
        ok = (p @ ni[0, 0] >= bi[0, 0]) & (q @ nj[0, 0] >= bj[0, 0])
        assert np.all(np.linalg.norm(p[ok] - q[ok], axis=1) >= D - 1e-9)


@pytest.mark.parametrize("ob", [Circle(np.array([1.0, 2.0]), 0.7), Box(np.array([-1.0, 0.5]), np.array([1.2, 0.6]))])
def test_obstacle_rows_keep_the_clearance(ob: object, rng: np.random.Generator) -> None:
    s = AvoidanceSettings(between_samples=False, margin=0.05, sensing_radius=50.0, obstacle_rotation=0.4)
    r = 0.25
    for _ in range(50):
        own = rng.uniform(-4, 4, size=(3, 2))
        if np.any(ob.distance(own) <= 0):  # type: ignore[attr-defined]
            continue
        n, b, _ = obstacle_rows(own[0], own, [ob], r, s, 0.2)
        pts = rng.uniform(-5, 5, size=(2000, 2))
        for row in range(n.shape[0]):
            safe = pts @ n[row] >= b[row]
            assert np.all(ob.distance(pts[safe]) >= r + s.margin - 1e-9)  # type: ignore[attr-defined]


def test_the_sample_margin_holds_between_samples(rng: np.random.Generator) -> None:
    D, dt, amax = 0.55, 0.2, 2.0
    tau = np.linspace(0.0, dt, 201)
    for _ in range(2000):
        r0 = rng.normal(size=2) * 2
        v = rng.normal(size=2) * 2
        a = rng.normal(size=2)
        a *= amax * rng.uniform() / np.linalg.norm(a)
        r1 = r0 + v * dt + 0.5 * a * dt**2
        Ds = sample_distance(D, amax * dt * dt / 8, np.linalg.norm(r1 - r0))
        if min(np.linalg.norm(r0), np.linalg.norm(r1)) < Ds:
            continue
        path = r0 + np.outer(tau, v) + 0.5 * np.outer(tau**2, a)
        assert np.linalg.norm(path, axis=1).min() >= D - 1e-9


def test_the_l1_penalty_is_exact(rng: np.random.Generator) -> None:
    n = 6
    M = rng.normal(size=(n, n))
    H = M @ M.T + np.eye(n)
    f = rng.normal(size=n)
    lb, ub = -np.ones(n), np.ones(n)
    A = rng.normal(size=(4, n))
    lower = A @ rng.uniform(-0.5, 0.5, size=n) - 0.1  # feasible
    rows = Rows(A, lower)
    soft = solve_with_rows(H, f, lb, ub, rows, AvoidanceSettings(mode="soft", penalty=1e4))
    hard = solve_with_rows(H, f, lb, ub, rows, AvoidanceSettings(mode="hard"))
    other = make_solver("clarabel")
    other.setup(QP(H, f, lb, ub, A, lower, np.full(4, np.inf)))
    ref = other.solve()
    assert soft.status.ok and hard.status.ok and ref.status.ok
    assert soft.slack < 1e-7
    np.testing.assert_allclose(soft.x, hard.x, atol=1e-6)
    np.testing.assert_allclose(hard.x, ref.x, atol=1e-5)


def _swap(n: int, *extra: str) -> dict[str, object]:
    sc = S.load("swap-circle", [f"vehicles.count={n}", "duration=45", *extra])
    return avoidance_metrics(build(sc).simulator.run())


def test_a_small_swap_keeps_apart_on_the_log_step_and_arrives() -> None:
    m = _swap(8)
    assert m["vehicle_collisions"] == 0 and m["min_vehicle_clearance"] >= 0.05 - 1e-6  # type: ignore[operator]
    assert m["success"] and m["deadlocks"] == 0
    off = _swap(8, "controller.avoidance.mode=off", "vehicles.route=straight")
    assert off["vehicle_collisions"] > 0  # the straight antipodal swap without keep-out collides


def test_a_formation_crossing_obstacles_never_touches_one() -> None:
    sc = S.load("formation-through-obstacles", ["duration=24"])
    m = avoidance_metrics(build(sc).simulator.run())
    assert m["obstacle_collisions"] == 0 and m["min_obstacle_clearance"] >= 0.0
    assert m["vehicle_collisions"] == 0
    off = S.load("formation-through-obstacles", ["duration=24", "controller.avoidance.mode=off"])
    assert avoidance_metrics(build(off).simulator.run())["obstacle_collisions"] > 0


def test_the_fleet_runner_equals_one_controller_per_vehicle() -> None:
    args = ["vehicles.count=6", "duration=6"]
    a = build(S.load("swap-circle", [*args, "controller.batch=always"])).simulator
    b = build(S.load("swap-circle", [*args, "controller.batch=never"])).simulator
    assert len(a.controllers) == 1 and len(b.controllers) == 6
    ra, rb = a.run(), b.run()
    np.testing.assert_allclose(ra.states, rb.states, atol=1e-9)
    counts = a.controllers[0].counts  # type: ignore[attr-defined]
    assert counts["constrained_solves"] + counts["box_solves"] == 6 * 30
    assert counts["constrained_solves"] > 0


def test_flotilla_agents_on_a_swap_equals_flotilla_run(tmp_path: object) -> None:
    """Predicted positions travel over the runtime's wire: the same trajectory to 1e-9."""
    import subprocess
    import sys
    from pathlib import Path

    from flotilla.build import simulate
    from flotilla.sim.result import Result

    pytest.importorskip("zenoh")
    out = Path(str(tmp_path)) / "agents"
    sets = ["vehicles.count=10", "duration=3.0"]
    cmd = [sys.executable, "-m", "flotilla", "agents", "swap-circle", "--out", str(out), "-q", "--no-figures"]
    p = subprocess.run([*cmd, *[x for s in sets for x in ("--set", s)]], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    a = Result.load(out)
    b = simulate(S.load("swap-circle", sets))
    np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.inputs, b.inputs, rtol=0, atol=1e-9)


def test_the_centralized_mpc_keeps_apart_and_out_of_obstacles() -> None:
    sc = S.load("swap-circle", ["vehicles.count=5", "duration=25", "controller.type=centralized"])
    m = avoidance_metrics(build(sc).simulator.run())
    assert m["vehicle_collisions"] == 0 and m["success"]
    sc = S.load("formation-through-obstacles", ["duration=20", "controller.type=centralized"])
    m = avoidance_metrics(build(sc).simulator.run())
    assert m["obstacle_collisions"] == 0 and m["vehicle_collisions"] == 0


def test_the_mixed_integer_keep_out_solves_its_disjunctions_exactly(rng: np.random.Generator) -> None:
    """DAQP's branch and bound (the Fukushima family's backend) against every binary assignment."""
    from flotilla.control.keepout.geometry import polygon_faces

    n = 4
    M = rng.normal(size=(n, n))
    H = M @ M.T + np.eye(n)
    f = rng.normal(size=n)
    faces = polygon_faces(2)
    groups = []
    for _ in range(2):
        Ag = faces @ rng.normal(size=(2, n))
        groups.append((Ag, rng.uniform(-0.5, 0.5, size=faces.shape[0])))
    rows = Rows(np.zeros((0, n)), np.zeros(0), 0, tuple(groups))
    s = AvoidanceSettings(mode="exact", big_m=50.0, penalty=1e4)
    sol = solve_with_rows(H, f, -np.ones(n), np.ones(n), rows, s)
    assert sol.status.ok
    best = np.inf
    for a in range(faces.shape[0]):
        for b in range(faces.shape[0]):
            A = np.vstack([groups[0][0][a], groups[1][0][b]])
            lo = np.array([groups[0][1][a], groups[1][1][b]])
            ref = solve_with_rows(H, f, -np.ones(n), np.ones(n), Rows(A, lo), AvoidanceSettings(mode="soft", penalty=1e4))
            if ref.status.ok and ref.slack < 1e-9:
                best = min(best, ref.cost)
    assert sol.slack < 1e-7
    assert sol.cost == pytest.approx(best, abs=1e-5)


def test_the_wheeled_fl_mpc_keeps_out_of_obstacles_with_rows_instead_of_potentials() -> None:
    from flotilla.metrics import compute

    def run(avoid: dict[str, object] | None) -> dict[str, object]:
        d = S.read_dict("kamel2015-obstacles")
        d["controller"].pop("apf", None)
        if avoid is not None:
            d["controller"]["avoidance"] = avoid
        sc = S.from_dict(d)
        S.check(sc)
        return compute(build(sc).simulator.run())

    assert run(None)["collisions"] > 0  # no potentials, no rows: it drives into the boxes
    m = run({"mode": "soft", "vehicles": False, "margin": 0.15})
    assert m["collisions"] == 0 and m["min_obstacle_clearance"] > 0  # type: ignore[operator]
    with pytest.raises(S.ScenarioError, match=r"controller\.avoidance\.planes"):
        d = S.read_dict("kamel2015-obstacles")  # robots keep out of each other with cells only
        d["controller"]["avoidance"] = {"mode": "soft", "planes": "predicted"}
        S.check(S.from_dict(d))


def test_reproduce_swap_writes_its_report(tmp_path: object) -> None:
    from pathlib import Path

    from flotilla.reproduce import swap

    out = Path(str(tmp_path))
    report = swap.reproduce(out, seeds=1, progress=False, sizes=(4,), modes=("off", "soft"))
    text = report.read_text()
    for route in ("straight", "rotary"):
        assert f"| 4 | {route} | off |" in text and f"| 4 | {route} | soft |" in text
    assert (out / "swap_paths.png").exists() and (out / "swap_closest.png").exists()
    runs = {(r["route"], r["mode"]): r for r in json.loads((out / "summary.json").read_text())["runs"]}
    assert runs[("straight", "soft")]["vehicle_collisions"] == 0 and runs[("rotary", "soft")]["vehicle_collisions"] == 0
    assert runs[("straight", "off")]["vehicle_collisions"] > 0
