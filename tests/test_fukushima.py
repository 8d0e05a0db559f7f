"""The Fukushima family against independent truths.

- the offset-point map is exact: ż = G(θ)(v, ω) on the unicycle, the linearizing input
  gives ė = −λe + w (integrated), the exact hold puts the offset point on the target;
- the swap keeps every sample ψ apart and stays feasible after the initial updates
  (Theorem 1), the optimal cost decreases, and switching the constraints off breaks ψ;
- the sequential schedule and the predicted-trajectory messages;
- Assumption 1 and the other scenario checks reject bad input with one line.
"""

from __future__ import annotations

import math
import warnings
from functools import cache

import numpy as np
import pytest
import scipy.linalg

from flotilla import metrics, scenario
from flotilla.build import build
from flotilla.cli import main
from flotilla.control.fukushima.controller import (
    PredictedTrajectory,
    VirtualLeader,
    assumption1,
    predicted_positions,
    rotated_inf_norm,
)
from flotilla.errors import ScenarioError
from flotilla.families.fukushima import continuous_offset_points, offset_points, realized_w
from flotilla.formation.paths import Circle
from flotilla.models.discretize import rk4_step
from flotilla.models.offset_point import OffsetPoint, error_model
from flotilla.models.unicycle import Unicycle
from flotilla.sim.result import Result

PSI = 0.45


@cache
def run(name: str, *overrides: str) -> tuple[Result, dict]:
    r = build(scenario.load(name, list(overrides))).simulator.run()
    return r, metrics.compute(r)


# -- the offset-point map ---------------------------------------------------------------------
def test_offset_point_velocity_is_G_times_inputs(rng: np.random.Generator) -> None:
    op, uni = OffsetPoint(0.15), Unicycle()
    for _ in range(20):
        x, u = rng.normal(size=3), rng.normal(size=2)
        h = 1e-6
        zdot = (op.point(x + h * uni.f(x, u)) - op.point(x - h * uni.f(x, u))) / (2 * h)
        np.testing.assert_allclose(zdot, op.G(x[2]) @ u, atol=1e-8)
        np.testing.assert_allclose(op.velocity(x[2], *u), zdot, atol=1e-8)
        assert np.linalg.det(op.G(x[2])) == pytest.approx(0.15)
        np.testing.assert_allclose(op.inputs(x[2], *(op.G(x[2]) @ u)), u, atol=1e-12)


def _closed_loop(x0, leader, mu, lam, w, h, steps=400):
    """RK4 of the unicycle under the continuous law (v, ω) = G⁻¹(ż^r − λe + w)."""
    op = OffsetPoint(0.15)
    x = np.array(x0, float)
    dt = h / steps
    uni = Unicycle()

    def f(t, x):
        zr, zd = leader.reference(np.array([t]), mu)
        return uni.f(x, np.array(op.linearizing_inputs(x, zr[0], zd[0], lam, w)))

    t = 0.0
    for _ in range(steps):
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
    return x


@pytest.mark.parametrize(
    "leader",
    [VirtualLeader((0.0, 0.0), 0.3), VirtualLeader(path=Circle((0.0, 0.0), 2.0, 0.25))],
    ids=["fixed", "circle"],
)
def test_linearizing_input_gives_the_linear_error_dynamics(leader: VirtualLeader) -> None:
    """e(h) = a e(0) + b w: the exact ZOH of ė = −λe + w (a moving leader's ż^r included)."""
    lam, h, mu = 0.3, 0.5, (0.0, 0.5)
    op = OffsetPoint(0.15)
    x0 = np.array([0.3, -0.2, 0.4])
    if leader.path is not None:
        x0[:2] += leader.state(0.0)[:2]
    w = np.array([0.4, -0.7])
    e0 = op.point(x0) - leader.reference(np.zeros(1), mu)[0][0]
    x = _closed_loop(x0, leader, mu, lam, w, h)
    e = op.point(x) - leader.reference(np.array([h]), mu)[0][0]
    a, b = error_model(lam, h)
    np.testing.assert_allclose(e, a * e0 + b * w, atol=1e-9)


