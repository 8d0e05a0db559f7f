"""Batched local solves equal per-vehicle DAQP solutions."""

from __future__ import annotations

import numpy as np
import pytest

from flotilla import build, metrics, scenario
from flotilla.control.drhc.batched import BatchedDRHC
from flotilla.formation.generate import generate_fleet
from flotilla.solvers import QP, make_solver
from flotilla.solvers.batched_box import BatchedBoxQP


def _daqp(H: np.ndarray, f: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    s = make_solver("daqp")
    s.setup(QP(H, f, lb, ub))
    return s.solve().x


@pytest.mark.parametrize("dimension", [1, 2])
def test_batched_box_qp_equals_daqp_on_drhc_problems(
    dimension: int, rng: np.random.Generator
) -> None:
    """Random DRHC local problems with active input bounds and compatibility boxes."""
    phases = "formation.phases=[{start=0.0}]"
    sc = scenario.load("scale", [f"model.dimension={dimension}", "vehicles.count=4", phases])
    ctrl = build.build(sc).simulator.controllers[1]
    H = ctrl.problem.H
    B, n = 300, H.shape[0]
    f = rng.normal(size=(B, n)) * 20
    assumed = np.clip(rng.normal(size=(B, n)), -2.5, 2.5)
    lb = np.maximum(-3.0, assumed - 0.4)  # u_max = 3 and a compatibility box of half-width 0.4
    ub = np.minimum(3.0, assumed + 0.4)
    sol = BatchedBoxQP(H, threads=2, min_chunk=50).solve(f, lb, ub)
    active = np.mean((sol.x <= lb + 1e-9) | (sol.x >= ub - 1e-9))
    assert active > 0.3, "instances should have many active constraints"
    for b in range(B):
        np.testing.assert_allclose(sol.x[b], _daqp(H, f[b], lb[b], ub[b]), atol=1e-6)


def test_batched_box_qp_falls_back_exactly_on_hard_problems(rng: np.random.Generator) -> None:
    """A random dense Hessian can make the active-set iteration cycle: DAQP takes over, same answer."""
    n, B = 8, 60
    M = rng.normal(size=(n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    f = 3 * rng.normal(size=(B, n))
    lb, ub = -0.5 * np.ones((B, n)), 0.5 * np.ones((B, n))
    sol = BatchedBoxQP(H, max_iter=5).solve(f, lb, ub)
    for b in range(B):
        np.testing.assert_allclose(sol.x[b], _daqp(H, f[b], lb[b], ub[b]), atol=1e-6)


def test_block_diagonal_hessian_is_split() -> None:
    H = np.kron(np.eye(3), np.array([[2.0, 1.0], [1.0, 2.0]]))
    assert len(BatchedBoxQP(H).blocks) == 3


@pytest.mark.parametrize(
    "extra",
    [
        [],
        ['controller.padding="terminal"', 'controller.terminal_cost="riccati"'],
        ['controller.model="absolute"', "controller.kappa=5.0"],
        [
            'vehicles.topology="tree"',
            "model.dimension=2",
            'vehicles.shape="v"',
            'formation.phases=[{start=0.0, leader_velocity={"0"=[1.0,0.5]}}]',
        ],
    ],
)
def test_batched_run_equals_per_vehicle_run(extra: list[str]) -> None:
    paper = ['controller.topology="predecessor"', 'controller.input_reference="none"']
    base = ["vehicles.count=80", "duration=3.0", *paper, *extra]
    runs = {}
    for batch in ("never", "always"):
        sc = scenario.load("scale", [*base, f'controller.batch="{batch}"'])
        b = build.build(sc)
        assert any(isinstance(c, BatchedDRHC) for c in b.simulator.controllers) == (
            batch == "always"
        )
        runs[batch] = b.simulator.run()
    np.testing.assert_allclose(runs["always"].plans, runs["never"].plans, atol=1e-6)
    np.testing.assert_allclose(runs["always"].states, runs["never"].states, atol=1e-6)
    ma, mn = metrics.compute(runs["always"]), metrics.compute(runs["never"])
    assert ma["solves"] == mn["solves"]
    assert ma["cost_mean"] == pytest.approx(mn["cost_mean"], rel=1e-8)
    assert ma["compat_violations"] == mn["compat_violations"] == 0


def test_sequential_schedule_is_never_batched() -> None:
    """One vehicle per update: a batch would make the whole fleet one 'vehicle' of the schedule."""
    ctrls = build.build(
        scenario.load("scale", ["vehicles.count=200", 'sim.schedule="sequential"'])
    ).simulator.controllers
    assert not any(isinstance(c, BatchedDRHC) for c in ctrls)


def test_auto_picks_the_batched_path_for_large_fleets() -> None:
    small = build.build(scenario.load("scale", ["vehicles.count=5"])).simulator.controllers
    large = build.build(scenario.load("scale", ["vehicles.count=200"])).simulator.controllers
    assert not any(isinstance(c, BatchedDRHC) for c in small)
    assert any(isinstance(c, BatchedDRHC) for c in large)


def test_generated_fleet_offsets_and_topologies() -> None:
    f = generate_fleet(6, topology="tree", branching=2, shape="line", dimension=1, spacing=2.0)
    assert f.leaders == [None, "0", "0", "1", "1", "2", "2"]
    np.testing.assert_allclose(f.offset(3), [-4.0])  # place -6 minus its leader's place -2
    g = generate_fleet(5, shape="v", dimension=2, jitter=0.1, seed=3)
    h = generate_fleet(5, shape="v", dimension=2, jitter=0.1, seed=3)
    np.testing.assert_array_equal(g.positions, h.positions)


def test_scale_scenario_keeps_the_generator_in_the_resolved_file() -> None:
    sc = scenario.load("scale", ["vehicles.count=1000"])
    text = sc.to_toml()
    assert "count = 1000" in text and len(text) < 5000
    again = scenario.from_dict(__import__("tomllib").loads(text))
    assert len(again.vehicles) == 1001


def test_sparse_centralized_equals_condensed_centralized() -> None:
    from flotilla.control.base import Inbox, Observation
    from flotilla.control.drhc.centralized import CentralizedMPC, SparseCentralizedMPC
    from flotilla.families.drhc import drhc_settings

    for extra in ([], ['controller.terminal_cost="riccati"', "controller.u_max=0.5"]):
        sc = scenario.load("scale", ["vehicles.count=6", 'vehicles.topology="tree"', *extra])
        run = build.build(sc)
        g, f = run.formation.graph, run.formation
        s = drhc_settings(sc)
        dense = CentralizedMPC(g, run.model, s, f.references, f.offsets, "daqp")
        sparse = SparseCentralizedMPC(g, run.model, s, f.references, f.offsets)
        obs = Observation(0.0, {v: run.simulator.x0[k] for k, v in enumerate(g.vehicles)}, {})
        a, b = dense.plan(0.0, obs, Inbox()), sparse.plan(0.0, obs, Inbox())
        np.testing.assert_allclose(b.controls, a.controls, atol=1e-5)
        assert b.cost == pytest.approx(a.cost, rel=1e-7)


def test_centralized_no_worse_than_distributed_on_a_generated_fleet() -> None:
    costs = {}
    for typ in ("drhc", "centralized"):
        sc = scenario.load(
            "scale", ["vehicles.count=30", f'controller.type="{typ}"', "duration=3.0"]
        )
        costs[typ] = metrics.compute(build.simulate(sc))["closed_loop_cost"]
    assert costs["centralized"] <= costs["drhc"]


def test_dict_path_equals_array_path() -> None:
    """``plan(observation, inbox)`` fills the same arrays as the simulator's ``plan_block``."""
    from flotilla.control.base import AssumedControl, Inbox

    sc = scenario.load(
        "scale",
        ["vehicles.count=20", 'vehicles.topology="tree"', 'controller.batch="always"',
         "controller.move_weight=0.3", 'controller.spacing="headway"', "controller.headway=0.3"],
    )
    sims = [build.build(sc).simulator for _ in range(2)]
    ca, cb = (next(c for c in s.controllers if isinstance(c, BatchedDRHC)) for s in sims)
    sim = sims[0]
    index = {v: k for k, v in enumerate(sim.vehicles)}
    req = ca.block_request()
    owners = np.array([index[v] for v in req.vehicles])
    others = np.array([index[v] for v in req.others])
    extra = [(k, np.array([-1 if v is None else index[v] for v in tg])) for k, tg in req.extra]
    _, senders = ca.block_links()
    N, m = req.assumed_shape
    rng = np.random.default_rng(4)
    x = sim.x0 + rng.normal(scale=0.3, size=sim.x0.shape)
    msgs: dict[str, AssumedControl] = {}
    for k in range(3):
        t = 0.2 * k
        obs = sim.sensors.observe(ca.vehicles[0], t, x, cb.measurements())
        inbox = Inbox(dict(msgs))
        pb = cb.plan(t, obs, inbox)
        measured = sim.sensors.observe_rows(req.kind, owners, others, x, extra)
        assumed = np.stack([inbox.assumed_controls(s, t, N, m) for s in senders])
        pa = ca.plan_block(t, np.arange(len(ca.vehicles)), measured, assumed)
        np.testing.assert_allclose(pa.controls, pb.controls, atol=1e-12)
        assert pa.cost == pytest.approx(pb.cost, rel=1e-12)
        msgs = {msg.sender: msg for msg in pb.messages}
        msgs["0"] = AssumedControl("0", t + 0.2, 0.2, rng.normal(size=(N, m)), k + 1)  # the root
        x = x + rng.normal(scale=0.05, size=x.shape)
