"""State limits (flotilla.control.mpc.state_limits): the polytope, the rows, and an independent cone solve."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flotilla.control.mpc.state_limits import (
    StateLimits,
    own_limit_rows,
    own_state_maps,
    speed_polytope,
)
from flotilla.models.integrators import DoubleIntegrator, SingleIntegrator
from flotilla.solvers.base import QP, SOC, make_solver


@pytest.mark.parametrize("d", [1, 2, 3])
def test_the_polytope_is_inscribed_and_within_one_percent(d: int) -> None:
    A, c = speed_polytope(d, 0.01)
    assert np.allclose(np.linalg.norm(A, axis=1), 1.0)
    assert c >= 0.99
    # within: every direction reaches at least c (the inradius); inscribed: the farthest point of
    # the polytope in random directions (an LP) is never beyond the unit sphere
    rng = np.random.default_rng(0)
    for u in rng.normal(size=(40, d)):
        u /= np.linalg.norm(u)
        # largest t with t u in the polytope: min over faces with a·u > 0 of c / a·u
        au = A @ u
        t = float(np.min(c / au[au > 1e-12]))
        assert c - 1e-12 <= t <= 1.0 + 1e-12


def test_the_polygon_in_2d_has_the_fewest_sides() -> None:
    A, _ = speed_polytope(2, 0.01)
    M = A.shape[0]
    assert np.cos(np.pi / M) >= 0.99 > np.cos(np.pi / (M - 1))


def test_own_state_maps_match_a_simulation() -> None:
    base = DoubleIntegrator(2)
    dt, N = 0.2, 6
    XU, Xx = own_state_maps(base, dt, N)
    rng = np.random.default_rng(1)
    x0, U = rng.normal(size=4), rng.normal(size=N * 2)
    Ad, Bd = base.discretize(dt)
    x = x0.copy()
    for k in range(N):
        x = Ad @ x + Bd @ U[2 * k : 2 * k + 2]
        assert np.allclose(XU[k] @ U + Xx[k] @ x0, x)


def _speeds(base: DoubleIntegrator, dt: float, N: int, U: np.ndarray, x0: np.ndarray) -> np.ndarray:
    XU, Xx = own_state_maps(base, dt, N)
    v = np.einsum("knu,u->kn", XU, U) + Xx @ x0
    return np.linalg.norm(v[:, list(base.velocity_indices)], axis=1)


def test_polygon_rows_vs_clarabel_cone_within_the_polygons_bound() -> None:
    """Minimum-effort QP to a far goal: DAQP with the polygon, Clarabel with the exact cones."""
    base = DoubleIntegrator(2)
    dt, N, vmax = 0.2, 10, 1.0
    lim = StateLimits(v_max=vmax, u_max=2.0)
    rows = own_limit_rows(lim, base, dt, N)
    XU, Xx = own_state_maps(base, dt, N)
    x0 = np.array([0.0, 0.0, 0.3, -0.2])
    goal = np.array([10.0, 4.0])
    # track the goal's position at every step: min Σ ‖p_k − goal‖² + 0.01 ‖U‖²
    P = XU[:, :2, :].reshape(-1, 2 * N)
    r = np.tile(goal, N) - (Xx[:, :2, :] @ x0).reshape(-1)
    H = 2 * (P.T @ P + 0.01 * np.eye(2 * N))
    f = -2 * P.T @ r
    lb, ub = np.full(2 * N, -2.0), np.full(2 * N, 2.0)
    daqp = make_solver("daqp", primal_tol=1e-10)
    daqp.setup(QP(H, f, lb, ub, rows.G, np.full(rows.count, -np.inf), rows.upper(x0)))
    s1 = daqp.solve()
    cla = make_solver("clarabel")
    socs = tuple(SOC(F, g, vmax) for F, g in rows.cone_soc(x0))
    cla.setup(QP(H, f, lb, ub, soc=socs))
    s2 = cla.solve()
    assert s1.status.ok and s2.status.ok
    v1 = _speeds(base, dt, N, s1.x, x0)
    v2 = _speeds(base, dt, N, s2.x, x0)
    assert v1.max() <= vmax + 1e-7  # the inscribed polygon never exceeds v_max
    assert v2.max() <= vmax + 1e-6
    assert v2.max() >= vmax - 1e-3  # the bound binds: the vehicle wants to go faster
    # the polygon gives away at most 1 % of the speed: its fastest step is within 1 % of the cone's
    assert v1.max() >= 0.99 * v2.max() - 1e-7
    # and the cone's optimum is no worse than the polygon's (a larger feasible set)
    assert s2.cost <= s1.cost + 1e-5 * max(1.0, abs(s1.cost))


@settings(max_examples=30, deadline=None)
@given(
    vx=st.floats(-3, 3), vy=st.floats(-3, 3), gx=st.floats(-20, 20), gy=st.floats(-20, 20),
)
def test_between_samples_the_speed_stays_bounded(vx: float, vy: float, gx: float, gy: float) -> None:
    """Rows at the samples bound the speed at every time of a held input (fine time grid)."""
    base = DoubleIntegrator(2)
    dt, N, vmax = 0.2, 8, 1.0
    x0 = np.array([0.0, 0.0, vx, vy])
    v0 = np.hypot(vx, vy)
    rows = own_limit_rows(StateLimits(v_max=vmax), base, dt, N)
    XU, Xx = own_state_maps(base, dt, N)
    P = XU[:, :2, :].reshape(-1, 2 * N)
    r = np.tile([gx, gy], N) - (Xx[:, :2, :] @ x0).reshape(-1)
    H = 2 * (P.T @ P + 0.01 * np.eye(2 * N))
    f = -2 * P.T @ r
    solver = make_solver("daqp", primal_tol=1e-10)
    inf = np.full(2 * N, np.inf)
    solver.setup(QP(H, f, -inf, inf, rows.G, np.full(rows.count, -np.inf), rows.upper(x0)))
    sol = solver.solve()
    assert rows.outside(x0) == (v0 > vmax * (1 + 1e-9) + 1e-9)
    if rows.outside(x0):
        return  # the soft case: the families' (below)
    assert sol.status.ok
    v = x0[2:].copy()
    for k in range(N):
        u = sol.x[2 * k : 2 * k + 2]
        for tau in np.linspace(0, dt, 21):
            assert np.linalg.norm(v + tau * u) <= vmax + 1e-6
        v = v + dt * u


def test_single_integrator_speed_is_the_input() -> None:
    base = SingleIntegrator(2)
    rows = own_limit_rows(StateLimits(v_max=0.5), base, 0.1, 4)
    _, c = speed_polytope(2)
    U = np.zeros(8)
    U[:2] = [0.5 * c, 0.0]
    assert rows.violation(U, np.zeros(2)) <= 1e-12
    U[:2] = [0.6, 0.0]
    assert rows.violation(U, np.zeros(2)) > 0.05
    assert not rows.outside(np.array([100.0, 100.0]))  # no box: any position is inside


def test_workspace_rows_shrink_by_the_bend_between_samples() -> None:
    base = DoubleIntegrator(1)
    dt, N = 0.5, 4
    lim = StateLimits(workspace=((0.0, 10.0),), u_max=1.0)
    rows = own_limit_rows(lim, base, dt, N)
    m = lim.box_margin(dt, True)
    assert m == pytest.approx(dt * dt / 8)
    assert np.allclose(rows.box, [[m, 10.0 - m]])
    assert rows.outside(np.array([-0.1, 0.0])) and not rows.outside(np.array([5.0, 0.0]))
    # from rest at 5 m, zero input holds: every row satisfied
    assert rows.violation(np.zeros(N), np.array([5.0, 0.0])) == 0.0
    # drifting at 3 m/s from 9 m: the box is left within the horizon
    assert rows.violation(np.zeros(N), np.array([9.0, 3.0])) > 0


@pytest.mark.parametrize(
    "kw",
    [{"v_max": 0.0}, {"v_max": -1.0}, {"workspace": np.array([[1.0, 1.0]])}, {"workspace": np.array([[2.0, 1.0]])}],
)
def test_bad_limits_are_refused(kw: dict) -> None:
    with pytest.raises(ValueError):
        StateLimits(**kw)
