"""Deadlock rules of the keep-out layer: priority by id keeps the pairwise guarantee.

With ``priority_share`` the free gap between two predictions is split unevenly (the larger id
gets ``½ + share``), but the two vehicles' rows still add up: if both hold, they are ``D``
apart, and each one's previous prediction satisfies its own row (the hard problem stays
feasible).
"""

from __future__ import annotations

import numpy as np
import pytest

from flotilla import scenario as S
from flotilla.control.keepout.geometry import keepout_rows
from flotilla.control.keepout.settings import AvoidanceSettings


@pytest.mark.parametrize("share", [0.1, 0.3, 0.5])
def test_uneven_shares_of_the_gap_keep_two_vehicles_apart(rng: np.random.Generator, share: float) -> None:
    s = AvoidanceSettings(between_samples=False, priority_share=share)
    D = 0.6
    for _ in range(200):
        a, b = rng.normal(size=2) * 2, rng.normal(size=2) * 2
        if np.linalg.norm(a - b) < D:
            continue
        ni, bi = keepout_rows(a, a[None], b[None], b[None, None], np.array([D]), s, 0.2, np.array([1.0]))
        nj, bj = keepout_rows(b, b[None], a[None], a[None, None], np.array([D]), s, 0.2, np.array([-1.0]))
        assert ni[0, 0] @ a >= bi[0, 0] - 1e-12 and nj[0, 0] @ b >= bj[0, 0] - 1e-12
        gap = np.linalg.norm(a - b) - D
        # the larger id may move (1/2 + share) of the gap towards the other, the smaller the rest
        assert ni[0, 0] @ a - bi[0, 0] == pytest.approx((0.5 + share) * gap, abs=1e-9)
        assert nj[0, 0] @ b - bj[0, 0] == pytest.approx((0.5 - share) * gap, abs=1e-9)
        p = a + rng.normal(size=(400, 2))
        q = b + rng.normal(size=(400, 2))
        ok = (p @ ni[0, 0] >= bi[0, 0]) & (q @ nj[0, 0] >= bj[0, 0])
        assert np.all(np.linalg.norm(p[ok] - q[ok], axis=1) >= D - 1e-9)


def test_speed_spread_staggers_the_references_by_id() -> None:
    sc = S.load("swap-circle", ["vehicles.count=10", "vehicles.route=straight", "vehicles.speed_spread=0.5"])
    speed = np.array([v.speed for v in sc.vehicles], float)
    assert all(v.goal is not None for v in sc.vehicles) and not sc.leaders
    assert speed.max() == pytest.approx(1.0, abs=0.05) and speed.min() >= 0.5 - 1e-9
    assert np.unique(np.round(speed, 3)).size >= 8  # not all alike
