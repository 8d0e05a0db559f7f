"""Feedback linearization + linear MPC: the condensed QP, the controller, the closed loop.

Truths: an explicit rollout of the cost, independent solves (scipy, another backend),
the Riccati equation, the stability theorem on the nominal model, exact closed-loop
tracking of references the held inputs can realize.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from flotilla.control.base import AssumedControl, Inbox, Observation
from flotilla.control.mpc.condensed_sampled import SampledCondensedProblem, move_blocking
from flotilla.control.mpc.terminal import discrete_terminal
from flotilla.control.wheeled.fblin_mpc import (
    FBLinMPCController,
    FBLinMPCSettings,
    UnicycleBroadcast,
    error_model,
)
from flotilla.formation.leader_frame import LeaderFrameFormation, OffsetPhases
from flotilla.formation.paths import Circle, FigureEight, Line, Path
from flotilla.models.unicycle import Unicycle
from flotilla.sim.network import Network
from flotilla.sim.sensors import NoiseSpec, Sensors
from flotilla.sim.simulator import Simulator
from flotilla.solvers.base import SolveStatus

Q = np.diag([10.0, 10.0, 1.0, 1.0])
R = 0.1 * np.eye(2)


def _rollout_cost(Ad, Bd, Q, R, p, c, U, z0, P=None) -> float:
    """The cost by simulating the error model step by step (independent of the condensing)."""
    m = Bd.shape[1]
    z, J = np.asarray(z0, float), 0.0
    for j in range(p):
        u = U[min(j, c - 1) * m : (min(j, c - 1) + 1) * m]
        if j < c:
            J += u @ R @ u
        z = Ad @ z + Bd @ u
        W = P if (P is not None and j == p - 1) else Q
        J += z @ W @ z
    return float(J)


@pytest.mark.parametrize("disc", ["euler", "zoh"])
@pytest.mark.parametrize("p, c", [(5, 5), (8, 3), (4, 1)])
def test_condensed_cost_equals_the_rollout(
    disc: str, p: int, c: int, rng: np.random.Generator
) -> None:
    Ad, Bd = error_model(0.05, disc)
    P = discrete_terminal(Ad, Bd, Q, R, None).P
    for W in (None, P):
        pr = SampledCondensedProblem(Ad, Bd, Q, R, p, c, W)
        for _ in range(3):
            U, z0 = rng.normal(size=2 * c), rng.normal(size=4)
            assert pr.cost(U, z0) == pytest.approx(
                _rollout_cost(Ad, Bd, Q, R, p, c, U, z0, W), rel=1e-12
            )
            Z = pr.states(U, z0)
            z = z0
            for j in range(p):
                z = Ad @ z + Bd @ U[2 * min(j, c - 1) : 2 * min(j, c - 1) + 2]
                np.testing.assert_allclose(Z[j + 1], z, atol=1e-12)


def test_error_model_matrices() -> None:
    T = 0.05
    Ad, Bd = error_model(T, "zoh")
    np.testing.assert_allclose(
        Ad, [[1, 0, T, 0], [0, 1, 0, T], [0, 0, 1, 0], [0, 0, 0, 1]], atol=1e-15
    )
    np.testing.assert_allclose(Bd, [[T * T / 2, 0], [0, T * T / 2], [T, 0], [0, T]], atol=1e-15)
    Ae, Be = error_model(T, "euler")
    np.testing.assert_allclose(Ae, Ad, atol=1e-15)
    np.testing.assert_allclose(Be, [[0, 0], [0, 0], [T, 0], [0, T]], atol=1e-15)
    assert move_blocking(3, 1, 2).sum() == 6


def _leader(path: Path, **kw) -> FBLinMPCController:
    return FBLinMPCController("1", Unicycle(1.0, math.pi), FBLinMPCSettings(0.05, **kw), path=path)


def _quadratic_from_rollout(J, n: int) -> tuple[np.ndarray, np.ndarray, float]:
    """``(H, f, c)`` with ``J(u) = ½ uᵀHu + fᵀu + c``, by polarization of the rolled-out cost."""
    c = J(np.zeros(n))
    E = np.eye(n)
    Ji = np.array([J(E[i]) for i in range(n)])
    H = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            H[i, j] = J(E[i] + E[j]) - Ji[i] - Ji[j] + c
    f = Ji - c - 0.5 * np.diag(H)
    return 0.5 * (H + H.T), f, c


@pytest.mark.parametrize(
    "kw",
    [
        {"u_max": 0.5},
        {"u_max": 0.5, "control_horizon": 2, "prediction_horizon": 7},
        {"u_max": 0.2, "discretization": "zoh", "interior_shortcut": False},
        {"u_max": None},
    ],
)
def test_each_qp_matches_an_independent_solve(kw: dict, rng: np.random.Generator) -> None:
    """The controller's QP (DAQP or the interior shortcut) vs Clarabel on the QP read off the
    rolled-out cost, and vs scipy's bounded quasi-Newton on the rollout itself."""
    from flotilla.solvers import QP, make_solver

    ctrl = _leader(Circle((0, 0), 1.0, 0.25), **kw)
    s = ctrl.s
    umax = np.inf if s.u_max is None else s.u_max
    n = 2 * s.c
    for scale in (0.01, 0.3, 3.0):  # interior and active bounds
        z = scale * rng.normal(size=4)
        U, status, _ = ctrl.solve_error(z)
        assert status is SolveStatus.OPTIMAL

        def J(u: np.ndarray, z: np.ndarray = z) -> float:
            return _rollout_cost(ctrl.Ad, ctrl.Bd, s.Q, s.R, s.prediction_horizon, s.c, u, z)

        H, f, _ = _quadratic_from_rollout(J, n)
        other = make_solver("clarabel")
        other.setup(QP(H, f, np.full(n, -umax), np.full(n, umax)))
        ref = other.solve()
        assert ref.status.ok
        np.testing.assert_allclose(U, ref.x, atol=1e-6)
        assert np.all(np.abs(U) <= umax + 1e-9)
        qn = minimize(J, np.zeros(n), bounds=[(-umax, umax)] * n, method="L-BFGS-B")
        assert J(U) <= J(qn.x) + 1e-10


