"""The consensus family (El Kamel, Beji & Abichou 2009) against independent truths.

- the spanning-tree test agrees with the spectrum of the grounded Laplacian (Ren's lemma);
- the Lyapunov weights make P L̃ + L̃ᵀ P positive definite (M-matrix theory);
- the regulation term is orthogonal to ∇V (Theorem 3.1), as a property over random configurations;
- without obstacles the closed loop is linear: the simulator equals the exact discrete solution
  and converges to the matrix-exponential solution at first order in the update period;
- V never rises beyond the sample-and-hold term along simulated trajectories with obstacles, and
  obeys the guaranteed decay V(t) ≤ V(0) e^(−μt) on every random start layout;
- obstacle avoidance is *not* guaranteed: a counterexample, and the touch rate on random layouts;
- bad graphs and layouts stop before the run with one line and exit status 2.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import given, settings
from hypothesis import strategies as st

from flotilla import metrics, scenario
from flotilla.build import build, simulate
from flotilla.cli import main
from flotilla.control.base import Inbox, MeasurementRequest
from flotilla.control.consensus.controller import (
    ConsensusController,
    ConsensusLaw,
    ConsensusSettings,
    TargetMotion,
    lyapunov,
    regulation,
    saturate,
    segment_clearance,
    side_switches,
    start_sides,
)
from flotilla.errors import ScenarioError
from flotilla.families.consensus import make_law
from flotilla.formation.digraph import TARGET, TargetDigraph, decay_rate, lyapunov_weights
from flotilla.reproduce.elkamel2009 import random_starts, sweep
from flotilla.sim.result import Result
from flotilla.sim.sensors import true_observation

OBSTACLE = "elkamel2009-obstacle"
FREE = "elkamel2009-free"

#: Touches measured on the 300 seeded "behind" layouts of the reproduction (paper's sign rule).
RECORDED_TOUCHES = 5


# -- graphs ------------------------------------------------------------------------------------------
@st.composite
def digraphs(draw: st.DrawFn, min_n: int = 1, max_n: int = 6) -> TargetDigraph:
    n = draw(st.integers(min_n, max_n))
    ids = tuple(str(i) for i in range(n))
    nbrs: dict[str, list[str]] = {}
    for i in ids:
        pool = [TARGET, *(j for j in ids if j != i)]
        nbrs[i] = draw(st.lists(st.sampled_from(pool), unique=True, max_size=len(pool)))
    return TargetDigraph(ids, nbrs)


@settings(max_examples=200, deadline=None)
@given(digraphs())
def test_spanning_tree_iff_grounded_laplacian_is_stable(g: TargetDigraph) -> None:
    """Ren: a spanning tree rooted at the target iff every eigenvalue of L̃ has Re > 0."""
    lam = np.linalg.eigvals(g.grounded_laplacian())
    assert g.has_spanning_tree == bool(lam.real.min() > 1e-9)
    L = g.laplacian()
    assert np.allclose(L[-1], 0.0) and np.allclose(L.sum(axis=1), 0.0)


@settings(max_examples=200, deadline=None)
@given(digraphs())
def test_lyapunov_weights_make_PM_positive_definite(g: TargetDigraph) -> None:
    if not g.has_spanning_tree:
        return
    M = g.grounded_laplacian()
    p = lyapunov_weights(M)
    assert p.min() > 0
    S = np.diag(p) @ M + M.T @ np.diag(p)
    assert np.linalg.eigvalsh(S).min() > 0
    if np.linalg.eigvalsh(M + M.T).min() > 1e-9:
        assert np.all(p == 1.0)  # the paper's V
    assert decay_rate(M, p) > 0


def test_paper_V_can_rise_on_a_directed_star() -> None:
    """Target -> 1 -> {2..6}: the paper's V = ½‖e‖² is not a Lyapunov function; the weighted V is."""
    ids = tuple("123456")
    g = TargetDigraph(ids, {"1": [TARGET], **{i: ["1"] for i in ids[1:]}})
    M = g.grounded_laplacian()
    assert np.linalg.eigvalsh(M + M.T).min() < 0
    _, v = np.linalg.eigh(M + M.T)
    e = v[:, 0]  # the direction in which −eᵀ M e > 0
    assert -e @ M @ e > 0
    p = lyapunov_weights(M)
    assert not np.all(p == 1.0)
    assert np.linalg.eigvalsh(np.diag(p) @ M + M.T @ np.diag(p)).min() > 0


