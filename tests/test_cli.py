"""The command line and scenario validation: every bad input is one line and exit 2."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from flotilla import bench, scenario
from flotilla.cli import main
from flotilla.sim.result import Result

ROOT = Path(__file__).resolve().parents[1]
BASE = "wang2011-sim1-relative"

BAD = [
    (["--set", "controller.update_period=-0.2"], "controller.update_period"),
    (["--set", "controller.horizon=0.1"], "controller.horizon"),
    (["--set", "controller.horizon=0.5"], "controller.horizon"),  # not a multiple of 0.2
    (["--set", "vehicles.1.leader=9"], "vehicles[1].leader"),
    (["--set", "vehicles.0.leader=3"], "cycle"),
    (["--set", "vehicles.0.position=[1.0, 2.0]"], "vehicles[0].position"),
    (["--set", "controller.Q=[1.0]"], "controller.Q"),
    (["--set", "controller.colour=1"], "controller.colour: unknown key"),
    (["--set", "duration=ten"], "duration"),
    (["--set", "controller.kappa=0"], "controller.kappa"),
    (["--set", "controller.model=relativ"], "controller.model"),
    (["--set", "formation.phases.0.offsets={}"], "formation.phases[0].offsets.2"),
    (
        ["--set", "controller.terminal_set=1.0", "--set", "controller.solver=daqp"],
        "controller.solver",
    ),
    (["--set", "sim.plant_step=0.03"], "sim.plant_step"),
    (["--set", "seed=-1"], "seed"),
]


@pytest.mark.parametrize(("args", "expected"), BAD)
def test_bad_input_gives_one_line_and_exit_2(
    args: list[str], expected: str, capsys, tmp_path: Path
) -> None:
    code = main(["run", BASE, "--out", str(tmp_path / "o"), *args])
    err = capsys.readouterr().err
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("flotilla: error: ")
    assert expected in lines[0]
    assert "Traceback" not in err
    assert not (tmp_path / "o").exists(), "nothing is written for a rejected scenario"


def test_missing_required_key(tmp_path: Path, capsys) -> None:
    text = (ROOT / "src/flotilla/scenarios" / f"{BASE}.toml").read_text()
    bad = tmp_path / "s.toml"
    bad.write_text(text.replace("update_period = 0.2\n", ""))
    assert main(["run", str(bad)]) == 2
    assert "controller.update_period: required key is missing" in capsys.readouterr().err


def test_unknown_scenario_and_bad_toml(tmp_path: Path, capsys) -> None:
    assert main(["run", "no-such-scenario"]) == 2
    assert "no built-in scenario or file" in capsys.readouterr().err
    f = tmp_path / "x.toml"
    f.write_text("duration = = 3")
    assert main(["run", str(f)]) == 2
    assert "not valid TOML" in capsys.readouterr().err


def test_list_names_every_builtin(capsys) -> None:
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for name in (
        "wang2011-sim1-relative",
        "wang2011-sim1-absolute",
        "wang2011-sim2-relative",
        "wang2011-sim2-absolute",
    ):
        assert name in out


@pytest.mark.parametrize("name", scenario.builtin_names())
def test_run_every_builtin(name: str, tmp_path: Path) -> None:
    out = tmp_path / name
    assert (
        main(["run", name, "--out", str(out), "-q", "--set", "duration=1.0", "--no-figures"]) == 0
    )
    m = json.loads((out / "metrics.json").read_text())
    for key in (
        "formation_error_final",
        "formation_error_rms",
        "cost_mean",
        "solve_time_ms",
        "solves",
        "infeasible",
        "fallbacks",
        "lyapunov_increases",
        "compat_violations",
        "min_pair_distance",
    ):
        if key == "lyapunov_increases" and scenario.load(name).controller.type in ("fblin_mpc", "nmpc"):
            continue  # the wheeled theorem holds on the nominal model only: not counted on the plant
        assert key in m, key
    assert set(m["solve_time_ms"]) == set(m["update_time_ms"]) == {"median", "p95", "max", "total"}


def test_run_writes_complete_folder_and_repeats_from_resolved_scenario(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    assert (
        main(
            [
                "run",
                "wang2011-sim2-relative",
                "--out",
                str(a),
                "-q",
                "--seed",
                "3",
                "--set",
                "duration=3.0",
            ]
        )
        == 0
    )
    for f in (
        "scenario.toml",
        "metrics.json",
        "trajectory.csv",
        "updates.csv",
        "positions.png",
        "formation_error.png",
    ):
        assert (a / f).stat().st_size > 0, f
    with open(a / "trajectory.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["t", "vehicle", "x", "vx", "u_ax"]
    assert len(rows) == 3 * (3.0 / 0.02 + 1)
    assert main(["run", str(a / "scenario.toml"), "--out", str(b), "-q", "--no-figures"]) == 0
    ra, rb = Result.load(a), Result.load(b)
    np.testing.assert_array_equal(ra.states, rb.states)


def test_user_scenario_written_from_the_docs(tmp_path: Path) -> None:
    """The complete example in docs/scenarios.md runs as written."""
    doc = (ROOT / "docs" / "scenarios.md").read_text()
    block = doc.split("## A complete example")[1].split("```toml\n")[1].split("```")[0]
    f = tmp_path / "mine.toml"
    f.write_text(block)
    assert main(["run", str(f), "--out", str(tmp_path / "o"), "-q", "--no-figures"]) == 0
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["formation_error_final"] < 0.1


def test_documented_keys_cover_the_schema() -> None:
    """Every key of the scenario schema appears in docs/scenarios.md."""
    doc = (ROOT / "docs" / "scenarios.md").read_text()
    for model in (
        scenario.Scenario,
        scenario.ControllerSpec,
        scenario.SensorSpec,
        scenario.SimSpec,
        scenario.VehicleSpec,
        scenario.PhaseSpec,
        scenario.LeaderSpec,
        scenario.ModelSpec,
        scenario.ObstacleSpec,
    ):
        for key in model.model_fields:
            documented = f"`{key}`" in doc or f"`[{key}" in doc or f"`[[{key}" in doc
            assert documented, f"{model.__name__}.{key} is not documented"


def test_reproduce_wang2011_small(tmp_path: Path) -> None:
    assert main(["reproduce", "wang2011", "--out", str(tmp_path), "--seeds", "2", "-q"]) == 0
    report = (tmp_path / "report.md").read_text()
    assert "| quantity | paper | ours | note |" in report
    summary = json.loads((tmp_path / "summary.json").read_text())
    for name in (
        "wang2011-sim1-relative",
        "wang2011-sim1-absolute",
        "wang2011-sim2-relative",
        "wang2011-sim2-absolute",
    ):
        assert name in summary
    assert len(summary["wang2011-sim2-relative"]["seeds"]) == 2
    for fig in (
        "fig1_trajectories.png",
        "fig2_relative_positions.png",
        "fig3_computation_time.png",
        "fig4_relative_positions_noise.png",
        "fig5_optimal_cost.png",
    ):
        assert (tmp_path / fig).stat().st_size > 1000


def test_bench_smoke_writes_records(tmp_path: Path, capsys) -> None:
    f = tmp_path / "b.json"
    assert main(["bench", "drhc", "--quick", "--json", str(f), "-q"]) == 0
    recs = json.loads(f.read_text())
    names = {(r["name"], r["metric"], r["unit"]) for r in recs}
    assert ("drhc.relative.local_solve", "median", "us") in names
    assert ("drhc.absolute.local_solve", "p95", "us") in names
    assert ("drhc.sim1.relative.controller_total", "total", "ms") in names
    assert not bench.duplicates([bench.Record(**r) for r in recs])  # each figure once
    assert all(set(r) == {"name", "metric", "value", "unit"} for r in recs)
    assert main(["bench", "nope"]) == 2


def test_help_on_every_command(capsys) -> None:
    for cmd in ([], ["run"], ["list"], ["reproduce"], ["bench"]):
        with pytest.raises(SystemExit) as exc:
            main([*cmd, "--help"])
        assert exc.value.code == 0
    assert "usage: flotilla" in capsys.readouterr().out


def test_examples_folder_runs(tmp_path: Path) -> None:
    for f in (ROOT / "examples").glob("*.toml"):
        shutil.copy(f, tmp_path / f.name)
        assert (
            main(
                [
                    "run",
                    str(tmp_path / f.name),
                    "--out",
                    str(tmp_path / f.stem),
                    "-q",
                    "--no-figures",
                ]
            )
            == 0
        )


def test_bench_perf_suites_smoke(monkeypatch: pytest.MonkeyPatch) -> None:
    """Tiny versions of the scale, peers and centralized suites (no timing asserted)."""
    from flotilla.bench import perf

    monkeypatch.setattr(perf, "_peak_rss_mb", lambda count, duration: 1.0)
    recs = perf.centralized(True)
    assert {r.name for r in recs} >= {"centralized.n10.update", "distributed.n10.update"}
    recs = perf.peers(True)
    gaps = {r.name: r.value for r in recs if r.metric == "max_input_gap"}
    assert gaps["peer.flotilla-casadi.local_solve"] < 1e-5  # every peer solves the same problem
    assert gaps["peer.casadi-ipopt.local_solve"] < 1e-4
    assert gaps["peer.do-mpc.local_solve"] < 1e-4
