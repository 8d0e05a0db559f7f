"""String stability: the DRHC options, formation metrics and the link-map analysis."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flotilla import build, metrics, scenario
from flotilla.control.drhc.batched import BatchedDRHC
from flotilla.control.drhc.string_stability import (
    SCHEMES,
    analyze,
    chain_model,
    chain_step_response,
    link_model,
    measured_amplification,
    scheme_settings,
    unconstrained,
)
from flotilla.families.common import integrator_model
from flotilla.families.drhc import drhc_settings
from flotilla.formation_metrics import pair_distances, place_errors, tree_order
from flotilla.sim.result import Result


def warnings(m: dict) -> list[str]:
    """The messages of the run's warnings (flotilla.warn, as metrics.compute put them)."""
    return [w["message"] for w in m["warnings"]]

OPTIONS = {
    "predecessor-leader": ['controller.topology="predecessor-leader"', 'controller.input_reference="none"'],
    "leader-input": ['controller.topology="predecessor-leader"', 'controller.input_reference="leader"'],
    "move": ["controller.move_weight=2.0", 'controller.padding="terminal"'],
    "headway": ['controller.spacing="headway"', "controller.headway=0.4", 'controller.topology="predecessor"',
                'controller.input_reference="predecessor"'],
    "bidirectional": ['controller.topology="bidirectional"', 'controller.input_reference="predecessor"'],
    "bidirectional-tree": ['controller.topology="bidirectional"', 'vehicles.topology="tree"', "vehicles.branching=3",
                           "controller.move_weight=0.3"],
    "tree2d": [
        'vehicles.topology="tree"', "model.dimension=2", 'vehicles.shape="v"', "controller.move_weight=0.5",
        "controller.Q_leader=[2.0, 2.0, 1.0, 1.0]",
        'formation.phases=[{start=0.0, leader_velocity={"0"=[1.0,0.5]}}, {start=1.5, leader_velocity={"0"=[0.5,1.0]}}]',
    ],
}


@pytest.mark.parametrize("name", list(OPTIONS))
def test_batched_equals_per_vehicle_for_every_option(name: str) -> None:
    base = ["vehicles.count=70", "duration=3.0", *OPTIONS[name]]
    runs = {}
    for batch in ("never", "always"):
        sc = scenario.load("scale", [*base, f'controller.batch="{batch}"'])
        b = build.build(sc)
        assert any(isinstance(c, BatchedDRHC) for c in b.simulator.controllers) == (batch == "always")
        runs[batch] = b.simulator.run()
    np.testing.assert_allclose(runs["always"].plans, runs["never"].plans, rtol=0, atol=1e-9)
    np.testing.assert_allclose(runs["always"].states, runs["never"].states, rtol=0, atol=1e-9)
    ma, mn = metrics.compute(runs["always"]), metrics.compute(runs["never"])
    assert ma["cost_mean"] == pytest.approx(mn["cost_mean"], rel=1e-9)


def test_place_errors_against_the_generated_places() -> None:
    """Composed along the tree = measured directly against each vehicle's place relative to the root."""
    from flotilla.formation.generate import generate_fleet

    sc = scenario.load("scale", ["vehicles.count=12", "duration=2.0", 'vehicles.topology="tree"',
                                 "model.dimension=2", 'vehicles.shape="grid"', "vehicles.branching=3",
                                 'formation.phases=[{start=0.0, leader_velocity={"0"=[1.0,0.5]}}]'])
    r = build.simulate(sc)
    fleet = generate_fleet(12, "tree", 3, "grid", 2, sc.fleet.spacing)  # type: ignore[union-attr]
    pos = r.states[:, :, list(r.position_indices)]
    direct = pos[:, 1:] - pos[:, :1] - (fleet.places[1:] - fleet.places[0])[None]
    np.testing.assert_allclose(place_errors(r), np.linalg.norm(direct, axis=2), atol=1e-9)
    _, _, depth = tree_order(r)
    assert depth == [0, 1, 1, 1, 2, 2, 2, 2, 2, 2, 2, 2, 2]


def test_pair_distances_match_all_pairs() -> None:
    """Against every pair by brute force, with radii (0.3 m) larger than the start's spacing allows."""
    sc = scenario.load("scale", ["vehicles.count=30", "duration=3.0", "vehicles.spacing=0.55", "vehicles.jitter=0.0",
                                 'controller.topology="predecessor"', 'controller.input_reference="none"'])
    r = build.simulate(sc)
    P = r.states[:, :, list(r.position_indices)]
    D = np.linalg.norm(P[:, :, None] - P[:, None, :], axis=3)
    iu = np.triu_indices(P.shape[1], 1)
    brute = D[:, iu[0], iu[1]]
    got = pair_distances(r, [0.3] * P.shape[1])
    assert got["min_pair_distance"] == pytest.approx(brute.min(), abs=1e-12)
    assert got["collisions"] == int((brute < 0.6).any(axis=0).sum()) > 0
    assert pair_distances(r)["collisions"] == int((brute < 0.5).any(axis=0).sum())  # the run's own 0.25 m


def test_paper_scheme_is_string_unstable_and_warned() -> None:
    """Seiler, Pant & Hedrick: predecessor following with constant spacing amplifies link errors."""
    sc = scenario.load("scale", ["vehicles.count=60", "duration=20.0",
                                 'controller.topology="predecessor"', 'controller.input_reference="none"'])
    m = metrics.compute(build.simulate(sc))
    assert m["string_gain"] > 1.0
    assert any("string_gain" in w for w in warnings(m))
    default = metrics.compute(build.simulate(scenario.load("scale", ["vehicles.count=60", "duration=20.0"])))
    assert default["place_error_final"] < 0.05 < m["place_error_final"]
    assert not any("string_gain" in w for w in warnings(default))