# -- the law -----------------------------------------------------------------------------------------
finite = st.floats(-20, 20, allow_nan=False)


@st.composite
def configurations(draw: st.DrawFn) -> tuple[ConsensusLaw, np.ndarray, np.ndarray, float]:
    g = draw(digraphs(min_n=1, max_n=5).filter(lambda g: g.has_spanning_tree))
    n = g.n
    k = np.array(draw(st.lists(st.tuples(finite, finite), min_size=n, max_size=n)), float)
    n_obs = draw(st.integers(0, 3))
    centers = np.array(
        draw(st.lists(st.tuples(finite, finite), min_size=n_obs, max_size=n_obs)), float
    )
    radii = np.array(draw(st.lists(st.floats(0.1, 3.0), min_size=n_obs, max_size=n_obs)), float)
    target = TargetMotion(
        np.array(draw(st.tuples(finite, finite)), float),
        np.array(draw(st.tuples(st.floats(-1, 1), st.floats(-1, 1))), float),
    )
    s = ConsensusSettings(
        gain=draw(st.one_of(st.just(0.0), st.floats(1e-3, 5.0))),
        influence=draw(st.one_of(st.none(), st.floats(0.5, 10.0))),
    )
    law = ConsensusLaw(g, k, target, centers.reshape(-1, 2), radii, s)
    q = np.array(draw(st.lists(st.tuples(finite, finite), min_size=n, max_size=n)), float)
    sides = np.array(
        draw(st.lists(st.sampled_from([-1.0, 1.0]), min_size=n * n_obs, max_size=n * n_obs))
    )
    return law, q, sides.reshape(n, n_obs), draw(st.floats(0.0, 30.0))


@settings(max_examples=300, deadline=None)
@given(configurations())
def test_regulation_is_orthogonal_to_grad_V(
    case: tuple[ConsensusLaw, np.ndarray, np.ndarray, float],
) -> None:
    """Theorem 3.1: the regulation term of each agent is ⊥ ∂V/∂q_i = p_i e_i, so ∇V·u = ∇V·(ċ + u_a)."""
    law, q, sides, t = case
    p = lyapunov_weights(law.M)
    e = law.errors(t, q)
    grad = p[:, None] * e
    ur = law.regulation(t, q, sides)
    scale = np.hypot(grad[:, 0], grad[:, 1]) * np.hypot(ur[:, 0], ur[:, 1])
    assert np.all(np.abs((grad * ur).sum(axis=1)) <= 1e-12 * scale)
    u = law.velocity(t, q, sides)
    lhs = float((grad * (u - law.target.velocity)).sum())
    rhs = float((grad * law.attractive(t, q)).sum())
    assert lhs == pytest.approx(
        rhs, rel=1e-9, abs=1e-9 * (np.abs(grad).sum() * np.abs(u).sum() + 1e-12)
    )
    assert rhs <= 1e-9 * (1 + float((grad**2).sum()))  # ∇V·u_a ≤ 0


@settings(max_examples=200, deadline=None)
@given(st.tuples(finite, finite), st.tuples(finite, finite), st.tuples(finite, finite))
def test_start_sides_is_the_papers_sign(
    q0: tuple[float, float], c: tuple[float, float], o: tuple[float, float]
) -> None:
    """s = sign([y0 − D(x0)][O_x − c_x]) with D the line through the target c and the obstacle O."""
    if abs(o[0] - c[0]) < 1e-3:
        return  # D vertical: the paper's formula is undefined, ours is not
    slope = (o[1] - c[1]) / (o[0] - c[0])
    paper = np.sign((q0[1] - (c[1] + slope * (q0[0] - c[0]))) * (o[0] - c[0]))
    ours = start_sides(np.array([q0]), np.array(c), np.array([o]))[0, 0]
    if abs(paper) > 0 and abs(q0[1] - (c[1] + slope * (q0[0] - c[0]))) > 1e-6:
        assert ours == paper