def test_terminal_set_qp_matches_an_independent_solve(rng: np.random.Generator) -> None:
    """The stability variant's SOCP (Clarabel) vs scipy SLSQP with the quadratic constraint."""
    ctrl = _leader(Circle((0, 0), 1.0, 0.25), u_max=0.5, discretization="zoh", terminal="set",
                   prediction_horizon=20)  # fmt: skip
    ti, s = ctrl.terminal, ctrl.s
    Phi, Gam = ctrl.problem.terminal_map()
    for _ in range(3):
        z = 0.05 * rng.normal(size=4)
        U, status, _ = ctrl.solve_error(z)
        assert status.ok

        def J(u: np.ndarray, z: np.ndarray = z) -> float:
            return _rollout_cost(ctrl.Ad, ctrl.Bd, s.Q, s.R, 20, 20, u, z, ti.P)

        def g(u: np.ndarray, z: np.ndarray = z) -> float:
            zp = Phi @ z + Gam @ u
            return ti.epsilon - zp @ ti.P @ zp

        ref = minimize(J, np.zeros(40), bounds=[(-0.5, 0.5)] * 40, method="SLSQP",
                       constraints=[{"type": "ineq", "fun": g}], options={"ftol": 1e-14, "maxiter": 500})  # fmt: skip
        assert ref.success
        assert J(U) == pytest.approx(J(ref.x), rel=1e-5, abs=1e-10)
        np.testing.assert_allclose(U, ref.x, atol=2e-4)
        assert g(U) >= -1e-7


def test_terminal_ingredients_satisfy_the_theorem_assumptions(rng: np.random.Generator) -> None:
    Ad, Bd = error_model(0.05, "zoh")
    ti = discrete_terminal(Ad, Bd, Q, R, 0.5)
    Acl = Ad + Bd @ ti.K
    # 3) Ω(A_L z) − Ω(z) = −(zᵀQz + LᵀRL): the discrete Lyapunov equation with equality
    np.testing.assert_allclose(Acl.T @ ti.P @ Acl - ti.P, -(Q + ti.K.T @ R @ ti.K), atol=1e-9)
    # 1) L(z) ∈ U on Z: max |K_i z| over {zᵀPz ≤ ε} is u_max for the binding row, ≤ for the other
    Pinv = np.linalg.inv(ti.P)
    peaks = [math.sqrt(ti.epsilon * k @ Pinv @ k) for k in ti.K]
    assert max(peaks) == pytest.approx(0.5)
    # 2) Z is invariant under the nominal controller
    L = np.linalg.cholesky(ti.P)
    for _ in range(50):
        d = rng.normal(size=4)
        z = np.linalg.solve(L.T, d / np.linalg.norm(d)) * math.sqrt(ti.epsilon)  # on the boundary
        assert (Acl @ z) @ ti.P @ (Acl @ z) <= ti.epsilon * (1 + 1e-12)


