"""Buffered Voronoi cells as the inter-vehicle planes (``controller.avoidance.planes = "voronoi"``).

- geometry: the faces two vehicles write for each other are one plane with opposite normals,
  so any two points in the two cells are at least ``D = 2 r_s`` apart (the cells are disjoint
  with the buffer), and the face is the same on every predicted step;
- the theory's property in closed loop, on the plant's log step with the between-samples
  margin: two hard-BVC vehicles head-on, and a small fleet with random starts and goals, that
  start at least ``D`` apart stay at least ``D`` apart (clearance ≥ margin) at every time;
- the fleet's array rows (:func:`flotilla.control.keepout.fleet_rows.fleet_rows`) are the
  per-vehicle rows: the fleet run with them equals one controller per vehicle to 1e-9;
- a bad ``planes`` value exits 2 with one line naming the key.
"""

from __future__ import annotations

import subprocess
import sys
from typing import Any

import numpy as np
import pytest

from flotilla import scenario as S
from flotilla.build import build
from flotilla.collisions import avoidance_metrics
from flotilla.control.drhc.fleet import AvoidingFleet
from flotilla.control.keepout.geometry import pair_keepout_rows
from flotilla.control.keepout.settings import AvoidanceSettings

RADIUS, MARGIN = 0.25, 0.1


def test_the_two_faces_are_one_plane_and_the_cells_are_disjoint(rng: np.random.Generator) -> None:
    s = AvoidanceSettings(planes="voronoi", between_samples=False)
    for _ in range(50):
        pi, pj = rng.normal(size=2) * 3, rng.normal(size=2) * 3
        own_i, own_j = rng.normal(size=(1, 6, 2)), rng.normal(size=(1, 6, 2))  # predictions: ignored
        D = np.array([0.6])
        ni, bi = pair_keepout_rows(pi[None], own_i, pj[None], own_j, D, s, 0.2)
        nj, bj = pair_keepout_rows(pj[None], own_j, pi[None], own_i, D, s, 0.2)
        g = float(np.linalg.norm(pi - pj))
        n = (pi - pj) / g
        np.testing.assert_allclose(ni[0], np.tile(n, (6, 1)), atol=1e-12)  # every step: the same face
        np.testing.assert_allclose(nj[0], -ni[0], atol=1e-12)
        np.testing.assert_allclose(bi[0], n @ (pi + pj) / 2 + D[0] / 2, atol=1e-12)  # Zhou et al.'s cell
        # any point of i's cell and any of j's are D apart: nᵀ(x − y) ≥ b_i + b_j ≥ D
        np.testing.assert_allclose(bi[0] + bj[0], D[0], atol=1e-12)
        x = rng.normal(size=(200, 2)) * 3
        y = rng.normal(size=(200, 2)) * 3
        xi = x[x @ n >= bi[0, 0]]
        yj = y[y @ -n >= bj[0, 0]]
        if xi.size and yj.size:
            gap = np.sqrt(((xi[:, None] - yj[None]) ** 2).sum(axis=-1)).min()
            assert gap >= D[0] - 1e-12


def test_the_between_samples_buffer_adds_only_the_bend() -> None:
    s = AvoidanceSettings(planes="voronoi", u_max=1.0)
    own = np.zeros((1, 4, 2))
    _, b = pair_keepout_rows(np.zeros((1, 2)), own, np.array([[2.0, 0.0]]), own + 2, np.array([0.6]), s, 0.2)
    bend = 2 * np.sqrt(2) * 1.0 * 0.2**2 / 8  # ⅛ a δ², a = 2 √d u_max (relative)
    # n = (−1, 0): −x ≥ −1 + (0.6 + bend)/2 on every step (no chord term: one plane, convex)
    np.testing.assert_allclose(b[0], -1.0 + (0.6 + bend) / 2, atol=1e-12)