def test_sign_turns_an_agent_away_from_D() -> None:
    """Agents heading for the obstacle from just above D pass above it, on their own side.

    With the printed sign (⊥ counter-clockwise, i.e. the sides negated) they are turned towards
    D instead, cross it behind the obstacle and pass on the other side.
    """
    g = TargetDigraph(("a",), {"a": [TARGET]})
    law = ConsensusLaw(
        g, np.zeros((1, 2)), TargetMotion(np.zeros(2)), np.array([[-5.0, 0.0]]), np.array([1.0])
    )

    class Printed(ConsensusLaw):
        def sides(self, q0: np.ndarray) -> np.ndarray:
            return -super().sides(q0)

    printed = Printed(**{f.name: getattr(law, f.name) for f in dataclasses.fields(law)})
    q0 = np.array([[[-10.0, y]] for y in (0.05, 0.5, 1.0, 2.0)])
    target = np.zeros((10001, 2))
    traj = law.rollout(q0, 10.0, 0.001)
    beside = np.abs(traj[:, :, 0, 0] + 5.0) <= 1.0
    assert np.all(traj[:, :, 0, 1][beside] > 1.0)
    assert segment_clearance(traj, law.centers, law.radii).min() > 0.0
    assert not side_switches(traj, target, law.centers, law.radii).any()
    traj = printed.rollout(q0, 10.0, 0.001)
    beside = np.abs(traj[:, :, 0, 0] + 5.0) <= 1.0
    assert np.all(traj[:, :, 0, 1][beside] < -1.0)
    assert side_switches(traj, target, law.centers, law.radii).all()


def test_several_obstacles_add_and_influence_cuts_off() -> None:
    rng = np.random.default_rng(1)
    q, e = rng.normal(size=(5, 2)) * 5, rng.normal(size=(5, 2))
    centers, radii = np.array([[3.0, 0.0], [-4.0, 2.0]]), np.array([1.0, 0.5])
    sides = np.array([[1.0, -1.0]] * 5)
    both = regulation(q, e, centers, radii, sides, 1.3, None)
    one = sum(
        regulation(q, e, centers[o : o + 1], radii[o : o + 1], sides[:, o : o + 1], 1.3, None)
        for o in (0, 1)
    )
    assert np.allclose(both, one, rtol=1e-14, atol=1e-14)
    # beyond the influence radius an obstacle is ignored; the weight is continuous at ρ
    q1 = np.array([[3.0 + 1.0 + 2.0, 0.0]])  # 2 m from the first circle
    far = regulation(q1, np.ones((1, 2)), centers[:1], radii[:1], np.ones((1, 1)), 1.0, 1.9)
    near = regulation(q1, np.ones((1, 2)), centers[:1], radii[:1], np.ones((1, 1)), 1.0, 2.0 + 1e-9)
    assert np.all(far == 0.0) and np.abs(near).max() < 1e-8


def test_saturation_keeps_direction_and_bounds_speed() -> None:
    u = np.array([[3.0, 4.0], [0.3, 0.4], [0.0, 0.0]])
    s = saturate(u, 1.0)
    assert np.allclose(np.linalg.norm(s, axis=1), [1.0, 0.5, 0.0])
    assert np.allclose(s[0] * 5.0, u[0]) and np.allclose(s[1], u[1])
    r = simulate(scenario.load(OBSTACLE, ["controller.consensus.speed_max=2.5"]))
    assert np.linalg.norm(r.inputs, axis=2).max() <= 2.5 + 1e-12
    m = metrics.compute(r)
    assert m["formation_error_final"] < 1e-3 and m["min_obstacle_clearance"] > 0


