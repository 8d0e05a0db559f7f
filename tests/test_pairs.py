"""The two ways of measuring pairs agree to the last bit: every pair in arrays (small fleets) and
a KD-tree per log step (large ones); both against a brute-force double loop."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flotilla import collisions, pairs


def _kd_tree_path(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(pairs, "ALL_PAIRS_MAX", 0)
    monkeypatch.setattr(collisions, "ALL_PAIRS_MAX", 0)


def _brute(P: np.ndarray, radii: np.ndarray) -> tuple[int, int, float, np.ndarray]:
    """Contacts, contact steps, clearance (of pairs within 2 r_max) and closest approach, pair by pair."""
    T, V, _ = P.shape
    reach = 2 * radii.max()
    touched, steps, clear, closest = set(), 0, np.inf, np.full(V, np.inf)
    for i, j in itertools.combinations(range(V), 2):
        for t in range(T):
            d = float(np.linalg.norm(P[t, i] - P[t, j]))
            closest[i], closest[j] = min(closest[i], d), min(closest[j], d)
            if d <= reach:
                clear = min(clear, d - radii[i] - radii[j])
            if d < radii[i] + radii[j]:
                steps += 1
                touched.add((i, j))
    return len(touched), steps, clear, closest


@settings(max_examples=40, deadline=None)
@given(
    T=st.integers(1, 40),
    V=st.integers(2, 12),
    d=st.sampled_from([2, 3]),
    spread=st.floats(0.2, 5.0),
    seed=st.integers(0, 2**31 - 1),
    twins=st.booleans(),
)
def test_all_pairs_equals_the_kd_tree_and_brute_force(
    T: int, V: int, d: int, spread: float, seed: int, twins: bool
) -> None:
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(T, V, d)) * spread
    if twins:  # two vehicles on top of each other: a zero distance
        P[:, 1] = P[:, 0]
    radii = rng.uniform(0.05, 0.5, V)
    small = collisions.pair_contacts(P, radii)
    dmin = pairs.min_pair_distance(P)
    with pytest.MonkeyPatch.context() as mp:
        _kd_tree_path(mp)
        tree = collisions.pair_contacts(P, radii)
        assert pairs.min_pair_distance(P) == dmin  # bit for bit
    assert small[:3] == tree[:3]
    np.testing.assert_array_equal(small[3], tree[3])
    count, steps, clear, closest = _brute(P, radii)
    assert small[:2] == (count, steps)
    if np.isfinite(clear):
        assert small[2] == pytest.approx(clear, abs=1e-12)
    np.testing.assert_allclose(small[3], closest, rtol=1e-12)
    assert dmin == pytest.approx(closest.min(), rel=1e-12)


def test_blocks_cover_every_log_step_once(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(pairs, "BLOCK_ELEMENTS", 7)  # blocks of one or two steps
    P = np.random.default_rng(1).normal(size=(23, 4, 2))
    i, j = pairs.pair_indices(4)
    starts = [(t0, D.shape[0]) for t0, D in pairs.pair_distance_blocks(P, i, j)]
    assert sum(n for _, n in starts) == 23
    assert [t0 for t0, _ in starts] == list(itertools.accumulate([0] + [n for _, n in starts[:-1]]))
    D = np.concatenate([D for _, D in pairs.pair_distance_blocks(P, i, j)])
    np.testing.assert_allclose(D, np.linalg.norm(P[:, i] - P[:, j], axis=2), rtol=1e-15)
