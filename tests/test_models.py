"""Models and discretization against closed forms and independent quadrature."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad_vec, solve_ivp

from flotilla.models import (
    DoubleIntegrator,
    RelativePairModel,
    SingleIntegrator,
    rk4_step,
    zoh,
    zoh_cost,
)


@pytest.mark.parametrize("dt", [0.01, 0.2, 1.5])
@pytest.mark.parametrize("d", [1, 2, 3])
def test_double_integrator_zoh_matches_closed_form(dt: float, d: int) -> None:
    m = DoubleIntegrator(d)
    Ad, Bd = m.discretize(dt)
    I = np.eye(d)
    np.testing.assert_allclose(Ad, np.block([[I, dt * I], [0 * I, I]]), atol=1e-13)
    np.testing.assert_allclose(Bd, np.vstack([0.5 * dt**2 * I, dt * I]), atol=1e-13)


def test_single_integrator_zoh_matches_closed_form() -> None:
    Ad, Bd = SingleIntegrator(2).discretize(0.3)
    np.testing.assert_allclose(Ad, np.eye(2))
    np.testing.assert_allclose(Bd, 0.3 * np.eye(2), atol=1e-14)


def test_zoh_general_system_matches_ode_solution(rng: np.random.Generator) -> None:
    A = rng.normal(size=(3, 3))
    B = rng.normal(size=(3, 2))
    x0, u = rng.normal(size=3), rng.normal(size=2)
    Ad, Bd = zoh(A, B, 0.4)
    sol = solve_ivp(lambda t, x: A @ x + B @ u, (0, 0.4), x0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Ad @ x0 + Bd @ u, sol.y[:, -1], rtol=1e-9, atol=1e-10)


def test_zoh_cost_matches_quadrature(rng: np.random.Generator) -> None:
    A = rng.normal(size=(3, 3))
    B = rng.normal(size=(3, 2))
    Q = np.diag([1.0, 2.0, 0.5])
    R = np.diag([0.3, 1.0])
    dt = 0.7
    x0, u = rng.normal(size=3), rng.normal(size=2)
    Ad, Bd, Qd, Md, Rd = zoh_cost(A, B, Q, R, dt)

    def x(s: float) -> np.ndarray:
        a, b = zoh(A, B, s) if s > 0 else (np.eye(3), np.zeros((3, 2)))
        return a @ x0 + b @ u

    integral, _ = quad_vec(
        lambda s: x(s) @ Q @ x(s) + u @ R @ u, 0.0, dt, epsabs=1e-12, epsrel=1e-12
    )
    assert x0 @ Qd @ x0 + 2 * x0 @ Md @ u + u @ Rd @ u == pytest.approx(float(integral), rel=1e-9)
    np.testing.assert_allclose(Ad @ x0 + Bd @ u, x(dt), rtol=1e-12)


def test_relative_pair_model_is_the_difference_of_two_vehicles(rng: np.random.Generator) -> None:
    base = DoubleIntegrator(2)
    pair = RelativePairModel(base)
    xi, xj = rng.normal(size=4), rng.normal(size=4)
    ui, uj = rng.normal(size=2), rng.normal(size=2)
    np.testing.assert_allclose(
        pair.f(xi - xj, np.concatenate([ui, uj])), base.f(xi, ui) - base.f(xj, uj)
    )


def test_rk4_is_fourth_order() -> None:
    # x' = -x: error of RK4 over [0, 1] falls by ~2^4 when the step halves
    f = lambda x, u: -x  # noqa: E731
    errs = [
        abs(rk4_step(f, np.array([1.0]), np.zeros(1), 1.0, n)[0] - np.exp(-1.0)) for n in (16, 32)
    ]
    assert errs[0] / errs[1] == pytest.approx(16.0, rel=0.05)


def test_numeric_linearization_matches_exact() -> None:
    m = DoubleIntegrator(2)
    A, B = m.linearize(np.zeros(4), np.zeros(2))
    A2, B2 = super(type(m), m).linearize(
        np.ones(4), np.ones(2)
    )  # the generic finite-difference path
    np.testing.assert_allclose(A, A2, atol=1e-8)
    np.testing.assert_allclose(B, B2, atol=1e-8)


def test_bad_dimension_is_rejected() -> None:
    with pytest.raises(ValueError, match="dimension"):
        DoubleIntegrator(4)
