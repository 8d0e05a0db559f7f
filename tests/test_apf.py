"""Artificial potential fields (Kamel & Zhang, CCECE 2015): force law, sensing, filter.

Truths: the force law's defining properties, the world's own distance functions, the
closed-form step response of the impedance ``I ÿ + B ẏ + K y = f``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flotilla.control.wheeled.apf import (
    APFSettings,
    ImpedanceFilter,
    ObstacleField,
    PotentialFieldCorrection,
    repulsive_force,
    side_forces,
)
from flotilla.world import Box, Circle

S = APFSettings()  # the slides' authors': d_max 2.5, d_min 1.2, F_max 2.5, s 3


def test_force_is_zero_beyond_d_max_and_F_max_at_d_min() -> None:
    assert repulsive_force(S.d_min, S) == pytest.approx(S.F_max)
    for d in (S.d_max, S.d_max + 1e-9, 3.0, 100.0):
        assert repulsive_force(d, S) == 0.0
    assert repulsive_force(S.d_max - 1e-6, S) == pytest.approx(0.0, abs=1e-15)  # continuous
    assert repulsive_force(0.5, S) > S.F_max  # closer than d_min it keeps growing
    assert repulsive_force(-0.3, S) == repulsive_force(0.0, S)  # inside counts as touching


@settings(max_examples=200, deadline=None)
@given(
    d1=st.floats(-1.0, 5.0),
    d2=st.floats(-1.0, 5.0),
    s=st.integers(1, 6),
    dmin=st.floats(0.0, 2.0),
    span=st.floats(0.1, 3.0),
)
def test_force_is_monotone_non_increasing(
    d1: float, d2: float, s: int, dmin: float, span: float
) -> None:
    cfg = APFSettings(d_max=dmin + span, d_min=dmin, F_max=2.5, s=s)
    lo, hi = min(d1, d2), max(d1, d2)
    assert repulsive_force(lo, cfg) >= repulsive_force(hi, cfg) >= 0.0
    assert repulsive_force(cfg.d_min, cfg) == pytest.approx(2.5)


def test_vectorized_force() -> None:
    d = np.array([0.0, 1.2, 2.0, 2.5, 4.0])
    np.testing.assert_allclose(repulsive_force(d, S), [repulsive_force(float(x), S) for x in d])


def test_obstacle_distances_agree_with_the_world(rng: np.random.Generator) -> None:
    obs = [Box(np.array([5.5, 3.5]), np.array([1.0, 1.0])), Circle(np.array([0.0, 1.0]), 0.7),
           Box(np.array([-2.0, -1.0]), np.array([2.0, 0.6]))]  # fmt: skip
    field = ObstacleField(obs)
    order = [1, 0, 2]  # circles first, then boxes
    for p in rng.uniform(-4, 7, size=(200, 2)):
        d, tow = field.distances(p)
        expected = np.array([float(obs[k].distance(p)) for k in order])
        np.testing.assert_allclose(d, expected, atol=1e-12)
        np.testing.assert_allclose(np.array(field.scan(*p)), np.column_stack([d, tow]), atol=1e-12)
        for j, k in enumerate(order):
            if expected[j] > 0:  # outside: the vector points to the closest boundary point
                np.testing.assert_allclose(p + tow[j], obs[k].closest_point(p), atol=1e-12)
                assert np.linalg.norm(tow[j]) == pytest.approx(expected[j])


def test_side_forces_right_left_ahead_and_out_of_range() -> None:
    right = ObstacleField([Box(np.array([1.0, -1.0]), np.array([1.0, 1.0]))])
    sf = side_forces(0.0, 0.0, 0.0, right, S)
    assert sf.F_R > 0 and sf.F_L == 0 and sf.f_omega > 0  # obstacle on the right: turn left
    assert sf.f_v < 0  # it is ahead-right: slow down
    left = side_forces(0.0, 0.0, math.pi, right, S)  # turned round, the same box is on the left
    assert left.F_L > 0 and left.F_R == 0 and left.f_omega < 0
    behind = side_forces(3.0, -1.0, 0.0, right, S)
    assert behind.f_v > 0  # an obstacle behind pushes on
    far = side_forces(0.0, 5.0, 0.0, right, S)
    assert far.F_R == far.F_L == 0.0 and far.f_v == 0.0
    ahead = side_forces(0.0, 0.0, 0.0, ObstacleField([Circle(np.array([2.0, 0.0]), 0.5)]), S)
    assert ahead.F_R > 0 and ahead.beta_R == 0.0  # dead ahead counts as the right: turn left


def test_every_obstacle_counts_and_order_does_not_matter(rng: np.random.Generator) -> None:
    obs = [Box(np.array(c), np.array([1.0, 1.0])) for c in ((5.5, 5.5), (5.5, 3.5), (3.5, -6.5))]
    obs.append(Circle(np.array([6.5, 4.5]), 0.3))
    for p in ((4.6, 4.5), (5.0, 4.3), (4.0, 4.0)):
        base = side_forces(*p, 0.2, ObstacleField(obs), S)
        for _ in range(5):
            perm = [obs[k] for k in rng.permutation(len(obs))]
            other = side_forces(*p, 0.2, ObstacleField(perm), S)
            assert (other.F_R, other.F_L) == pytest.approx((base.F_R, base.F_L))
    # in the 1 m gap between two stacked squares: the nearer side pushes harder
    sf = side_forces(5.5, 4.3, 0.0, ObstacleField(obs[:2]), S)
    assert sf.d_R == pytest.approx(0.3) and sf.d_L == pytest.approx(0.7)
    assert sf.F_R > sf.F_L > S.F_max


def test_impedance_filter_matches_the_closed_form_step_response() -> None:
    I, B, K = S.inertia, S.damping, S.stiffness
    filt = ImpedanceFilter(APFSettings(gain_v=1.0, gain_omega=2.0), 0.05)
    r1, r2 = np.roots([I, B, K])  # two real roots for the slides' values
    f = 1.7
    for k in range(1, 200):
        dv, dw = filt.step(f, -f)
        t = 0.05 * k
        # y(t) = f/K (1 + (r2 e^{r1 t} − r1 e^{r2 t}) / (r1 − r2))
        y = f / K * (1 + (r2 * math.exp(r1 * t) - r1 * math.exp(r2 * t)) / (r1 - r2))
        assert dv == pytest.approx(y, abs=1e-12)
        assert dw == pytest.approx(-2.0 * y, abs=1e-12)
    assert dv == pytest.approx(f / K, rel=1e-4)  # the DC gain 1/K (slow pole ≈ −1 /s)


def test_backing_up_senses_along_the_direction_of_motion() -> None:
    field = [Box(np.array([-1.5, 0.0]), np.array([1.0, 1.0]))]  # behind a robot facing +x
    fwd = PotentialFieldCorrection(field, S, 0.05)
    rev = PotentialFieldCorrection(field, S, 0.05)
    for _ in range(40):
        dv_f, _ = fwd.step(0.0, 0.0, 0.0, direction=1.0)
        dv_r, _ = rev.step(0.0, 0.0, 0.0, direction=-1.0)
    assert dv_f > 0  # driving away from it: pushed on
    assert dv_r > 0  # backing into it: v (< 0) is braked towards 0
