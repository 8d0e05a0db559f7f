"""The local MIQP of the Fukushima family against independent truths.

- the MIQP optimum (DAQP's branch and bound) equals the best of the convex QPs over every
  choice of enforced half-plane per step and pair, built here without binaries or big-M;
- DAQP agrees with SCIP and with the enumeration backend (≤ 1e-6 in cost);
- every MIQP backend honours binary rows, reports infeasibility as a status, and refuses
  what it cannot do.
"""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
import pytest

from flotilla import scenario
from flotilla.build import build
from flotilla.control.fukushima.miqp import LocalMIQP
from flotilla.control.fukushima.settings import FukushimaSettings
from flotilla.errors import SolverError
from flotilla.families.fukushima import fukushima_parts
from flotilla.solvers import QP, SolveStatus, make_solver

pytest.importorskip("pyscipopt")

TOL = 1e-6


@cache
def recorded(name: str, duration: float = 3.0) -> tuple[FukushimaSettings, list]:
    """Local problems of a built-in run: (settings, [(e0, z_ref, others), ...])."""
    sc = scenario.load(name, [f"duration={duration}"])
    run = build(sc, fukushima_parts(sc, record=True))
    run.simulator.run()
    inst = [p for c in run.simulator.controllers for p in c.recorded]  # type: ignore[attr-defined]
    return run.simulator.controllers[0].settings, inst  # type: ignore[attr-defined]


def best_over_disjuncts(s: FukushimaSettings, e0, z_ref, others) -> float:
    """min ∫ wᵀRw over every choice of one half-plane per step and pair (plain QPs)."""
    P = LocalMIQP(FukushimaSettings(**{**s.__dict__, "collision": False}), 0)
    N = s.horizon
    E = P.E[:, :, : P.nw]  # e(k) − a^k e0 = E[k−1] w
    free = P.phi[:, None] * e0[None, :]
    H = P.qp.H[: P.nw, : P.nw]
    base_rows, base_lo, base_up = [], [], []
    for k in range(N):
        for c in range(2):
            base_rows.append(E[k, c])
            base_lo.append(-s.eta - free[k, c])
            base_up.append(s.eta - free[k, c])
    for c in range(2):
        base_rows.append(E[N - 1, c])
        base_lo.append(-s.eta_terminal - free[N - 1, c])
        base_up.append(s.eta_terminal - free[N - 1, c])
    known = [(j, z) for j, z in enumerate(others) if z is not None]
    best = np.inf
    for choice in itertools.product(range(4), repeat=N * len(known)):
        rows, lo, up = list(base_rows), list(base_lo), list(base_up)
        for g, m in enumerate(choice):
            k, (_, zj) = divmod(g, len(known))[0], known[g % len(known)]
            c, sgn = (0, 1.0) if m == 0 else (0, -1.0) if m == 1 else (1, 1.0) if m == 2 else (1, -1.0)
            # sgn (z_ref + free + E w − ẑ)_c ≥ ψ
            rows.append(sgn * E[k, c])
            lo.append(s.psi - sgn * (z_ref[k, c] + free[k, c] - zj[k, c]))
            up.append(np.inf)
        wm = np.inf if s.w_max is None else s.w_max
        qp = QP(H, np.zeros(P.nw), np.full(P.nw, -wm), np.full(P.nw, wm), np.array(rows),
                np.array(lo), np.array(up))  # fmt: skip
        sv = make_solver("daqp", primal_tol=1e-9)
        sv.setup(qp)
        sol = sv.solve()
        if sol.status.ok:
            best = min(best, sol.cost)
    return float(best)


@pytest.mark.parametrize("encoding", ["paper", "log"])
def test_miqp_optimum_is_the_best_enumerated_qp(encoding: str) -> None:
    s0, inst = recorded("fukushima2005-swap")
    s = FukushimaSettings(**{**s0.__dict__, "encoding": encoding})
    P = LocalMIQP(s, 1)
    active = 0
    for e0, zr, others in inst[:40]:
        sol = P.solve(e0, zr, others)
        ref = best_over_disjuncts(s, e0, zr, others)
        if np.isfinite(ref):
            assert sol.status is SolveStatus.OPTIMAL
            assert sol.cost == pytest.approx(ref, abs=TOL)
            active += sol.cost > 1e-9
        else:
            assert sol.status is SolveStatus.INFEASIBLE
    assert active >= 3  # the comparison covered solves where the constraints act


def test_miqp_on_random_near_swap_instances_matches_disjunct_enumeration(
    rng: np.random.Generator,
) -> None:
    s = FukushimaSettings(0.1, horizon=2, terminal_bound=0.25, w_max=1.5)
    P = LocalMIQP(s, 1)
    checked = 0
    for _ in range(30):
        e0 = rng.uniform(-0.45, 0.45, 2)
        zr = np.tile([0.0, 0.5], (2, 1))
        zj = zr[0] + e0 + rng.uniform(-0.7, 0.7, 2) + np.cumsum(rng.normal(0, 0.05, (2, 2)), 0)
        ref = best_over_disjuncts(s, e0, zr, [zj])
        sol = P.solve(e0, zr, [zj])
        assert sol.status.ok == np.isfinite(ref)
        if np.isfinite(ref):
            assert sol.cost == pytest.approx(ref, abs=TOL)
            checked += 1
    assert checked >= 10


