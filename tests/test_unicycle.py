"""The unicycle, its dynamic-compensator linearization, paths and leader-frame references.

Truths: closed-form arcs, central differences, the compensated model integrated by RK4,
finite differences of an accurately integrated leader.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tests.conftest import requires_casadi

from flotilla.formation.leader_frame import LeaderFrameFormation, OffsetPhases, follower_reference
from flotilla.formation.paths import (
    Circle,
    Ellipse,
    FigureEight,
    Line,
    WaypointSpline,
    feedforward,
    feedforward_array,
)
from flotilla.models.discretize import rk4_step
from flotilla.models.feedback_linearization import (
    CompensatedUnicycle,
    DynamicCompensator,
    decoupling_matrix,
)
from flotilla.models.unicycle import Unicycle, wrap_angle
from flotilla.sim.plant import Plant

# -- the model ------------------------------------------------------------------------------


def test_unicycle_constant_inputs_follow_the_closed_form_arc() -> None:
    m = Unicycle()
    x0 = np.array([[0.3, -0.2, 0.4]])
    v, w, T = 0.7, 0.9, 2.0
    plant = Plant(m, x0, 0.01)
    for _ in range(200):
        plant.advance(np.array([[v, w]]))
    th = 0.4 + w * T
    exact = [
        0.3 + v / w * (math.sin(th) - math.sin(0.4)),
        -0.2 - v / w * (math.cos(th) - math.cos(0.4)),
        th,
    ]
    np.testing.assert_allclose(plant.x[0], exact, atol=1e-10)


def test_unicycle_jacobians_and_casadi_expression(rng: np.random.Generator) -> None:
    m = Unicycle()
    for _ in range(5):
        x, u = rng.normal(size=3), rng.normal(size=2)
        A, B = m.linearize(x, u)
        h = 1e-6
        for i in range(3):
            e = np.zeros(3)
            e[i] = h
            np.testing.assert_allclose(
                A[:, i], (m.f(x + e, u) - m.f(x - e, u)) / (2 * h), atol=1e-8
            )
        for i in range(2):
            e = np.zeros(2)
            e[i] = h
            np.testing.assert_allclose(
                B[:, i], (m.f(x, u + e) - m.f(x, u - e)) / (2 * h), atol=1e-8
            )


@requires_casadi
def test_unicycle_casadi_matches_numpy(rng: np.random.Generator) -> None:
    import casadi as ca

    m = Unicycle()
    xs, us = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    fn = ca.Function("f", [xs, us], [m.f_casadi(xs, us)])
    for _ in range(5):
        x, u = rng.normal(size=3), rng.normal(size=2)
        np.testing.assert_allclose(np.asarray(fn(x, u)).ravel(), m.f(x, u), atol=1e-14)


def test_saturate_and_wrap() -> None:
    m = Unicycle(1.0, 2.0)
    assert m.saturate(3.0, -5.0) == (1.0, -2.0)
    assert m.saturate(0.5, 0.1) == (0.5, 0.1)
    assert float(wrap_angle(3 * math.pi)) == pytest.approx(-math.pi)
    with pytest.raises(ValueError):
        Unicycle(0.0)


# -- feedback linearization -----------------------------------------------------------------


@pytest.mark.parametrize("theta, xi", [(0.3, 0.8), (-2.0, -0.6), (1.4, 0.05), (3.0, 2.0)])
def test_linearizing_input_produces_the_commanded_output_acceleration(
    theta: float, xi: float
) -> None:
    """(a, ω) = M⁻¹ u integrated on the compensated unicycle gives z̈ = u (central 2nd difference)."""
    comp = DynamicCompensator(xi_min=0.01)
    model = CompensatedUnicycle()
    x0 = np.array([0.2, -0.1, theta, xi])
    for u in ([0.3, -0.2], [-1.0, 0.5], [0.0, 0.7]):
        a, w, guarded = comp.inputs(theta, xi, *u)
        assert not guarded
        uc = np.array([a, w])
        h = 1e-4
        fwd = rk4_step(model.f, x0, uc, h, 4)
        bwd = rk4_step(model.f, x0, uc, -h, 4)
        zdd = (fwd[:2] - 2 * x0[:2] + bwd[:2]) / h**2
        np.testing.assert_allclose(zdd, u, atol=1e-5)
        # and M(θ, ξ) (a, ω) = u exactly
        np.testing.assert_allclose(decoupling_matrix(theta, xi) @ uc, u, atol=1e-14)


FLOATS = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
TINY = st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 1e-300, -1e-300, 0.049999999, -0.05, 0.05])


@settings(max_examples=300, deadline=None)
@given(
    theta=st.floats(-50, 50),
    xi=st.one_of(TINY, FLOATS),
    ux=FLOATS,
    uy=FLOATS,
    direction=st.sampled_from([1.0, -1.0]),
)
def test_singularity_guard_never_divides_by_zero(
    theta: float, xi: float, ux: float, uy: float, direction: float
) -> None:
    comp = DynamicCompensator(xi_min=0.05)
    a, w, guarded = comp.inputs(theta, xi, ux, uy, direction)
    assert math.isfinite(a) and math.isfinite(w)
    c, s = math.cos(theta), math.sin(theta)
    assert a == pytest.approx(c * ux + s * uy, rel=1e-12, abs=1e-9)  # the speed channel is exact
    if abs(xi) < 0.05:
        assert guarded
        assert abs(w) <= math.hypot(ux, uy) / 0.05 * (1 + 1e-12) + 1e-12
    else:
        assert not guarded
        np.testing.assert_allclose(
            decoupling_matrix(theta, xi) @ [a, w],
            [ux, uy],
            rtol=1e-9,
            atol=1e-6 * (1 + abs(ux) + abs(uy)),
        )


def test_guard_turns_a_robot_at_rest_towards_the_command() -> None:
    comp = DynamicCompensator(xi_min=0.05)
    # facing +x, asked to accelerate along +y: no speed change, turn left
    a, w, guarded = comp.inputs(0.0, 0.0, 0.0, 1.0)
    assert guarded and a == 0.0 and w == pytest.approx(20.0)
    # reverse driving direction at ξ = 0 flips the turn
    assert comp.inputs(0.0, 0.0, 0.0, 1.0, direction=-1.0)[1] == pytest.approx(-20.0)
    # ahead: speed up, no turn
    assert comp.inputs(0.0, 0.0, 1.0, 0.0)[:2] == (1.0, 0.0)


def test_hold_is_the_mean_of_the_ramp_with_anti_windup() -> None:
    comp = DynamicCompensator(xi_min=0.05, v_max=1.0)
    assert comp.hold(0.5, 2.0, 0.1) == pytest.approx((0.6, 0.7))
    assert comp.hold(0.95, 2.0, 0.1) == pytest.approx((1.0, 1.0))  # clipped
    assert comp.hold(0.05, -2.0, 0.1, direction=1.0) == pytest.approx((0.0, 0.0))  # locked forward
    assert comp.hold(0.05, -2.0, 0.1) == pytest.approx((-0.05, -0.15))  # free: backs up
    with pytest.raises(ValueError):
        DynamicCompensator(xi_min=0.0)


# -- paths ------------------------------------------------------------------------------------

PATHS = [
    FigureEight((1.1, 0.9), (0.7, 0.7), 30.0),
    FigureEight((0.0, 0.0), (2.0, 1.0), 12.0, 0.4),
    Circle((0.0, 0.0), 1.0, 0.25),
    Ellipse((1.0, -2.0), (6.0, 4.0), -0.07, 1.0),
    Line((1.0, 0.0), (0.4875, 0.1)),
    WaypointSpline((0.0, 2.0, 5.0, 7.0, 10.0), ((0, 0), (1, 1), (2, 0.5), (3, -1), (4, 0))),
    WaypointSpline((0.0, 3.0, 6.0), ((0, 0), (1, 2), (2, 0)), boundary="natural"),
]


@pytest.mark.parametrize("path", PATHS, ids=lambda p: type(p).__name__)
def test_path_derivatives_are_exact(path) -> None:
    ts = np.linspace(0.1, 9.7, 23)
    ev = path.evaluate(ts)
    h = 1e-5
    fd1 = (path.evaluate(ts + h)[:, 0] - path.evaluate(ts - h)[:, 0]) / (2 * h)
    fd2 = (path.evaluate(ts + h)[:, 1] - path.evaluate(ts - h)[:, 1]) / (2 * h)
    np.testing.assert_allclose(ev[:, 1], fd1, atol=1e-7)
    np.testing.assert_allclose(ev[:, 2], fd2, atol=1e-6)
    for k, t in enumerate(ts):  # the scalar hot path agrees with the vectorized one
        np.testing.assert_allclose(path.at(float(t)), ev[k].T.ravel(order="F"), atol=1e-12)


def test_spline_interpolates_and_is_periodic_when_asked() -> None:
    t = (0.0, 2.0, 5.0, 7.0)
    P = ((0, 0), (1, 1), (2, 0.5), (0, 0))
    s = WaypointSpline(t, P, boundary="periodic")
    np.testing.assert_allclose(s.evaluate(np.array(t))[:, 0], P, atol=1e-12)
    a, b = s.evaluate(np.array([0.0, 7.0]))
    np.testing.assert_allclose(a, b, atol=1e-10)
    with pytest.raises(ValueError):
        WaypointSpline((0.0, 0.0), ((0, 0), (1, 1)))


def test_feedforward_of_a_circle_and_reverse_driving() -> None:
    c = Circle((0.0, 0.0), 2.0, 0.25, 0.3)
    _, _, dx, dy, ddx, ddy = c.at(1.7)
    th, v, w = feedforward(dx, dy, ddx, ddy)
    assert v == pytest.approx(0.5) and w == pytest.approx(0.25)
    assert th == pytest.approx(wrap_angle(0.3 + 0.25 * 1.7 + math.pi / 2))
    thr, vr, wr = feedforward(dx, dy, ddx, ddy, reverse=True)
    assert vr == pytest.approx(-0.5) and wr == pytest.approx(0.25)
    assert wrap_angle(thr - th) == pytest.approx(-math.pi)
    assert feedforward(0.0, 0.0, 1.0, 1.0) == (0.0, 0.0, 0.0)  # standing still: no division


def test_feedforward_turn_rate_is_the_heading_rate() -> None:
    p = FigureEight((1.1, 0.9), (0.7, 0.7), 30.0)
    ts = np.linspace(0.0, 30.0, 3001)
    ev = p.evaluate(ts)
    th, v, w = feedforward_array(ev[:, 1], ev[:, 2])
    np.testing.assert_allclose(np.gradient(np.unwrap(th), ts)[1:-1], w[1:-1], atol=2e-4)
    np.testing.assert_allclose(v, np.hypot(ev[:, 1, 0], ev[:, 1, 1]))


# -- leader-frame references -----------------------------------------------------------------


def _leader(t: float) -> tuple[float, float, float, float]:
    """A leader with time-varying speed and turn rate: (v, ω, a, α)."""
    return (
        1.0 + 0.2 * math.sin(t),
        0.3 * math.cos(1.3 * t),
        0.2 * math.cos(t),
        -0.39 * math.sin(1.3 * t),
    )


@pytest.mark.parametrize("leader_frame", [True, False])
def test_follower_reference_derivatives_are_exact(leader_frame: bool) -> None:
    """ṗ_f, p̈_f from the leader's (v, ω, a, α) match finite differences along its motion."""

    def f(x: np.ndarray, t: np.ndarray) -> np.ndarray:
        v, w, _, _ = _leader(float(t[0]))
        return np.array([v * math.cos(x[2]), v * math.sin(x[2]), w, 1.0])

    h, n = 1e-3, 4000
    X = np.empty((n + 1, 4))
    X[0] = (0.5, -0.3, 0.2, 0.0)  # (x, y, θ, t)
    for k in range(n):
        X[k + 1] = rk4_step(lambda x, u: f(x, x[3:]), X[k], np.zeros(0), h, 4)
    off = (-0.35, 0.35)
    P = np.array(
        [follower_reference(x, y, th, 0, 0, 0, 0, *off, leader_frame)[:2] for x, y, th, _ in X]
    )
    for k in (500, 1700, 3333):
        v, w, a, al = _leader(X[k, 3])
        ref = follower_reference(X[k, 0], X[k, 1], X[k, 2], v, w, a, al, *off, leader_frame)
        np.testing.assert_allclose(ref[:2], P[k], atol=1e-14)
        np.testing.assert_allclose(ref[2:4], (P[k + 1] - P[k - 1]) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(ref[4:6], (P[k + 1] - 2 * P[k] + P[k - 1]) / h**2, atol=1e-5)


def test_leader_frame_errors_are_zero_in_formation() -> None:
    path = Circle((0.0, 0.0), 1.0, 0.25)
    f = LeaderFrameFormation(
        ("1", "2"), {"2": "1"}, {"1": path}, {"2": OffsetPhases((0.0,), ((-0.5, 0.0),))}
    )
    x = np.array([[1.0, 0.0, math.pi / 2], [1.0, -0.5, math.pi / 2]])
    np.testing.assert_allclose(f.errors(0.0, x, Unicycle()), 0.0, atol=1e-15)
    x[1, 0] += 0.1
    assert f.errors(0.0, x, Unicycle())[1, 0] == pytest.approx(0.1)
