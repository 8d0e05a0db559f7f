"""Conformance suite: every QP backend on the same problems, checked by KKT and by each other."""

from __future__ import annotations

import numpy as np
import pytest

from flotilla.errors import SolverError
from flotilla.solvers import QP, SOC, SolveStatus, available_solvers, make_solver

BACKENDS = list(available_solvers())


def random_qp(rng: np.random.Generator, n: int = 8, m: int = 4) -> QP:
    M = rng.normal(size=(n, n))
    H = M @ M.T + 0.5 * np.eye(n)
    f = 3 * rng.normal(size=n)
    A = rng.normal(size=(m, n))
    return QP(H, f, -0.3 * np.ones(n), 0.4 * np.ones(n), A, -np.ones(m), 0.5 * np.ones(m))


def kkt_residual(qp: QP, x: np.ndarray, tol: float = 1e-6) -> float:
    """Stationarity residual with multipliers recovered by least squares on the active set."""
    n = qp.n
    rows, signs = [], []
    for i in range(n):
        if x[i] <= qp.lb[i] + tol:
            rows.append(np.eye(n)[i])
            signs.append(-1)
        elif x[i] >= qp.ub[i] - tol:
            rows.append(np.eye(n)[i])
            signs.append(1)
    Ax = qp.A @ x
    for i in range(qp.m):
        if Ax[i] <= qp.lower[i] + tol:
            rows.append(qp.A[i])
            signs.append(-1)
        elif Ax[i] >= qp.upper[i] - tol:
            rows.append(qp.A[i])
            signs.append(1)
    g = qp.H @ x + qp.f
    if not rows:
        return float(np.abs(g).max())
    G = np.array(rows).T * np.array(signs)
    lam, *_ = np.linalg.lstsq(G, -g, rcond=None)
    assert np.all(lam >= -1e-6), "a multiplier has the wrong sign"
    return float(np.abs(g + G @ lam).max())


@pytest.mark.parametrize("backend", BACKENDS)
def test_backend_solves_random_qps_to_kkt(backend: str, rng: np.random.Generator) -> None:
    for _ in range(10):
        qp = random_qp(rng)
        s = make_solver(backend)
        s.setup(qp)
        sol = s.solve()
        assert sol.status is SolveStatus.OPTIMAL
        assert np.all(sol.x >= qp.lb - 1e-7) and np.all(sol.x <= qp.ub + 1e-7)
        assert kkt_residual(qp, sol.x) < 1e-5
        assert sol.cost == pytest.approx(qp.objective(sol.x), abs=1e-8)


def test_backends_agree(rng: np.random.Generator) -> None:
    for _ in range(10):
        qp = random_qp(rng)
        xs = []
        for b in BACKENDS:
            s = make_solver(b)
            s.setup(qp)
            xs.append(s.solve().x)
        for x in xs[1:]:
            np.testing.assert_allclose(x, xs[0], atol=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_update_changes_only_vectors(backend: str, rng: np.random.Generator) -> None:
    qp = random_qp(rng)
    s = make_solver(backend)
    s.setup(qp)
    s.solve()
    f2 = rng.normal(size=qp.n)
    s.update(f=f2, ub=0.2 * np.ones(qp.n))
    got = s.solve().x
    fresh = make_solver("daqp")
    fresh.setup(QP(qp.H, f2, qp.lb, 0.2 * np.ones(qp.n), qp.A, qp.lower, qp.upper))
    np.testing.assert_allclose(got, fresh.solve().x, atol=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_infeasible_problem_reports_status_not_exception(backend: str) -> None:
    qp = QP(
        np.eye(2),
        np.zeros(2),
        np.array([1.0, -np.inf]),
        np.array([np.inf, np.inf]),
        np.array([[1.0, 0.0]]),
        np.array([-np.inf]),
        np.array([0.0]),
    )
    s = make_solver(backend)
    s.setup(qp)
    assert s.solve().status is SolveStatus.INFEASIBLE


def test_soc_constraint_with_clarabel_matches_projection() -> None:
    # min ||x - a||^2  s.t. ||x|| <= 1  ->  x = a / ||a|| for ||a|| > 1
    a = np.array([3.0, -4.0])
    qp = QP(
        2 * np.eye(2),
        -2 * a,
        np.full(2, -np.inf),
        np.full(2, np.inf),
        soc=(SOC(np.eye(2), np.zeros(2), 1.0),),
    )
    s = make_solver("clarabel")
    s.setup(qp)
    sol = s.solve()
    assert sol.status is SolveStatus.OPTIMAL
    np.testing.assert_allclose(sol.x, a / 5.0, atol=1e-7)


def test_backends_without_cones_refuse_them() -> None:
    qp = QP(
        np.eye(2), np.zeros(2), np.zeros(2), np.ones(2), soc=(SOC(np.eye(2), np.zeros(2), 1.0),)
    )
    with pytest.raises(SolverError, match="cones"):
        make_solver("daqp").setup(qp)


def test_unknown_backend_is_a_clear_error() -> None:
    with pytest.raises(SolverError, match="unknown QP solver 'gurobi'"):
        make_solver("gurobi")
