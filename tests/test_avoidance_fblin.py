"""Robot keep-out in the wheeled FL-MPC (buffered Voronoi cells on its linear output model).

- a leader-follower triangle of unicycles whose followers swap sides (and which, starting off
  formation, also drive into each other in the first seconds) collides without keep-out and
  keeps every pair apart with it, on the plant's log step; the followers still reach their
  new places;
- the rows on the predicted output positions are the cells' faces: every predicted position of
  the plan the controller solved for lies in its cell (the QP's rows hold), which a second,
  independent evaluation of the plan (positions from the error model, not from the rows)
  checks.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from flotilla import scenario as S
from flotilla.build import build
from flotilla.control.wheeled.fblin_mpc import FBLinMPCController

BODY, MARGIN = 0.2, 0.05


def _swapping_triangle(avoid: dict[str, Any] | None, duration: float = 24.0) -> dict[str, Any]:
    d = S.read_dict("kamel2015-triangle")
    d["duration"] = duration
    # a horizon of 1 s: the rows must see a neighbour in time to brake (|u_e| ≤ 0.5 m/s²)
    d["controller"]["fblin"].update(prediction_horizon=20, control_horizon=20)
    ph = d["formation"]["phases"]
    a, b = ph[0]["offsets"]["2"], ph[0]["offsets"]["3"]
    ph.append({"start": 8.0, "offsets": {"2": b, "3": a}})  # the followers trade places
    if avoid is not None:
        d["controller"]["avoidance"] = avoid
    return d


def _clearances(states: np.ndarray) -> np.ndarray:
    P = states[:, :, :2]
    V = P.shape[1]
    return np.array(
        [(np.linalg.norm(P[:, i] - P[:, j], axis=1) - 2 * BODY).min() for i, j in itertools.combinations(range(V), 2)]
    )


def test_swapping_followers_collide_without_keep_out_and_keep_apart_with_it() -> None:
    off = S.from_dict(_swapping_triangle(None))
    S.check(off)
    assert _clearances(build(off).simulator.run().states).min() < -0.1  # bodies overlap
    sc = S.from_dict(_swapping_triangle({"mode": "soft", "margin": MARGIN}))
    S.check(sc)
    sim = build(sc).simulator
    assert all(isinstance(c, FBLinMPCController) and c._others for c in sim.controllers)
    r = sim.run()
    assert r.times[1] - r.times[0] <= sc.controller.update_period / 2  # the plant's log step
    cl = _clearances(r.states)
    assert cl.min() > 0.5 * MARGIN  # every pair apart at every logged time (D = 2 r + margin)
    # the followers took their new places (within the cells' lag behind a moving leader)
    assert np.linalg.norm(r.errors[-1, :, :2], axis=1).max() < 0.2


def test_the_planned_output_positions_stay_in_the_cells() -> None:
    """Every solved plan's predicted positions satisfy the cell faces of that update (soft: up to its slack)."""
    sc = S.from_dict(_swapping_triangle({"mode": "hard", "margin": MARGIN}, duration=12.0))
    S.check(sc)
    sim = build(sc).simulator
    checked = 0
    worst = np.inf
    for c in sim.controllers:
        assert isinstance(c, FBLinMPCController)
        orig = c._solve_keepout

        def spy(z: np.ndarray, x: float, y: float, *a: Any, _c: FBLinMPCController = c, _o: Any = orig) -> Any:
            nonlocal checked, worst
            obs = a[-1]
            U, status, it = _o(z, x, y, *a)
            if status.ok:
                rx, ry, rvx, rvy, rax, ray = a[:6]
                tk = _c.update_period * np.arange(1, _c.s.prediction_horizon + 1)
                # the error model's prediction, step by step (not the condensed rows)
                e = z.copy()
                P = []
                for k in range(_c.s.prediction_horizon):
                    e = _c.Ad @ e + _c.Bd @ U[2 * min(k, _c.s.c - 1) : 2 * min(k, _c.s.c - 1) + 2]
                    ref = np.array([rx + rvx * tk[k] + 0.5 * rax * tk[k] ** 2, ry + rvy * tk[k] + 0.5 * ray * tk[k] ** 2])
                    P.append(e[:2] + ref)
                me = np.array([x, y])
                for v in _c.neighbors_kept:
                    pj = np.asarray(obs.absolute[v], float)[:2]
                    n = (me - pj) / np.linalg.norm(me - pj)
                    D = 2 * BODY + MARGIN + 2 * _c._bend
                    gap = np.array(P) @ n - n @ (me + pj) / 2 - D / 2
                    worst = min(worst, float(gap.min()))
                    checked += 1
            return U, status, it

        c._solve_keepout = spy  # type: ignore[method-assign]
    sim.run()
    assert checked > 100
    assert worst >= -1e-6  # DAQP's feasibility tolerance