def test_optimal_cost_decreases_on_the_nominal_model() -> None:
    """The slides' theorem: with terminal weight and set, J*(k+1) − J*(k) ≤ −(z_1ᵀQz_1 + u_0ᵀRu_0)."""
    ctrl = _leader(Circle((0, 0), 1.0, 0.25), u_max=0.5, discretization="zoh", terminal="set",
                   prediction_horizon=20)  # fmt: skip
    pr, Ad, Bd = ctrl.problem, ctrl.Ad, ctrl.Bd
    z = np.array([0.1, -0.08, 0.05, 0.1])
    J_prev = stage_prev = None
    for _ in range(60):
        U, status, _ = ctrl.solve_error(z)
        assert status.ok
        J = pr.cost(U, z)
        if J_prev is not None:
            assert J - J_prev <= -stage_prev + 1e-7 * max(1.0, J_prev)
        z1 = Ad @ z + Bd @ U[:2]
        stage_prev, J_prev = z1 @ Q @ z1 + U[:2] @ R @ U[:2], J
        z = z1
    assert np.linalg.norm(z) < 1e-3


def _simulate(ctrls, paths, x0, T, offsets=None, leader_of=None, noise=0.0, seed=0):
    model = Unicycle(1.0, math.pi)
    ids = tuple(c.vehicle for c in ctrls)
    form = LeaderFrameFormation(ids, leader_of or {}, paths, offsets or {})
    sensors = Sensors(model, ids, NoiseSpec(noise), NoiseSpec(), seed)
    sim = Simulator(model, form, ids, np.atleast_2d(x0), ctrls, sensors, Network(), T, 0.05, 0.005)
    return sim.run()


@pytest.mark.parametrize("disc", ["euler", "zoh"])
@pytest.mark.parametrize(
    "path, reverse",
    [
        (Circle((0.0, 0.0), 1.0, 0.25), False),
        (Circle((1.0, 2.0), 0.7, -0.4, 1.0), False),
        (Line((0.0, 0.0), (0.3, -0.2)), False),
        (Line((0.0, 0.0), (0.3, -0.2)), True),
        (Circle((0.0, 0.0), 1.0, 0.25), True),
    ],
)
def test_started_on_the_reference_the_error_stays_at_numerical_zero(
    path: Path, reverse: bool, disc: str
) -> None:
    """Circles and lines are realized exactly by held (v, ω): the error is rounding only."""
    ctrl = FBLinMPCController("1", Unicycle(1.0, math.pi), FBLinMPCSettings(0.05, u_max=0.5, discretization=disc),
                              path=path, reverse=reverse)  # fmt: skip
    x0 = path.pose(np.array([0.0]), reverse)[0]
    r = _simulate([ctrl], {"1": path}, x0, 10.0)
    form = LeaderFrameFormation(("1",), {}, {"1": path}, {}, reverse={"1": reverse})
    e = np.array([form.errors(t, r.states[k], Unicycle())[0] for k, t in enumerate(r.times)])
    assert np.abs(e[:, :2]).max() < 1e-9
    assert np.abs(e[:, 2]).max() < 1e-9
    assert (np.sign(r.inputs[:-1, 0, 0]) == (-1 if reverse else 1)).all()
    assert ctrl.guard_count == 0


def test_started_on_the_figure_eight_the_error_stays_at_the_hold_level() -> None:
    """A curving speed is not realized exactly by held inputs: the error is O(Ts²), not zero."""
    path = FigureEight((1.1, 0.9), (0.7, 0.7), 30.0)
    ctrl = _leader(path, u_max=0.5)
    r = _simulate([ctrl], {"1": path}, path.pose(np.array([0.0]))[0], 30.0)
    e = np.linalg.norm(r.states[:, 0, :2] - path.evaluate(r.times)[:, 0], axis=1)
    assert e.max() < 2e-3


def test_tracks_the_figure_eight_from_the_slides_start() -> None:
    path = FigureEight((1.1, 0.9), (0.7, 0.7), 30.0)
    ctrl = _leader(path, u_max=0.5)
    r = _simulate([ctrl], {"1": path}, [1.0, 0.7, math.radians(45)], 30.0)
    e = np.linalg.norm(r.states[:, 0, :2] - path.evaluate(r.times)[:, 0], axis=1)
    assert e[0] == pytest.approx(math.hypot(0.1, 0.2))
    assert e[r.times > 10].max() < 3e-3
    assert r.fallbacks.sum() == 0
    assert np.abs(r.inputs[:, 0, 0]).max() <= 1.0 and np.abs(r.inputs[:, 0, 1]).max() <= math.pi