# -- the simulator: linear case vs expm, controller vs fleet law --------------------------------------
@pytest.mark.parametrize("velocity", ["[0.0, 0.0]", "[0.3, -0.2]"])
def test_free_closed_loop_matches_matrix_exponential(velocity: str) -> None:
    """ė = −(L̃ ⊗ I) e without obstacles (the feed-forward cancels a moving target's velocity)."""
    errs = []
    for dt in (0.01, 0.005):
        sc = scenario.load(
            FREE,
            [
                f"controller.update_period={dt}",
                f"sim.plant_step={dt}",
                f"target.velocity={velocity}",
                "duration=10.0",
            ],
        )
        r = simulate(sc)
        M = make_law(sc).M
        e0 = r.errors[0]
        # the sampled-and-held loop is exactly e_{k+1} = (I − δ L̃) e_k
        step = np.eye(M.shape[0]) - dt * M
        disc = np.empty_like(r.errors)
        disc[0] = e0
        for k in range(1, len(r.times)):
            disc[k] = step @ disc[k - 1]
        assert np.abs(r.errors - disc).max() <= 1e-12 * np.abs(e0).max()
        # the continuous solution e(t) = expm(−L̃ t) e₀ at the (uniform) samples: expm(−L̃ δ)^k e₀
        phi = sla.expm(-M * dt)
        exact = np.empty_like(r.errors)
        exact[0] = e0
        for k in range(1, len(r.times)):
            exact[k] = phi @ exact[k - 1]
        assert np.abs(exact[-1] - sla.expm(-M * r.times[-1]) @ e0).max() < 1e-12
        errs.append(np.abs(r.errors - exact).max())
    # first order in δ (Euler's global error), and small: ≈ 0.17 δ ‖e₀‖∞ here
    assert errs[0] / errs[1] == pytest.approx(2.0, rel=0.05)
    assert errs[0] < 0.25 * 0.01 * 14.0


def test_distributed_controllers_equal_the_fleet_law() -> None:
    sc = scenario.load(OBSTACLE)
    r = simulate(sc)
    law = make_law(sc)
    traj = law.rollout(r.states[0], sc.duration, sc.controller.update_period)
    assert np.abs(traj - r.states).max() < 1e-9


def test_controller_contract() -> None:
    run = build(scenario.load(OBSTACLE))
    ctrls = {c.vehicles[0]: c for c in run.simulator.controllers}
    c4 = ctrls["4"]
    assert isinstance(c4, ConsensusController)
    assert c4.measurements() == tuple(MeasurementRequest("absolute", v) for v in ("4", "2", "3"))
    assert ctrls["1"].measurements() == (MeasurementRequest("absolute", "1"),)
    x = {v: run.simulator.x0[i] for i, v in enumerate(run.simulator.vehicles)}
    plan = c4.plan(0.0, true_observation(0.0, x), Inbox())
    assert plan.controls.shape == (1, 1, 2) and plan.messages == ()
    e = x["4"] - np.array([1.0, -1.0])
    assert plan.cost == pytest.approx(0.5 * e @ e)
    # it uses only what it measures: the other agents' positions do not matter
    moved = dict(x, **{"1": x["1"] + 5.0})
    assert np.array_equal(
        c4.plan(0.0, true_observation(0.0, moved), Inbox()).controls, plan.controls
    )
    r1, r2 = simulate(scenario.load(OBSTACLE)), simulate(scenario.load(OBSTACLE))
    assert np.array_equal(r1.states, r2.states)


# -- properties along trajectories ----------------------------------------------------------------------
def _V_and_hold(r: Result) -> tuple[np.ndarray, np.ndarray, float]:
    p = np.asarray(r.meta["consensus"]["weights"])
    e = r.errors
    V = lyapunov(e, p)
    hold = np.concatenate(
        [
            [0.0],
            np.cumsum(0.5 * np.einsum("kid,kid,i->k", np.diff(e, axis=0), np.diff(e, axis=0), p)),
        ]
    )
    return V, hold, float(r.meta["consensus"]["decay_rate"])


