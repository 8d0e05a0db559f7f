"""DRHC (Wang et al. / Dunbar & Murray): local problems, Algorithm 1, and closed-loop properties."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import requires_casadi
from flotilla import build, metrics, scenario
from flotilla.control import CondensedProblem, DRHCController, DRHCSettings, PredictionModel
from flotilla.control.base import AssumedControl, Inbox, Observation
from flotilla.control.mpc.terminal import lyapunov_residual, terminal_ingredients
from flotilla.formation import OffsetSchedule, PiecewiseLinearReference
from flotilla.models import DoubleIntegrator
from flotilla.solvers import QP, make_solver

BASE = DoubleIntegrator(1)


def _random_problem(kind: str, rng: np.random.Generator, N: int = 10):
    pm = getattr(PredictionModel, kind)(BASE)
    Q, R = np.diag([1.0, 0.5]), np.array([[0.7]])
    P = terminal_ingredients(BASE.A, BASE.B, Q, R, 0.2).P
    cp = CondensedProblem(pm, Q, R, P, 0.2, N)
    z0 = 3 * rng.normal(size=pm.nz)
    c = rng.normal(size=(N + 1, pm.ne))
    w = rng.normal(size=(N, pm.mw))
    return pm, Q, R, P, cp, z0, c, w


@requires_casadi
@pytest.mark.parametrize("kind", ["leader", "relative", "absolute"])
def test_local_qp_matches_independent_ipopt_solve(kind: str, rng: np.random.Generator) -> None:
    from flotilla.control.mpc.local_nlp import LocalNLP

    for _ in range(3):
        pm, Q, R, P, cp, z0, c, w = _random_problem(kind, rng)
        # bounds that bind: an input bound and a compatibility box around a random assumed input
        assumed = 0.3 * rng.normal(size=cp.nu)
        lb = np.maximum(-0.8, assumed - 0.25)
        ub = np.minimum(0.8, assumed + 0.25)
        p = cp.parameters(z0, c, w)
        qp_solver = make_solver("daqp")
        qp_solver.setup(QP(cp.H, cp.F @ p, lb, ub))
        qp = qp_solver.solve()
        nlp = LocalNLP(pm, Q, R, P, 0.2, cp.N).solve(z0, c, w, lb, ub)
        assert np.any(np.isclose(qp.x, lb) | np.isclose(qp.x, ub)), (
            "test should exercise active bounds"
        )
        np.testing.assert_allclose(qp.x, nlp.x, atol=1e-5)
        assert cp.cost(qp.x, p) == pytest.approx(nlp.cost, rel=1e-6, abs=1e-6)


@requires_casadi
def test_terminal_set_socp_matches_ipopt(rng: np.random.Generator) -> None:
    from flotilla.control.mpc.local_nlp import LocalNLP

    pm, Q, R, P, cp, z0, c, w = _random_problem("relative", rng)
    eps = 0.05
    p = cp.parameters(z0, c, w)
    L = np.linalg.cholesky(P)
    from flotilla.solvers import SOC

    soc = SOC(L.T @ cp.EN[:, : cp.nu], L.T @ cp.EN[:, cp.nu :] @ p, float(np.sqrt(eps)))
    lb, ub = np.full(cp.nu, -5.0), np.full(cp.nu, 5.0)
    s = make_solver("clarabel")
    s.setup(QP(cp.H, cp.F @ p, lb, ub, soc=(soc,)))
    sol = s.solve()
    nlp = LocalNLP(pm, Q, R, P, 0.2, cp.N, terminal_epsilon=eps).solve(z0, c, w, lb, ub)
    eN = cp.EN @ np.concatenate([sol.x, p])
    assert eN @ P @ eN == pytest.approx(eps, rel=1e-4), "terminal constraint should be active"
    np.testing.assert_allclose(sol.x, nlp.x, atol=1e-5)


def test_condensed_cost_equals_simulated_integral(rng: np.random.Generator) -> None:
    """J from the quadratic form = the integral of the running cost along a fine simulation."""
    pm, Q, R, P, cp, z0, c, w = _random_problem("relative", rng)
    U = rng.normal(size=cp.nu)
    p = cp.parameters(z0, c, w)
    n_sub = 400
    h = cp.dt / n_sub
    from flotilla.models import zoh

    B = np.hstack([pm.Bu, pm.Bw])
    Ad, Bd = zoh(pm.Az, B, h)
    Ah, Bh = zoh(pm.Az, B, h / 2)
    Ar, _ = zoh(pm.A_ref, np.zeros((pm.ne, 1)), h)
    Arh, _ = zoh(pm.A_ref, np.zeros((pm.ne, 1)), h / 2)
    z, total = z0.copy(), 0.0
    for k in range(cp.N):
        ck = c[k].copy()
        v = np.concatenate([U[k : k + 1], w[k]])
        for _ in range(n_sub):  # exact sub-steps of z and of the free reference, Simpson in time
            e0 = pm.C @ z - ck
            em = pm.C @ (Ah @ z + Bh @ v) - Arh @ ck
            z, ck = Ad @ z + Bd @ v, Ar @ ck
            e1 = pm.C @ z - ck
            total += (
                h / 6 * (e0 @ Q @ e0 + 4 * em @ Q @ em + e1 @ Q @ e1) + h * U[k] * R[0, 0] * U[k]
            )
    eN = pm.C @ z - c[-1]
    total += eN @ P @ eN
    assert cp.cost(U, p) == pytest.approx(total, rel=1e-9)


def test_riccati_terminal_weight_satisfies_lyapunov_condition() -> None:
    Q, R = np.eye(2), np.eye(1)
    ti = terminal_ingredients(BASE.A, BASE.B, Q, R, 0.2)
    np.testing.assert_allclose(lyapunov_residual(ti, BASE.A, BASE.B, Q, R, 0.2), 0.0, atol=1e-9)
    assert max(abs(np.linalg.eigvals(ti.Ad + ti.Bd @ ti.K))) < 1.0
    # the paper's P = I does not satisfy the continuous-time condition (16) for any K:
    # the (1,1) entry of (A+BK)'P + P(A+BK) + Q + K'RK is 1 + k1^2 > 0
    for K in (ti.K, np.array([[-1.0, -1.0]]), np.array([[-5.0, -3.0]])):
        Acl = BASE.A + BASE.B @ K
        M = Acl.T + Acl + Q + K.T @ R @ K
        assert np.linalg.eigvalsh(M).max() > 0


def _controller(settings: DRHCSettings, leader: str | None = "1") -> DRHCController:
    offsets = OffsetSchedule((0.0,), ({"2": np.array([-4.0])},))
    if leader is None:
        ref = PiecewiseLinearReference.from_velocity_phases([0.0], [0.0], [[1.0]])
        return DRHCController("1", BASE, settings, reference=ref)
    return DRHCController("2", BASE, settings, leader=leader, offsets=offsets)


def test_first_update_has_no_compatibility_and_assumed_is_shifted_tail() -> None:
    s = DRHCSettings(update_period=0.2, horizon_steps=10, kappa=0.1)
    c = _controller(s)
    obs = Observation(0.0, {}, {("2", "1"): np.array([-8.0, 0.0])})
    plan0 = c.plan(0.0, obs, Inbox())
    # with a tiny kappa, a constrained first move would be |u| <= 0.004; the first update is free
    assert abs(plan0.controls[0, 0, 0]) > 0.5
    msg = plan0.messages[0]
    np.testing.assert_array_equal(msg.controls[:-1], plan0.controls[1:, 0])
    assert msg.controls[-1, 0] == 0.0 and msg.t0 == pytest.approx(0.2)
    plan1 = c.plan(0.2, obs, Inbox())
    assert np.max(np.abs(plan1.controls[:, 0] - msg.controls)) <= s.compatibility_bound + 1e-7


def test_terminal_padding_uses_terminal_feedback() -> None:
    s = DRHCSettings(update_period=0.2, horizon_steps=10, kappa=10.0, padding="terminal")
    c = _controller(s)
    plan = c.plan(0.0, Observation(0.0, {}, {("2", "1"): np.array([-8.0, 0.0])}), Inbox())
    pr = c.problem
    U = plan.controls[:, 0, :].ravel()
    p = pr.parameters(np.array([-8.0, 0.0]), np.tile([-4.0, 0.0], (11, 1)), np.zeros((10, 1)))
    eN = pr.EN @ np.concatenate([U, p])
    np.testing.assert_allclose(plan.messages[0].controls[-1], c.terminal.K @ eN, atol=1e-12)


def test_follower_uses_leader_message_only_through_inbox() -> None:
    s = DRHCSettings(update_period=0.2, horizon_steps=10, kappa=10.0)
    obs = Observation(0.0, {}, {("2", "1"): np.array([-4.0, 0.0])})
    quiet = _controller(s).plan(0.0, obs, Inbox())
    # at the desired offset with a silent leader, nothing to do
    np.testing.assert_allclose(quiet.controls, 0.0, atol=1e-9)
    msg = AssumedControl("1", 0.0, 0.2, np.ones((10, 1)))
    moved = _controller(s).plan(0.0, obs, Inbox({"1": msg}))
    assert moved.controls[0, 0, 0] > 0.3  # it follows the leader's announced acceleration


def test_inbox_shifts_late_messages_and_pads_with_zero() -> None:
    msg = AssumedControl("1", 0.0, 0.2, np.arange(1.0, 11.0)[:, None])
    got = Inbox({"1": msg}).assumed_controls("1", 0.4, 10, 1)
    np.testing.assert_array_equal(got[:, 0], [3, 4, 5, 6, 7, 8, 9, 10, 0, 0])


def _sim(name: str, *overrides: str, seed: int | None = None):
    sc = scenario.load(name, list(overrides), seed)
    r = build.simulate(sc)
    return r, metrics.compute(r)


@pytest.mark.parametrize("case", ["relative", "absolute"])
def test_sim1_converges_to_the_new_formation(case: str) -> None:
    r, m = _sim(f"wang2011-sim1-{case}")
    assert m["formation_error_final"] < 0.1
    assert m["fallbacks"] == 0 and m["compat_violations"] == 0
    # the leader reaches the new speed
    assert r.states[-1, 0, 1] == pytest.approx(3.0, abs=0.05)


def test_compatibility_constraint_holds_in_every_applied_control() -> None:
    # small kappa so that the constraint binds
    r, m = _sim("wang2011-sim1-relative", "controller.kappa=5.0")
    bound = 0.2**2 * 5.0
    # independent check from the plans: applied u(t_k) vs the previous plan's second input
    applied = r.plans[1:, :, 0, :]
    assumed = r.plans[:-1, :, 1, :]
    excess = np.abs(applied - assumed).max()
    assert excess <= bound + 1e-6
    assert excess >= bound - 1e-6, "the constraint should be active somewhere"
    assert m["compat_violations"] == 0


def test_sim2_relative_model_has_lower_cost_over_20_seeds() -> None:
    rel = [_sim("wang2011-sim2-relative", seed=s)[1]["cost_mean"] for s in range(20)]
    ab = [_sim("wang2011-sim2-absolute", seed=s)[1]["cost_mean"] for s in range(20)]
    assert np.mean(rel) < np.mean(ab)
    assert sum(a > b for a, b in zip(ab, rel)) >= 18


def test_noise_free_cases_a_and_b_coincide() -> None:
    ra, _ = _sim("wang2011-sim1-absolute")
    rb, _ = _sim("wang2011-sim1-relative")
    np.testing.assert_allclose(ra.states, rb.states, atol=1e-9)


def test_same_seed_same_trajectory_other_seed_other_trajectory() -> None:
    r1, _ = _sim("wang2011-sim2-relative", seed=7)
    r2, _ = _sim("wang2011-sim2-relative", seed=7)
    r3, _ = _sim("wang2011-sim2-relative", seed=8)
    np.testing.assert_array_equal(r1.states, r2.states)
    assert not np.allclose(r1.states, r3.states)


def test_centralized_is_no_worse_than_distributed() -> None:
    _, md = _sim("wang2011-sim1-relative")
    _, mc = _sim("wang2011-sim1-relative", "controller.type=centralized")
    assert mc["closed_loop_cost"] <= md["closed_loop_cost"] + 1e-6
    _, mc2 = _sim("wang2011-sim1-relative", "controller.type=centralized", "controller.solver=daqp")
    assert mc2["closed_loop_cost"] == pytest.approx(mc["closed_loop_cost"], rel=1e-5)


def test_infeasible_local_problem_falls_back_and_run_goes_on() -> None:
    # a terminal set that cannot be reached under a tight input bound
    r, m = _sim("wang2011-sim1-relative", "controller.terminal_set=1e-4", "controller.u_max=0.05")
    assert m["fallbacks"] > 0 and m["infeasible"] > 0
    assert len(r.times) == 501  # the run went to the end
    assert m["compat_violations"] == 0
    assert any(e["kind"] == "fallback" for e in r.events)


def test_lyapunov_bound_holds_in_noise_free_sim1() -> None:
    _, m = _sim("wang2011-sim1-relative")
    assert m["lyapunov_increases"] == 0
    assert m["lyapunov_bound"]["updates_checked"] > 20


@requires_casadi
def test_casadi_path_gives_the_qp_trajectory() -> None:
    ra, _ = _sim("wang2011-sim1-relative", "duration=2.0")
    rb, _ = _sim("wang2011-sim1-relative", "duration=2.0", "controller.solver=casadi")
    np.testing.assert_allclose(ra.states, rb.states, atol=1e-6)


def test_controller_contract_replay_is_deterministic() -> None:
    """A controller's plans depend only on its arguments: replaying the same inputs gives the same plans."""
    sc = scenario.load("wang2011-sim2-relative", ["duration=2.0"])
    run = build.build(sc)
    log: list[tuple[float, Observation, Inbox]] = []
    ctrl = run.simulator.controllers[1]
    original = ctrl.plan

    def recording(t: float, obs: Observation, inbox: Inbox):  # type: ignore[no-untyped-def]
        log.append((t, obs, inbox))
        return original(t, obs, inbox)

    ctrl.plan = recording  # type: ignore[method-assign]
    r = run.simulator.run()
    fresh = build.build(sc).simulator.controllers[1]
    for k, (t, obs, inbox) in enumerate(log):
        np.testing.assert_array_equal(fresh.plan(t, obs, inbox).controls[:, 0], r.plans[k, 1])


def test_sequential_schedule_keeps_the_compatibility_constraint() -> None:
    """Under the sequential schedule a vehicle's own assumed input is shifted by the updates it skipped."""
    _, m = _sim("wang2011-sim1-relative", 'sim.schedule="sequential"', "controller.kappa=5.0")
    assert m["compat_violations"] == 0
    assert m["compat_max_excess"] is not None and m["compat_max_excess"] > -1e-6  # the bound binds