def test_follower_holds_the_formation_and_reads_only_messages() -> None:
    path = Circle((0.0, 0.0), 1.0, 0.25)
    s = FBLinMPCSettings(0.05, u_max=0.5)
    lead = FBLinMPCController("1", Unicycle(1.0, math.pi), s, path=path)
    off = OffsetPhases((0.0,), ((-0.35355, 0.35355),))
    fol = FBLinMPCController("2", Unicycle(1.0, math.pi), s, leader="1", offsets=off)
    assert [(m.kind, m.vehicle) for m in fol.measurements()] == [
        ("absolute", "2"),
        ("absolute", "1"),
    ]
    assert fol.neighbors == ("1",)
    x0 = [[1.0, 0.0, math.pi / 2], [0.3, 0.5, 0.0]]
    r = _simulate([lead, fol], {"1": path}, x0, 30.0, {"2": off}, {"2": "1"})
    d = np.linalg.norm(r.states[:, 1, :2] - r.states[:, 0, :2], axis=1)
    late = r.times > 15
    np.testing.assert_allclose(d[late], 0.5, atol=1e-3)
    assert np.abs(r.errors[late, 1, :2]).max() < 1e-3
    # the messages carry the compensator state: the leader's broadcast speed is its next ξ
    assert lead.xi == pytest.approx(0.25, abs=1e-6)


def test_follower_uses_a_plain_assumed_control_and_starts_through_the_guard() -> None:
    s = FBLinMPCSettings(0.05, u_max=0.5)
    off = OffsetPhases((0.0,), ((-0.5, 0.0),))
    fol = FBLinMPCController("2", Unicycle(1.0, math.pi), s, leader="1", offsets=off)
    obs = Observation(0.0, {"2": np.array([0.0, 0.0, 0.0]), "1": np.array([0.5, 0.5, 0.0])})
    plan = fol.plan(0.0, obs, Inbox())  # the leader never heard from: assumed at rest
    assert fol.guard_count == 1 and np.isfinite(plan.controls).all()
    ref_rest = fol.reference(0.0, obs, Inbox())
    assert ref_rest[2:] == (0.0, 0.0, 0.0, 0.0)
    msg = AssumedControl("1", 0.05, 0.05, np.array([[0.4, 0.2]]))
    ref = fol.reference(0.05, obs, Inbox({"1": msg}))
    assert ref[2:4] == pytest.approx((0.4, -0.2 * 0.5))  # v e + ω J R d, R d = (−0.5, 0)
    rich = UnicycleBroadcast("1", 0.05, 0.05, np.array([[0.4, 0.2]]), 1, 0.3, 0.1, 0.2)
    assert fol.reference(0.05, obs, Inbox({"1": rich}))[2] == pytest.approx(0.3)


def test_infeasible_terminal_set_falls_back_to_the_nominal_controller() -> None:
    path = FigureEight((1.1, 0.9), (0.7, 0.7), 30.0)
    ctrl = _leader(path, u_max=0.5, discretization="zoh", terminal="set")
    r = _simulate([ctrl], {"1": path}, [1.0, 0.7, math.radians(45)], 10.0)
    assert 0 < r.fallbacks.sum() < len(r.update_times)
    assert r.fallbacks[0, 0] and not r.fallbacks[-1, 0]  # out of reach first, then inside
    e = np.linalg.norm(r.states[-1, 0, :2] - path.evaluate(r.times[-1:])[0, 0])
    assert e < 1e-2


def test_runs_are_deterministic_with_noise() -> None:
    path = FigureEight((1.1, 0.9), (0.7, 0.7), 30.0)
    runs = [
        _simulate([_leader(path, u_max=0.5)], {"1": path}, [1.0, 0.7, 0.8], 5.0, noise=0.01, seed=3)
        for _ in range(2)
    ]
    np.testing.assert_array_equal(runs[0].states, runs[1].states)


def test_settings_are_checked() -> None:
    path = Circle((0, 0), 1.0, 0.25)
    with pytest.raises(ValueError):
        _leader(path, control_horizon=6)
    with pytest.raises(ValueError):
        _leader(path, terminal="set")
    with pytest.raises(ValueError):
        _leader(path, terminal="weight", control_horizon=2)
    with pytest.raises(ValueError):
        FBLinMPCController("1", Unicycle(), FBLinMPCSettings(0.05))