@pytest.mark.parametrize(
    "overrides",
    [
        [],
        [
            "obstacles=[{shape='circle', center=[-6.0, 0.0], radius=1.5}, {shape='circle', center=[-9.5, -3.5], radius=1.0}]"
        ],
        ["target.velocity=[0.3, 0.1]"],
        ["controller.consensus.influence=4.0", "controller.consensus.gain=3.0"],
    ],
)
def test_V_non_increasing_with_obstacles(overrides: list[str]) -> None:
    r = simulate(scenario.load(OBSTACLE, overrides))
    m = metrics.compute(r)
    assert m["lyapunov_increases"] == 0
    V, hold, mu = _V_and_hold(r)
    assert np.all(V <= V[0] * np.exp(-mu * r.times) + hold + 1e-9 * V[0])
    assert m["obstacle_touches"] == 0 and m["time_to_capture"] is not None


def test_fig1_scenario_properties() -> None:
    """The paper's picture: the straight (free) paths of agents 1 and 3 cross the circle; with the
    obstacle every agent bends around it on its own side and ends in the configuration."""
    free = simulate(scenario.load(FREE))
    r = simulate(scenario.load(OBSTACLE))
    centers, radii = np.array([[-6.0, 0.0]]), np.array([1.5])
    through = segment_clearance(free.states, centers, radii).min(axis=(0, 2))
    assert through[0] < 0 and through[2] < 0
    m = metrics.compute(r)
    assert m["min_obstacle_clearance"] > 1.0
    assert m["side_switches"] == 0
    beside = np.abs(r.states[:, :, 0] + 6.0) <= 1.5  # abreast of the obstacle
    y = r.states[:, :, 1]
    assert np.all(y[:, :2][beside[:, :2]] > 1.5) and np.all(y[:, 2:][beside[:, 2:]] < -1.5)
    assert m["formation_error_final"] < 1e-4
    assert m["time_to_capture"] is not None and m["time_to_capture"] < 10.0
    assert m["lyapunov_increases"] == 0
    mf = metrics.compute(free)
    assert mf["min_obstacle_clearance"] is None and mf["side_switches"] == 0


def test_metrics_from_a_saved_result(tmp_path: object) -> None:
    from pathlib import Path

    r = simulate(scenario.load(OBSTACLE, ["duration=3.0"]))
    d = Path(str(tmp_path))
    r.save(d)
    assert metrics.compute(Result.load(d)) == metrics.compute(r)


# -- what the theory does not guarantee ---------------------------------------------------------------
def test_counterexample_touches_in_continuous_time() -> None:
    """Agent 4 starts north of D, follows 2 and 3 (south) across D and meets the circle from the
    south with its sign set for the north: swept into the circle, at every step size. V still decays."""
    from flotilla.reproduce.elkamel2009 import COUNTEREXAMPLE

    law = make_law(scenario.load(OBSTACLE))
    q0 = np.array([COUNTEREXAMPLE])
    for dt in (0.001, 0.0005):
        traj = law.rollout(q0, 4.0, dt)
        clear = segment_clearance(traj, law.centers, law.radii)[:, 0, :, 0]
        assert clear.min(axis=0)[3] < -0.5
        assert np.all(clear.min(axis=0)[:3] > 0)
        p = lyapunov_weights(law.M)
        e = law.errors(0.0, traj)  # fixed target
        first = np.einsum("kbid,kbid,i->kb", e[:-1], np.diff(e, axis=0), p)
        assert np.all(first <= 1e-9)


