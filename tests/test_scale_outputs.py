"""Large-fleet outputs: O(N log N) metrics against brute force, Parquet round trips, figures."""

from __future__ import annotations

import numpy as np
import pytest

from flotilla import metrics, scenario
from flotilla.build import simulate
from flotilla.pairs import min_pair_distance, nearest_distances


def _brute_min(P: np.ndarray) -> float:
    T, V, _ = P.shape
    best = np.inf
    for i in range(V):
        for j in range(i + 1, V):
            best = min(best, float(np.sqrt(((P[:, i] - P[:, j]) ** 2).sum(axis=1)).min()))
    return best


@pytest.mark.parametrize("d", [1, 2, 3])
def test_min_pair_distance_equals_all_pairs(d: int, rng: np.random.Generator) -> None:
    P = rng.normal(size=(7, 60, d)) * 5
    P[3, 10] = P[3, 11] + 1e-3  # one close pair at one time
    assert min_pair_distance(P) == pytest.approx(_brute_min(P), rel=1e-12)
    near = nearest_distances(P[0])
    D = np.sqrt(((P[0][:, None] - P[0][None]) ** 2).sum(axis=2))
    np.fill_diagonal(D, np.inf)
    np.testing.assert_allclose(near, D.min(axis=1), rtol=1e-12)
    assert min_pair_distance(P[:, :1]) is None


def test_vectorized_closed_loop_cost_equals_per_vehicle_sum() -> None:
    r = simulate(scenario.load("scale", ["vehicles.count=12", "duration=1.0"]))
    Q, Qr, R = (np.asarray(r.meta[k]) for k in ("Q", "Q_rel", "R"))
    dt = np.diff(r.times)
    total = 0.0
    for v, vid in enumerate(r.vehicles):
        W = Q if vid in r.meta["leaders"] else Qr
        e, u = r.errors[:-1, v], r.inputs[:-1, v]
        total += float(np.sum(dt * (np.einsum("ti,ij,tj->t", e, W, e) + np.einsum("ti,ij,tj->t", u, R, u))))
    assert metrics.closed_loop_cost(r) == pytest.approx(total, rel=1e-12)