def test_error_model_is_the_matrix_exponential() -> None:
    lam, h = 0.3, 0.1
    M = scipy.linalg.expm(np.array([[-lam, 1.0], [0.0, 0.0]]) * h)
    assert error_model(lam, h) == pytest.approx((M[0, 0], M[0, 1]), abs=1e-14)


def test_exact_hold_lands_on_the_target_and_tends_to_the_inverse_map(
    rng: np.random.Generator,
) -> None:
    op, uni = OffsetPoint(0.15), Unicycle()
    for _ in range(10):
        x = rng.normal(size=3)
        target = op.point(x) + rng.uniform(-0.2, 0.2, 2)
        v, om = op.hold_inputs(x, target, 0.1)
        y = x[None]
        for _ in range(200):
            y = rk4_step(uni.f, y, np.array([[v, om]]), 0.1 / 200)
        np.testing.assert_allclose(op.point(y[0]), target, atol=1e-10)
        np.testing.assert_allclose(op.arc(x, v, om, 0.1), y[0], atol=1e-10)
        zdot = rng.normal(size=2)
        h = 1e-6
        np.testing.assert_allclose(
            op.hold_inputs(x, op.point(x) + h * zdot, h), op.inputs(x[2], *zdot), rtol=1e-4
        )
    with pytest.raises(ValueError, match="non-zero"):
        OffsetPoint(0.0)


# -- the swap -----------------------------------------------------------------------------------
def test_swap_keeps_every_sample_psi_apart_and_stays_feasible() -> None:
    _, m = run("fukushima2005-swap")
    assert m["collision_violations"] == 0
    assert m["min_pair_distance_inf"]["samples"] >= PSI - 1e-6
    assert m["min_pair_distance_inf"]["samples"] < PSI + 1e-3  # the constraint was active
    # Theorem 1: feasible at every update after the initial ones; nothing fell back
    assert m["infeasible"] == 0 and m["infeasible_initial"] == 0 and m["fallbacks"] == 0
    assert m["lyapunov_increases"] == 0
    assert m["formation_error_final"] < 1e-3
    assert m["error_inf_max_after_init"] <= 0.6 + 1e-6  # ‖e‖∞ ≤ η held
    assert m["w_abs_max"] <= 1.0 + 1e-6  # the bound on w held


def test_switching_the_constraints_off_breaks_psi() -> None:
    _, m = run("fukushima2005-swap-nocollision")
    assert m["collision_violations"] > 0
    assert m["min_pair_distance_inf"]["samples"] < PSI - 0.01


def test_four_followers_stay_apart_and_feasible() -> None:
    _, m = run("fukushima2005-four")
    assert m["collision_violations"] == 0
    assert m["infeasible"] == 0 and m["fallbacks"] == 0
    assert m["formation_error_final"] < 1e-3


def test_plant_passes_through_the_predicted_samples() -> None:
    """With the exact hold, what a follower sent is where it is at the samples."""
    sc = scenario.load("fukushima2005-swap", ["duration=1.0"])
    run_ = build(sc)
    sent: list[PredictedTrajectory] = []
    ctrl = run_.simulator.controllers[1]
    plan = ctrl.plan

    def spy(t, obs, inbox):  # type: ignore[no-untyped-def]
        p = plan(t, obs, inbox)
        sent.extend(p.messages)  # type: ignore[arg-type]
        return p

    ctrl.plan = spy  # type: ignore[method-assign]
    r = run_.simulator.run()
    Z = offset_points(r)[::10, 1]
    for msg, nxt in zip(sent, [*sent[1:], None]):
        k0 = int(round(msg.t0 / 0.1))
        # valid until the follower's next plan
        k1 = len(Z) - 1 if nxt is None else int(round(nxt.t0 / 0.1))
        n = min(len(msg.controls), k1 - k0 + 1)
        np.testing.assert_allclose(msg.controls[:n], Z[k0 : k0 + n], atol=1e-9)
    assert len(sent) >= 5