def test_random_layouts_touch_rate() -> None:
    """300 seeded layouts with the obstacle between the agents and the target.

    The paper claims no agent ever touches; it does not follow from the theory, and we measure
    RECORDED_TOUCHES. What the theory does guarantee holds on every layout: ∇V·u ≤ 0 at every
    sample, V(t) ≤ V(0) e^(−μt) (plus the sample-and-hold allowance), and capture.
    """
    law = make_law(scenario.load(OBSTACLE))
    starts = random_starts(law, np.random.default_rng(2009), 300, "behind")
    res = sweep(law, starts, 20.0, 0.01)
    touched = int(res.touched.sum())
    print(
        f"\nrandom layouts: {touched}/300 touch an obstacle "
        f"({int(res.touched_fine.sum())} with a 10x smaller step)"
    )
    assert abs(touched - RECORDED_TOUCHES) <= 2
    assert np.all(res.lyapunov_increases == 0)
    assert np.all(res.bound_violations == 0)
    assert np.all(np.isfinite(res.capture_time)) and res.final_error.max() < 1e-3


# -- validation: one line, exit 2 --------------------------------------------------------------------
@pytest.mark.parametrize(
    ("overrides", "expect"),
    [
        (
            ['controller.consensus.neighbors.1=["2"]'],
            "no directed spanning tree rooted at the target: '1', '2' get",
        ),
        (["controller.consensus.neighbors.4=[]"], "'4' gets no information"),
        (['controller.consensus.neighbors.2=["7"]'], "'7' is neither a vehicle nor 'target'"),
        (['controller.consensus.neighbors.2=["2"]'], "cannot listen to itself"),
        (["controller.consensus.configuration.3=[-6.0, -0.5]"], "desired place of vehicle '3'"),
        (["vehicles.0.position=[-6.0, 0.2]"], "vehicle '1' starts inside obstacles[0]"),
        (["target.velocity=[-1.0, 0.0]"], "enters, at t ="),
        (["target.position=[-6.0, 0.5]"], "the target starts inside obstacles[0]"),
        (
            ["obstacles=[{shape='box', center=[-6.0, 0.0], size=[1.0, 1.0]}]"],
            "obstacles[0].shape: the consensus family avoids circles only",
        ),
        (["model.type=double_integrator"], "single_integrator"),
        (["controller.u_max=2.0"], "speed_max"),
        (["vehicles.1.leader=1"], "formation.phases[0].offsets.2"),  # the generic check is first
        (["controller.consensus.side_line=left"], "controller.consensus.side_line"),
    ],
)
def test_bad_scenarios_one_line_exit_2(
    overrides: list[str], expect: str, capsys: pytest.CaptureFixture[str], tmp_path: object
) -> None:
    args = ["run", OBSTACLE, "--out", str(tmp_path), "-q"]
    for o in overrides:
        args += ["--set", o]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("flotilla: error: ")
    assert expect in err


def test_consensus_keys_rejected_elsewhere() -> None:
    data = scenario.read_dict("wang2011-sim1-relative")
    data["target"] = {"position": [0.0]}
    with pytest.raises(ScenarioError, match="target"):
        scenario.from_dict(data)


def test_missing_consensus_table() -> None:
    data = scenario.read_dict(OBSTACLE)
    del data["controller"]["consensus"]
    with pytest.raises(ScenarioError, match=r"controller\.consensus"):
        scenario.from_dict(data)
    data = scenario.read_dict(OBSTACLE)
    del data["controller"]["consensus"]["configuration"]["2"]
    with pytest.raises(ScenarioError, match=r"configuration\.2"):
        scenario.from_dict(data)


def test_consensus_keys_are_documented() -> None:
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text()
    for model, keys in (
        (scenario.ConsensusSpec, scenario.ConsensusSpec.model_fields),
        (scenario.TargetSpec, scenario.TargetSpec.model_fields),
        (scenario.ControllerSpec, ["consensus"]),
        (scenario.Scenario, ["target"]),
    ):
        for key in keys:
            documented = f"`{key}`" in doc or f"`[{key}" in doc
            assert documented, f"{model.__name__}.{key} is not documented"
    for key in ("min_obstacle_clearance", "side_switches", "lyapunov_increases", "time_to_capture"):
        assert f"`{key}`" in doc
