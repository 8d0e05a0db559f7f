"""The kamel2015 scenarios end to end: validation, no collisions, formations, metrics, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flotilla import metrics, scenario
from flotilla.build import simulate
from flotilla.cli import main
from flotilla.families.wheeled import follower_distances, obstacle_clearance
from flotilla.reproduce.kamel2015 import ELLIPSE_MIXED, NOISE_STD
from flotilla.sim.result import Result

NAMES = (
    "kamel2015-tracking",
    "kamel2015-triangle",
    "kamel2015-obstacles",
    "kamel2015-ellipse",
    "kamel2015-tracking-nmpc",
)


def test_the_five_scenarios_are_built_in() -> None:
    assert set(NAMES) <= set(scenario.builtin_names())


#: the reproduction's robustness runs: 5 mm position noise, seed 1
NOISY = [f"sensors.absolute_position_std={NOISE_STD}", "seed=1"]


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("kamel2015-obstacles", []),
        ("kamel2015-ellipse", []),
        ("kamel2015-ellipse", [ELLIPSE_MIXED]),
        ("kamel2015-obstacles", NOISY),
        ("kamel2015-ellipse", NOISY),
        ("kamel2015-ellipse", [ELLIPSE_MIXED, *NOISY]),
    ],
)
def test_no_collision_in_the_obstacle_scenarios(name: str, overrides: list[str]) -> None:
    r = simulate(scenario.load(name, overrides))
    m = metrics.compute(r)
    assert m["collisions"] == 0
    assert m["min_obstacle_clearance"] > 0.05
    cl = obstacle_clearance(r)
    assert (cl > 0).all()
    # independent of the metric: every logged body centre is outside every box/circle by the radius
    for ob in r.meta["obstacles"]:
        P = r.states[:, :, :2] - np.asarray(ob["center"])
        if ob["shape"] == "box":
            q = np.abs(P) - 0.5 * np.asarray(ob["size"])
            d = np.linalg.norm(np.maximum(q, 0), axis=2) + np.minimum(q.max(axis=2), 0)
        else:
            d = np.linalg.norm(P, axis=2) - ob["radius"]
        assert d.min() > r.meta["body_radius"]
    assert m["fallbacks"] == 0
    # the formation is kept once past the obstacles (followers within 1 m of their places)
    assert m["formation_error_rms_settled"] < 1.0


def test_the_triangle_holds_around_the_leader(tmp_path: Path) -> None:
    sc = scenario.load("kamel2015-triangle")
    r = simulate(sc)
    d = follower_distances(r)
    late = r.times >= 12.0
    np.testing.assert_allclose(d[late], 0.5, atol=1e-4)
    m = metrics.compute(r)
    assert m["formation_distance_min_settled"] == pytest.approx(0.5, abs=1e-4)
    assert m["formation_distance_max_settled"] == pytest.approx(0.5, abs=1e-4)
    assert m["tracking_error_rms_settled"] < 1e-5
    # the metrics come from a saved Result alone
    r.save(tmp_path)
    m2 = metrics.compute(Result.load(tmp_path))
    for key in (
        "formation_distance_min",
        "formation_distance_max",
        "tracking_error_rms",
        "collisions",
    ):
        assert m2[key] == m[key]


def test_tracking_metrics_and_fl_beats_the_slides_weights() -> None:
    ours = metrics.compute(simulate(scenario.load("kamel2015-tracking")))
    slides = metrics.compute(
        simulate(
            scenario.load(
                "kamel2015-tracking",
                [
                    "controller.fblin.Q=[0.05, 0.05, 0.005, 0.005]",
                    "controller.fblin.R=[20.0, 20.0]",
                ],
            )
        )
    )
    assert ours["tracking_error_max_settled"] < 3e-3
    assert ours["min_obstacle_clearance"] is None and ours["collisions"] == 0
    assert slides["tracking_error_rms"] > 100 * ours["tracking_error_rms_settled"]


@pytest.mark.parametrize(
    "overrides, key",
    [
        (["controller.fblin.control_horizon=9"], "controller.fblin.control_horizon"),
        (
            ["controller.fblin.terminal=set", "controller.fblin.solver=daqp"],
            "controller.fblin.solver",
        ),
        (["controller.fblin.Q=[1.0, 1.0]"], "controller.fblin.Q"),
        (["controller.fblin.R=[0.0, 1.0]"], "controller.fblin.R"),
        (["controller.horizon=1.0"], "controller.horizon"),
        (["controller.type=drhc"], "controller.horizon"),
        (["model.dimension=1"], "vehicles[0].position"),
        (["leaders.1.path.radius=-1.0"], "leaders.1.path"),
        (["leaders.1.path.rate=0.0"], "leaders.1.path.rate"),
        (["vehicles.0.velocity=[1.0, 0.0]"], "vehicles[0].velocity"),
        (["controller.apf.d_min=3.0"], "controller.apf.d_min"),
        (["sim.schedule=sequential"], "sim.schedule"),
        (["controller.type=nmpc"], "controller.fblin"),
        (["controller.fblin.drive=backwards"], "controller.fblin.drive"),
    ],
)
def test_bad_input_names_the_key_and_exits_2(overrides: list[str], key: str, capsys) -> None:
    base = "kamel2015-triangle" if "nmpc" in " ".join(overrides) else "kamel2015-obstacles"
    if "path" in " ".join(overrides):
        base = "kamel2015-triangle"
    with pytest.raises(scenario.ScenarioError) as exc:
        scenario.load(base, overrides)
    assert exc.value.key.startswith(key)
    args = ["run", base, "-q", "--no-figures", "--out", "/nonexistent"]
    for o in overrides:
        args += ["--set", o]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("flotilla: error:")


def test_family_keys_are_rejected_elsewhere() -> None:
    with pytest.raises(scenario.ScenarioError) as exc:
        scenario.load("wang2011-sim1-relative", ["vehicles.0.heading=1.0"])
    assert exc.value.key == "vehicles[0].heading"
    with pytest.raises(scenario.ScenarioError) as exc:
        scenario.load("wang2011-sim1-relative", ["model.type=unicycle"])
    assert exc.value.key == "model.type"
    with pytest.raises(scenario.ScenarioError) as exc:
        scenario.load("kamel2015-tracking-nmpc", ["vehicles.0.leader=1"])
    assert exc.value.key.startswith("vehicles[0].leader")


def test_spline_reference_runs(tmp_path: Path) -> None:
    d = scenario.read_dict("kamel2015-tracking")
    d["leaders"]["1"]["path"] = {
        "type": "spline",
        "waypoints": [[0.0, 1.0, 0.7], [4.0, 2.0, 1.5], [8.0, 3.0, 0.5], [12.0, 4.0, 1.0]],
    }
    d["duration"] = 12.0
    m = metrics.compute(simulate(scenario.from_dict(d)))
    assert m["tracking_error_max_settled"] < 0.02
    d["duration"] = 13.0
    with pytest.raises(scenario.ScenarioError):
        scenario.from_dict(d)


def test_bench_records(tmp_path: Path) -> None:
    f = tmp_path / "b.json"
    assert main(["bench", "wheeled", "--quick", "--json", str(f), "-q"]) == 0
    recs = {(r["name"], r["metric"], r["unit"]) for r in json.loads(f.read_text())}
    for name in ("fblin_mpc.step", "nmpc.step"):
        for metric in ("median", "p95"):
            assert (name, metric, "us") in recs


@pytest.mark.slow
def test_reproduce_kamel2015(tmp_path: Path) -> None:
    from flotilla.reproduce import get

    # the report's shape from 12 s runs; the full runs' keep-out, noisy ones too, is checked above
    get("kamel2015").reproduce(tmp_path, progress=False, seeds=1, bench=False, duration=12.0)
    report = (tmp_path / "report.md").read_text()
    assert "FL + linear MPC vs NMPC" in report
    summary = json.loads((tmp_path / "summary.json").read_text())
    for label in (
        "tracking",
        "tracking-nmpc",
        "triangle",
        "obstacles",
        "ellipse-equal",
        "ellipse-mixed",
    ):
        assert label in summary
    for label in ("obstacles", "ellipse-equal", "ellipse-mixed", "obstacles-noise-1"):
        assert summary[label]["collisions"] == 0
    for fig in ("tracking_xy.png", "triangle_xy.png", "obstacles_xy.png", "ellipse_xy.png"):
        assert (tmp_path / fig).stat().st_size > 1000