def test_sequential_schedule_initial_round_and_turns() -> None:
    r, _ = run("fukushima2005-swap")
    assert list(r.statuses[0]) == ["optimal", "optimal"]  # everyone initializes at t = 0
    for k in range(1, 20):
        assert r.statuses[k, k % 2] == "optimal" and r.statuses[k, 1 - k % 2] == "idle"
    # a family without plans_at_start keeps the plain sequential schedule
    d = build(scenario.load("wang2011-sim1-relative", ["duration=1.0", "sim.schedule=sequential"]))
    rd = d.simulator.run()
    assert list(rd.statuses[0]) == ["optimal", "idle", "idle"]


def test_messages_are_shifted_and_held_past_their_end() -> None:
    P = np.arange(12, dtype=float).reshape(6, 2)
    msg = PredictedTrajectory("2", 0.3, 0.1, P)
    np.testing.assert_array_equal(predicted_positions(msg, 0.5, 3), P[[3, 4, 5]])
    np.testing.assert_array_equal(predicted_positions(msg, 0.7, 3), P[[5, 5, 5]])
    assert predicted_positions(None, 0.5, 3) is None


def test_metrics_between_samples_and_realized_w() -> None:
    r, m = run("fukushima2005-swap")
    t, Z = continuous_offset_points(r, refine=4)
    assert len(t) == 4 * (len(r.times) - 1) + 1 and Z.shape[1:] == (2, 2)
    np.testing.assert_allclose(Z[::4], offset_points(r), atol=1e-9)  # arcs start at the log points
    assert m["min_pair_distance_inf"]["continuous"] <= m["min_pair_distance_inf"]["samples"]
    w = realized_w(r)
    assert w.shape == (len(r.update_times), 2, 2)
    assert np.abs(w[0]).max() < 1e-9  # the initialization applies w = 0


def test_runs_are_deterministic_and_the_unconstrained_run_may_exceed_the_bound() -> None:
    a = build(scenario.load("fukushima2005-swap", ["duration=2.0"])).simulator.run()
    b = build(scenario.load("fukushima2005-swap", ["duration=2.0"])).simulator.run()
    np.testing.assert_array_equal(a.states, b.states)
    _, m = run("fukushima2005-unconstrained")
    assert m["infeasible"] == 0 and m["collision_violations"] == 0


def test_the_linearizing_hold_runs_with_a_small_mismatch() -> None:
    _, m = run("fukushima2005-swap", "controller.fukushima.hold=linearizing", "duration=5.0")
    assert m["fallbacks"] == 0
    assert m["min_pair_distance_inf"]["samples"] > PSI - 0.02


# -- Assumption 1 and the scenario checks ----------------------------------------------------
def test_assumption1_form_and_rotation() -> None:
    r = assumption1({"1": (0.0, 0.5), "2": (0.0, -0.5)}, 0.45, 0.25, np.zeros(1))
    assert r[0]["holds"] and r[0]["rhs"] == pytest.approx(0.55)
    # turned by 45°, (0, 1) has ∞-norm 1/√2: the leader's headings matter
    assert rotated_inf_norm((0.0, 1.0), np.array([0.0, math.pi / 4])) == pytest.approx(
        math.sqrt(0.5)
    )
    assert not assumption1({"1": (0.0, 0.5), "2": (0.0, -0.5)}, 0.45, 0.25, np.array([math.pi / 4]))[
        0
    ]["holds"]


