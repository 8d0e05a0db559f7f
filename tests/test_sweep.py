"""``flotilla sweep``: grid × seeds, resumable, one table; the local pool and a local Ray."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from flotilla import sweep
from flotilla.cli import main
from flotilla.errors import ScenarioError

BASE = "wang2011-sim1-relative"
SHORT = ["duration=2.0"]


def table(path: Path) -> list[dict[str, str]]:
    with open(path / "results.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def test_grid_parsing_and_the_cartesian_product() -> None:
    assert sweep.split_values("0,0.25") == ["0", "0.25"]
    assert sweep.split_values('"a,b",[1, 2]') == ['"a,b"', "[1, 2]"]
    grid = sweep.parse_grid(["network.loss=0,0.25,0.5", "controller.model=relative,absolute"])
    jobs = sweep.jobs(BASE, grid, seeds=2, base=SHORT)
    assert len(jobs) == 3 * 2 * 2
    assert len({j.id for j in jobs}) == len(jobs)
    assert jobs[0].params == {"network.loss": 0, "controller.model": "relative", "seed": 0}
    with pytest.raises(ScenarioError):
        sweep.parse_grid(["network.loss"])
    with pytest.raises(ScenarioError) as e:  # a bad value stops the sweep before it runs
        sweep.jobs(BASE, sweep.parse_grid(["network.loss=0.1,1.5"]))
    assert e.value.key == "network.loss"


def test_interrupted_and_resumed_sweep_gives_the_same_table(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    grid = sweep.parse_grid(["network.loss=0,0.3", "network.delay=0,0.3"])
    jobs = sweep.jobs(
        BASE, grid, seeds=2, base=["duration=3.0", "sensors.relative_position_std=0.05"]
    )
    whole = sweep.run_sweep(jobs, tmp_path / "whole", workers=2, progress=False)
    # interrupt after three runs are kept (Ctrl-C in the parent while the pool works)
    saved: list[str] = []
    real_save = sweep.Store.save

    def save_then_interrupt(self: sweep.Store, record: dict) -> None:
        real_save(self, record)
        saved.append(record["id"])
        if len(saved) == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(sweep.Store, "save", save_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(jobs, tmp_path / "resumed", workers=2, progress=False)
    kept = sweep.Store(tmp_path / "resumed").done()
    assert kept == set(saved) and 0 < len(kept) < len(jobs)  # no finished run lost
    monkeypatch.setattr(sweep.Store, "save", real_save)
    ran: list[str] = []
    real_run = sweep.run_job
    monkeypatch.setattr(sweep, "run_job", lambda j: ran.append(j.id) or real_run(j))
    sweep.run_sweep(jobs, tmp_path / "resumed", workers=1, progress=False)
    assert not set(ran) & kept  # finished runs are skipped
    assert table(tmp_path / "resumed") == table(whole.parent)
    assert len(table(whole.parent)) == len(jobs)
    assert (whole.parent / "summary.png").stat().st_size > 0


def test_cli_sweep_table_has_one_row_per_run_and_metrics_as_columns(tmp_path: Path) -> None:
    args = ["sweep", BASE, "--grid", "network.loss=0,0.4", "--seeds", "2", "--set", "duration=2.0"]
    assert main([*args, "--out", str(tmp_path), "-q", "--workers", "2"]) == 0
    rows = table(tmp_path)
    assert len(rows) == 4
    assert {
        "network.loss",
        "seed",
        "formation_error_rms",
        "network.dropped",
        "faults.stale_assumed",
    } <= set(rows[0])
    lossy = [r for r in rows if r["network.loss"] == "0.4"]
    assert all(int(r["network.dropped"]) > 0 for r in lossy)
    assert (
        main(["sweep", BASE, "--grid", "network.loss=2", "--out", str(tmp_path / "x"), "-q"]) == 2
    )


def test_ray_executor_runs_a_tiny_sweep_on_a_local_ray(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    jobs = sweep.jobs(BASE, sweep.parse_grid(["network.loss=0,0.3"]), base=SHORT)
    sweep.run_sweep(jobs, tmp_path / "ray", executor="ray", workers=1, progress=False, figure=False)
    sweep.run_sweep(jobs, tmp_path / "local", workers=1, progress=False, figure=False)
    assert table(tmp_path / "ray") == table(tmp_path / "local")
    assert len(table(tmp_path / "ray")) == 2


def test_reproduce_network_study_small(tmp_path: Path) -> None:
    assert main(["reproduce", "network", "--out", str(tmp_path), "--seeds", "1", "-q"]) == 0
    report = (tmp_path / "report.md").read_text()
    assert "## Against loss" in report and "## Against delay" in report
    s = __import__("json").loads((tmp_path / "summary.json").read_text())
    rel = s["loss"]["relative"]
    assert rel["0.5"]["network.stale_uses"]["mean"] > rel["0.0"]["network.stale_uses"]["mean"] == 0
    assert (tmp_path / "network_faults.png").stat().st_size > 0


def test_the_grid_table_is_mean_and_sd_over_seeds_of_results_csv(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import numpy as np

    out = tmp_path / "g"
    args = ["sweep", BASE, "--grid", "network.loss=0,0.5", "--seeds", "3", "--set", "duration=1.0",
            "--out", str(out), "--no-figures", "--show", "formation_error_rms,network.dropped"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    md = (out / "results.md").read_text()
    assert md in printed
    with (out / "results.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    lines = [ln for ln in md.splitlines()[2:] if ln.strip()]
    assert len(lines) == 2  # one row per grid point
    for ln, loss in zip(lines, ("0", "0.5")):
        cells = [c.strip() for c in ln.strip("|").split("|")]
        sel = [r for r in rows if r["network.loss"] == loss]
        assert cells[:2] == [loss, "3"]
        for cell, key in zip(cells[2:], ("formation_error_rms", "network.dropped")):
            v = np.array([float(r[key]) for r in sel])  # (results.csv keeps 10 digits)
            mean, sd = (float(x) for x in cell.split(" ± "))
            assert mean == pytest.approx(v.mean(), rel=1e-3, abs=1e-12)
            assert sd == pytest.approx(v.std(ddof=1), rel=0.05, abs=1e-9)
    # the default columns are the family's headline metrics, those the runs have
    assert main([*args[:-2]]) == 0
    head = (out / "results.md").read_text().splitlines()[0]
    assert [c.strip() for c in head.strip("|").split("|")] == [
        "network.loss", "runs", "formation_error_final", "place_error_final", "vehicle_collisions", "fallbacks"]
    capsys.readouterr()
    assert main([*args[:-1], "no_such_metric"]) == 2
    assert "--show: no metric 'no_such_metric'" in capsys.readouterr().err
