"""`flotilla reproduce elkamel2009` end to end (few random layouts, to stay quick)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flotilla.cli import main


def test_reproduce_writes_report_and_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "elk"
    assert main(["reproduce", "elkamel2009", "--out", str(out), "--seeds", "10", "-q"]) == 0
    report = (out / "report.md").read_text()
    summary = json.loads((out / "summary.json").read_text())
    for name in ("elkamel2009-free", "elkamel2009-obstacle"):
        m = summary[name]
        for key in (
            "formation_error_final",
            "min_obstacle_clearance",
            "side_switches",
            "lyapunov_increases",
            "time_to_capture",
        ):
            assert key in m
        assert json.loads((out / "runs" / name / "metrics.json").read_text()) == m
    assert summary["elkamel2009-free"]["min_obstacle_clearance"] is None
    assert summary["elkamel2009-obstacle"]["min_obstacle_clearance"] > 0
    assert summary["random_layouts"]["behind/target"]["layouts"] == 10
    for fig in ("fig1_trajectories.png", "fig2_lyapunov.png", "fig3_obstacle_distance.png"):
        assert (out / fig).stat().st_size > 10_000
        assert fig in report
    assert "The paper gives no numbers" in report