def test_a_formation_that_drifts_as_a_whole_is_warned() -> None:
    """A bidirectional chain of 100 ends tens of metres off its places with string gain < 1."""
    sets = ["vehicles.count=100", "duration=30.0", "vehicles.spacing=1.5"]
    drift = metrics.compute(build.simulate(scenario.load("scale", [*sets, 'controller.topology="bidirectional"'])))
    holds = metrics.compute(build.simulate(scenario.load("scale", sets)))
    for m in (drift, holds):  # the generator's spacing, recovered from the states and link errors
        assert m["link_spacing"] == pytest.approx(1.5, abs=1e-6)
    assert drift["string_gain"] < 1.0 and drift["place_error_final"] > 10 * 1.5
    assert any("place_error_final" in w for w in warnings(drift))
    assert not any("place_error_final" in w for w in warnings(holds))


@pytest.mark.parametrize("name", list(SCHEMES))
def test_analysis_predicts_the_amplification_along_a_50_vehicle_chain(name: str) -> None:
    """Predicted per-link factor (spectral radius peak of the link map) within 10 % of the simulated one."""
    sets = ["vehicles.count=50", "duration=40", "vehicles.jitter=0.0", "sim.plant_step=0.2",
            "controller.compatibility=false"]
    for k, v in SCHEMES[name].items():
        sets.append(f'controller.{k}="{v}"' if isinstance(v, str) else f"controller.{k}={v}")
    sc = scenario.load("scale", sets)
    sc.controller.u_max = None  # the analysis is of the unconstrained law
    r = build.simulate(sc)
    predicted = analyze(integrator_model(sc), unconstrained(drhc_settings(sc)), n_freq=200)
    order, _, _ = tree_order(r)
    e = r.errors[:, order][:, :, list(r.position_indices)]
    l2 = np.sqrt((e**2).sum(axis=2).sum(axis=0))
    measured = measured_amplification(l2)
    assert measured is not None
    assert measured == pytest.approx(predicted["rho_peak"], rel=0.10)
    assert predicted["local_radius"] < 1.0


def test_string_options_run_the_same_under_flotilla_agents(tmp_path: Path) -> None:
    """Every follower's root-leader plan and relative state reach it across processes too."""
    sets = ["vehicles.count=4", "duration=1.6", "controller.move_weight=0.5", 'vehicles.topology="chain"']
    cmd = [sys.executable, "-m", "flotilla", "agents", "scale", "--out", str(tmp_path), "-q", "--no-figures"]
    cmd += [x for s in sets for x in ("--set", s)]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    finally:
        for d in Path("/proc").iterdir():  # leave nothing naming this folder behind
            try:
                if d.name.isdigit() and str(tmp_path) in (d / "cmdline").read_bytes().decode(errors="replace"):
                    os.kill(int(d.name), signal.SIGKILL)
            except (OSError, ProcessLookupError):
                pass
    assert p.returncode == 0, p.stderr[-2000:]
    a = Result.load(tmp_path)
    b = build.simulate(scenario.load("scale", sets))
    np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-9)


@pytest.mark.parametrize("input_reference", ["none", "predecessor"])
def test_chain_analysis_predicts_a_bidirectional_50_vehicle_chain(input_reference: str) -> None:
    """Bidirectional is no cascade: the stacked chain's transfer functions against the simulated chain.

    Predicted from ``T_b(z)`` (inverse z-transform of the place-error responses to the
    leader's speed step), measured by the QP simulation: each follower's ℓ2 place error
    and the amplification from the first follower to the last.
    """
    n = 50
    sets = [f"vehicles.count={n}", "duration=60", "vehicles.jitter=0.0", "sim.plant_step=0.2",
            "controller.compatibility=false", 'controller.topology="bidirectional"',
            f'controller.input_reference="{input_reference}"']
    sc = scenario.load("scale", sets)
    sc.controller.u_max = None  # the analysis is of the unconstrained law
    r = build.simulate(sc)
    measured = np.sqrt((place_errors(r) ** 2).sum(axis=0))
    cm = chain_model(integrator_model(sc), unconstrained(drhc_settings(sc)), n)
    y = chain_step_response(cm, [(0, np.array([1.0]))], len(r.times) - 1)
    predicted = np.sqrt((y**2).sum(axis=(0, 2)))
    assert predicted[-1] / predicted[0] == pytest.approx(measured[-1] / measured[0], rel=0.10)
    # the stacked law is exact, not an approximation: every follower to the solver's precision
    np.testing.assert_allclose(predicted, measured, rtol=0, atol=1e-6 * measured.max())
    np.testing.assert_allclose(np.abs(y[-1, :, 0]), place_errors(r)[-1], rtol=0, atol=1e-6 * measured.max())


@pytest.mark.parametrize("name", ["paper", "predecessor+move", "predecessor+input_reference"])
def test_chain_model_of_a_cascade_holds_the_link_map(name: str) -> None:
    """A predecessor chain is block triangular: its poles are the leader's and the link map's ``A``.

    (One follower: equal blocks repeated down a longer chain make the eigenvalues ill-conditioned.)
    """
    sc = scenario.load("scale", ["controller.compatibility=false"])
    settings = scheme_settings(unconstrained(drhc_settings(sc)), name)
    base = integrator_model(sc)
    lm = link_model(base, settings)
    chain = np.linalg.eigvals(chain_model(base, settings, 1).A.toarray())
    for lam in np.linalg.eigvals(lm.A):
        assert np.abs(chain - lam).min() < 1e-8 * max(1.0, abs(lam))