@pytest.mark.parametrize("name, J, count", [("fukushima2005-swap", 1, 30), ("fukushima2005-four", 3, 12)])
def test_daqp_agrees_with_scip(name: str, J: int, count: int) -> None:
    s, inst = recorded(name)
    daqp = LocalMIQP(s, J)
    scip = LocalMIQP(FukushimaSettings(**{**s.__dict__, "solver": "scip"}), J)
    for e0, zr, others in inst[:count]:
        a = daqp.solve(e0, zr, others)
        b = scip.solve(e0, zr, others)
        assert a.status is b.status
        if a.status.ok:
            assert a.cost == pytest.approx(b.cost, abs=TOL)


def test_enumeration_backend_agrees_with_daqp() -> None:
    s, inst = recorded("fukushima2005-swap")
    s = FukushimaSettings(**{**s.__dict__, "encoding": "log"})
    daqp = LocalMIQP(s, 1)
    enum = LocalMIQP(FukushimaSettings(**{**s.__dict__, "solver": "enumerate"}), 1)
    for e0, zr, others in inst[:40]:
        a, b = daqp.solve(e0, zr, others), enum.solve(e0, zr, others)
        assert a.status is b.status
        if a.status.ok:
            assert a.cost == pytest.approx(b.cost, abs=TOL)
            assert b.iterations == 2**6  # every assignment of the six binaries was solved


def test_structure_is_built_once_and_only_bounds_change() -> None:
    s, inst = recorded("fukushima2005-swap")
    P = LocalMIQP(s, 1)
    A0, H0 = P.qp.A.copy(), P.qp.H.copy()
    for e0, zr, others in inst[:10]:
        P.solve(e0, zr, others)
    assert P.qp.A is not None
    np.testing.assert_array_equal(P.qp.A, A0)
    np.testing.assert_array_equal(P.qp.H, H0)


# -- conformance of the MIQP backends on binary rows ---------------------------------------------
MIQP_BACKENDS = ["daqp", "scip", "enumerate"]


def _knapsack() -> QP:
    """min ½‖x − c‖², x ∈ {0, 1}³ (binary rows), x₀ + x₁ + x₂ ≤ 2: optimum x = (1, 1, 0)."""
    c = np.array([0.9, 0.8, 0.7])
    A = np.vstack([np.eye(3), np.ones((1, 3))])
    lower = np.array([0.0, 0.0, 0.0, -np.inf])
    upper = np.array([1.0, 1.0, 1.0, 2.0])
    return QP(np.eye(3), -c, np.full(3, -np.inf), np.full(3, np.inf), A, lower, upper,
              binary=np.array([True, True, True, False]))  # fmt: skip


@pytest.mark.parametrize("backend", MIQP_BACKENDS)
def test_backends_honour_binary_rows(backend: str) -> None:
    s = make_solver(backend)
    s.setup(_knapsack())
    sol = s.solve()
    assert sol.status is SolveStatus.OPTIMAL
    np.testing.assert_allclose(sol.x, [1.0, 1.0, 0.0], atol=1e-6)
    assert sol.cost == pytest.approx(0.5 * (0.01 + 0.04 + 0.49) - 0.5 * (0.81 + 0.64 + 0.49), abs=1e-7)


@pytest.mark.parametrize("backend", MIQP_BACKENDS)
def test_backends_report_an_infeasible_miqp(backend: str) -> None:
    qp = _knapsack()
    assert qp.lower is not None
    qp.lower[3] = 2.5  # three binaries can sum to 3 but not lie in [2.5, 2]
    qp.upper = qp.upper.copy() if qp.upper is not None else None
    s = make_solver(backend)
    s.setup(qp)
    assert s.solve().status is SolveStatus.INFEASIBLE


@pytest.mark.parametrize("backend", MIQP_BACKENDS)
def test_backends_update_bounds_in_place(backend: str) -> None:
    qp = _knapsack()
    s = make_solver(backend)
    s.setup(qp)
    s.solve()
    assert qp.upper is not None
    up = qp.upper.copy()
    up[3] = 1.0
    s.update(upper=up)
    np.testing.assert_allclose(s.solve().x, [1.0, 0.0, 0.0], atol=1e-6)


def test_qp_backends_refuse_binary_rows_and_enumeration_refuses_large_problems() -> None:
    with pytest.raises(SolverError, match="binary"):
        make_solver("osqp").setup(_knapsack())
    big = QP(np.eye(20), np.zeros(20), np.full(20, -np.inf), np.full(20, np.inf), np.eye(20),
             np.zeros(20), np.ones(20), binary=np.ones(20, bool))  # fmt: skip
    with pytest.raises(SolverError, match="max_assignments"):
        make_solver("enumerate").setup(big)