def _random_fleet(seed: int, n: int) -> dict[str, Any]:
    """``n`` double integrators at rest, random starts and goals ≥ 1.2 m apart, crossing."""
    rng = np.random.default_rng(seed)

    def spread(k: int) -> np.ndarray:
        pts: list[np.ndarray] = []
        while len(pts) < k:
            p = rng.uniform(-3.0, 3.0, size=2)
            if all(np.linalg.norm(p - q) >= 1.2 for q in pts):
                pts.append(p)
        return np.array(pts)

    start, goal = spread(n), spread(n)
    d = S.read_dict("swap-circle")
    d["vehicles"] = [{"id": f"v{k}", "position": start[k].tolist(), "radius": RADIUS} for k in range(n)]
    d["leaders"] = {
        f"v{k}": {"waypoints": [[0.0, *start[k].tolist()], [float(np.linalg.norm(goal[k] - start[k])) + 1e-3, *goal[k].tolist()]]}
        for k in range(n)
    }
    d["duration"] = 16.0
    return d


def _hard_voronoi(d: dict[str, Any]) -> dict[str, Any]:
    d["controller"]["avoidance"].update(mode="hard", planes="voronoi", margin=MARGIN, priority_share=0.0)
    return d


@pytest.mark.parametrize(
    "case",
    ["head-on", "random0", "random2"],  # fleets that collide without keep-out
)
def test_hard_voronoi_vehicles_that_start_apart_stay_apart_on_the_log_step(case: str) -> None:
    if case == "head-on":
        d = S.read_dict("swap-circle")
        d["vehicles"].update(count=2, spacing=3.0, route="straight")  # head-on: straight references
        d["duration"] = 16.0
    else:
        d = _random_fleet(int(case[-1]), 6)
    sc = S.from_dict(_hard_voronoi(d))
    S.check(sc)
    r = build(sc).simulator.run()
    m = avoidance_metrics(r)
    # the log step is the plant's (0.02 s), 10 per update: the between-samples buffer holds between
    assert r.times[1] - r.times[0] == pytest.approx(sc.sim.plant_step)
    assert m["vehicle_collisions"] == 0
    assert m["min_vehicle_clearance"] >= MARGIN - 1e-6  # ‖p_i − p_j‖ ≥ 2 r_s = 2 r + margin
    assert int(r.fallbacks.sum()) == 0  # every hard update was feasible: the property applies
    off = S.from_dict({**d, "controller": {**d["controller"], "avoidance": {"mode": "off"}}})
    assert avoidance_metrics(build(off).simulator.run())["vehicle_collisions"] > 0  # a real test


def test_the_fleets_voronoi_rows_are_the_per_vehicle_rows() -> None:
    args = ["vehicles.count=10", "duration=8", "controller.avoidance.mode=soft", "controller.avoidance.planes=voronoi"]
    a = build(S.load("swap-circle", [*args, "controller.batch=always"])).simulator
    fleet = a.controllers[0]
    assert isinstance(fleet, AvoidingFleet) and fleet._fleet_rows
    fleet.batched = False  # the fleet's array rows, solved one by one as each vehicle would
    b = build(S.load("swap-circle", [*args, "controller.batch=never"])).simulator
    ra, rb = a.run(), b.run()
    np.testing.assert_allclose(ra.states, rb.states, rtol=0, atol=1e-9)
    assert fleet.counts["constrained_solves"] > 0
    # and the option changes the plan (the rows are not the predicted planes')
    c = build(S.load("swap-circle", ["vehicles.count=10", "duration=8", "controller.avoidance.mode=soft", "controller.batch=never"])).simulator
    assert np.abs(c.run().states - rb.states).max() > 1e-3


def test_a_bad_planes_value_exits_2_naming_the_key(tmp_path: object) -> None:
    with pytest.raises(S.ScenarioError, match=r"controller\.avoidance\.planes"):
        S.load("swap-circle", ["controller.avoidance.planes=cells"])
    out = str(tmp_path)
    cmd = [sys.executable, "-m", "flotilla", "run", "swap-circle", "--out", out, "-q", "--set", "controller.avoidance.planes=cells"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "controller.avoidance.planes" in lines[0]
