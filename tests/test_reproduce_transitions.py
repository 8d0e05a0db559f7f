"""The transitions study at N = 10 with 2 seeds: its structure, and ORCA's guarantees on its trajectories.

ORCA (RVO2 through pyrvo) picks velocities under its speed cap that keep agents 2 × its radius
apart; these are checked on the trajectories it returns (independently of the study's table),
and the study's table against the runs in its summary.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyrvo")

from flotilla.collisions import pair_contacts
from flotilla.reproduce import transitions as T
from flotilla.reproduce.orca import OrcaSettings, run_orca

GRID = {"time_step": (0.05,), "time_horizon": (1.0, 2.0)}


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("transitions") / "study"
    report = T.reproduce(out, seeds=2, sizes=(10,), methods=("soft",), orca_grid=GRID, progress=False)
    return report, json.loads((out / "summary.json").read_text())


def test_the_study_has_every_case_method_and_seed(study: tuple[Path, dict]) -> None:
    report, summary = study
    runs = summary["runs"]
    want = {(c, m) for c in T.CASES for m in ("ORCA, flotilla's numbers", "ORCA, best", "flotilla soft")}
    assert {(r["case"], r["method"]) for r in runs} == want
    for case, method in want:
        rs = [r for r in runs if (r["case"], r["method"]) == (case, method)]
        assert sorted(r["seed"] for r in rs) == [0, 1]
        for r in rs:
            assert r["n"] == 10 and r["free_flight"] > 0
            assert 0 <= r["unfinished"] <= 10 and r["unfinished"] == round(10 * (1 - r["success_rate"]))
            assert (r["makespan"] is None) == (r["unfinished"] > 0)
    # ORCA's best setting is a point of the sweep, collision-free in it
    for case in T.CASES:
        best = summary["orca_best"][case]
        assert best["time_step"] in GRID["time_step"] and best["time_horizon"] in GRID["time_horizon"]
        row = next(r for r in summary["orca_sweep"][case] if r["time_horizon"] == best["time_horizon"])
        assert row["colliding_pairs"] == 0
    text = report.read_text()
    assert "| swap | 10 | flotilla soft | 2 |" in text and "How ORCA was tuned" in text
    assert (report.parent / "transitions_paths.png").stat().st_size > 0
    assert (report.parent / "transitions_makespan.png").stat().st_size > 0


def test_orca_keeps_its_radius_and_speed_cap(study: tuple[Path, dict]) -> None:
    """On the study's geometries: no pair closer than 2 × ORCA's radius (less RVO2's single-precision
    slack, 5 mm), no speed above the cap, and no arrival before the free-flight time."""
    _, summary = study
    for case in T.CASES:
        st = OrcaSettings(**summary["orca_best"][case])
        for seed in (0, 1):
            sc, t_free, sets = T.geometry(case, 10, seed)
            starts, goals = T.endpoints(sc)
            run = run_orca(starts, goals, st, float(sets[-1].split("=")[1]), 0.01, seed)
            pairs, _, clear, _ = pair_contacts(run.positions, np.full(10, st.radius - 0.0025))
            assert pairs == 0, (case, seed, clear)
            speed = np.linalg.norm(np.diff(run.positions, axis=0), axis=2) / 0.01
            assert speed.max() <= st.max_speed * (1 + 1e-5)
            assert np.allclose(run.positions[-1], goals, atol=1e-3)  # the study's runs finish
            arrive = run.times[np.argmax(np.linalg.norm(run.positions - goals, axis=2) < 0.1, axis=0)]
            assert arrive.max() >= t_free * 0.999 - 0.1  # 0.1 m short of the goal counts as there
    flotilla = [r for r in summary["runs"] if r["method"] == "flotilla soft"]
    assert all(r["colliding_pairs"] == 0 for r in flotilla)


def test_unknown_method_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown method"):
        T.reproduce(tmp_path / "x", seeds=1, sizes=(10,), methods=("soft", "telepathy"), progress=False)