def test_a_scenario_violating_assumption1_is_rejected_with_the_condition(capsys) -> None:
    with pytest.raises(ScenarioError, match="Assumption 1") as exc:
        scenario.load("fukushima2005-swap", ["controller.fukushima.terminal_bound=0.3"])
    assert "η_T,i + η_T,j ≤" in str(exc.value) and "allow_unsafe" in str(exc.value)
    assert main(["run", "fukushima2005-swap", "--set", "controller.fukushima.terminal_bound=0.3", "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Assumption 1" in err[0]


def test_allow_unsafe_runs_and_warns() -> None:
    sc = scenario.load(
        "fukushima2005-swap",
        ["controller.fukushima.terminal_bound=0.3", "controller.fukushima.allow_unsafe=true", "duration=1.0"],
    )
    with pytest.warns(UserWarning, match="Assumption 1"):
        run_ = build(sc)
    r = run_.simulator.run()
    assert r.meta["assumption1"]["holds"] is False and r.meta["warnings"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        build(scenario.load("fukushima2005-swap", ["duration=1.0"]))  # no warning when it holds


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["controller.fukushima.d=0.0"], "controller.fukushima.d"),
        (["controller.fukushima.offsets={ '1' = [0.0, 0.5] }"], "controller.fukushima.offsets.2"),
        (["controller.fukushima.R=[1.0]"], "controller.fukushima.R"),
        (["controller.fukushima.terminal_bound=0.7"], "controller.fukushima.terminal_bound"),
        (["controller.fukushima.big_m=1.0"], "controller.fukushima.big_m"),
        (["model.v_max=1.0"], "model.v_max"),
        (["controller.horizon=1.0"], "controller.horizon"),
        (["controller.fukushima.nope=1"], "controller.fukushima.nope"),
    ],
)
def test_bad_fukushima_input_names_the_key(overrides: list[str], key: str) -> None:
    with pytest.raises(ScenarioError) as exc:
        scenario.load("fukushima2005-swap", overrides)
    assert exc.value.key == key, exc.value


def test_fukushima_keys_belong_to_the_family() -> None:
    with pytest.raises(ScenarioError) as exc:
        scenario.load("wang2011-sim1-relative", ["controller.fukushima.horizon=3"])
    assert exc.value.key == "controller.fukushima"


def test_enumeration_is_refused_for_large_problems() -> None:
    with pytest.raises(ScenarioError, match="2\\^36"):
        scenario.load("fukushima2005-four", ["controller.fukushima.solver=enumerate"])


# -- the reproduction and the benchmark -------------------------------------------------------
@pytest.mark.slow
def test_reproduce_fukushima2005_writes_the_report(tmp_path) -> None:
    from flotilla.reproduce import fukushima2005

    report = fukushima2005.reproduce(tmp_path, progress=False, seeds=1, bench=False)
    text = report.read_text()
    assert "Assumption 1" in text and "ψ" in text
    for fig in ("xy.png", "distance.png", "w.png"):
        assert (tmp_path / fig).stat().st_size > 10_000
    assert (tmp_path / "runs" / "swap" / "metrics.json").is_file()


def test_bench_suite_records_every_backend() -> None:
    from flotilla.bench import SUITES

    recs = SUITES["fukushima"](True)
    names = {(r.name, r.metric, r.unit) for r in recs}
    for backend in ("daqp", "scip"):
        for n in ("n2", "n4"):
            assert (f"fukushima.miqp.{backend}.{n}", "median", "ms") in names
            assert (f"fukushima.miqp.{backend}.{n}", "p95", "ms") in names
    assert ("fukushima.miqp.enumerate.n2", "median", "ms") in names


def test_the_resolved_scenario_repeats_the_run(tmp_path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["run", "fukushima2005-swap", "--out", str(a), "-q", "--set", "duration=1.0", "--no-figures"]) == 0
    assert main(["run", str(a / "scenario.toml"), "--out", str(b), "-q", "--no-figures"]) == 0
    np.testing.assert_array_equal(Result.load(a).states, Result.load(b).states)
