"""The run readout (flotilla.readout): verdicts against hand-made metrics, and what `run` prints."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flotilla import build, readout, scenario
from flotilla.cli import RUN_KEYS, main
from flotilla.metrics import fleet_update_times


def test_verdicts_follow_the_thresholds_of_the_metrics() -> None:
    base = {"place_error_final": 2.0, "place_error_max": 5.0, "link_spacing": 3.0, "string_gain": 0.9,
            "string_growth": 0.8, "vehicle_collisions": 0, "min_vehicle_clearance": 0.2, "min_pair_distance": 0.7}
    v = readout.verdicts(base, 10)
    assert v["formation"].startswith("held:") and v["string"].startswith("stable:") and v["apart"].startswith("kept apart")
    bad = dict(base, place_error_final=3.5, string_gain=1.2, string_growth=3.0, vehicle_collisions=2,
               min_vehicle_clearance=-0.05)
    v = readout.verdicts(bad, 10)
    assert v["formation"].startswith("NOT held:") and "3.5 m at the end > link spacing 3 m" in v["formation"]
    assert v["string"].startswith("errors GROW") and v["apart"].startswith("2 pairs TOUCHED")
    assert "-0.05 m" in v["apart"]


def test_arrivals_and_limits_are_counted_from_the_metrics() -> None:
    m = {"unfinished": 3, "deadlocks": 1, "livelocks": 2, "time_to_finish": None, "speed_max": 1.0000004,
         "speed_violations": 0, "obstacle_collisions": 1, "min_obstacle_clearance": -0.01}
    v = readout.verdicts(m, 40)
    assert v["arrived"].startswith("NOT all: 37 of 40 within 0.1 m")
    assert "1 deadlocked" in v["arrived"] and "2 livelocked" in v["arrived"]
    assert v["speed"].startswith("within v_max") and v["obstacles"].startswith("1 (vehicle, obstacle) pair TOUCHED")
    assert readout.verdicts({"unfinished": 0, "time_to_finish": 12.34}, 5)["arrived"].startswith("all: 5 of 5")
    assert readout.verdicts({"formation_error_rms": 0.0, "formation_error_final": 0.0}, 5) == {}  # no pairs


def test_the_fleet_update_time_sums_each_updates_planned_solves() -> None:
    rng = np.random.default_rng(0)
    t = rng.uniform(0.001, 0.002, size=(6, 4))
    planned = np.ones((6, 4), bool)
    planned[2, 1] = planned[4, :] = False  # one controller down at update 2, nobody planned at 4
    want = [t[k, planned[k]].sum() for k in range(6) if planned[k].any()]
    np.testing.assert_allclose(fleet_update_times(t, planned.ravel()), want, rtol=0, atol=0)


def test_run_prints_a_short_readout_and_json_on_request(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["run", "wang2011-sim1-relative", "--set", "duration=3.0", "--no-figures"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) <= 15 and out[-1] == f"wrote {tmp_path / 'a'}/"
    labels = [ln.split()[0] for ln in out[:-1]]
    assert labels == ["formation", "string", "apart", "solver", "update"]
    m = json.loads((tmp_path / "a" / "metrics.json").read_text())
    sc = scenario.load("wang2011-sim1-relative", ["duration=3.0"])
    assert out[:-1] == readout.lines(m, len(sc.vehicles))
    r = build.simulate(sc)  # the fleet update time is the per-update sum of the controllers' times
    assert len(fleet_update_times(r.solve_times, np.ones(r.solve_times.shape, bool))) == m["solves"] // r.solve_times.shape[1]
    assert main([*args, "--out", str(tmp_path / "b"), "--json"]) == 0
    text = capsys.readouterr().out
    d = json.loads(text[: text.rindex("}") + 1])
    assert list(d) == [k for k in RUN_KEYS if k in m]
    assert d["formation_error_final"] == m["formation_error_final"]


def _fake_run(root: Path, name: str, metrics: dict[str, object], vehicles: int) -> None:
    d = root / "runs" / name
    d.mkdir(parents=True)
    (d / "metrics.json").write_text(json.dumps(metrics))
    (d / "result.json").write_text(json.dumps({"vehicles": [str(k) for k in range(vehicles)]}))


def test_reproduction_table_has_a_row_of_verdicts_per_run(tmp_path: Path) -> None:
    _fake_run(tmp_path, "a-held", {"place_error_final": 0.2, "link_spacing": 2.0, "vehicle_collisions": 0,
                                   "min_vehicle_clearance": 0.3, "update_time_ms": {"median": 1.5, "p95": 2.0}}, 4)
    _fake_run(tmp_path, "b-swap/seed1", {"unfinished": 2, "livelocks": 3, "vehicle_collisions": 1,
                                         "min_vehicle_clearance": -0.01, "warnings": [{"name": "collisions"}]}, 10)
    (tmp_path / "runs" / "c-broken").mkdir()
    (tmp_path / "runs" / "c-broken" / "metrics.json").write_text("{")  # unreadable: left out
    head, rule, a, b = readout.reproduction_table(tmp_path)
    assert head.split() == ["run", "formation", "apart", "arrived", "update", "warnings"] and set(rule) == {"-"}
    assert a.split()[:6] == ["a-held", "held", "(0.2", "m)", "kept", "(0.3"] and "1.5 ms" in a
    assert b.startswith("b-swap/seed1") and "1 TOUCHED (-0.01 m)" in b and "8/10, 3 livelock" in b
    assert b.endswith("collisions")
    assert a.index("kept") == head.index("apart") == b.index("1 TOUCHED")  # aligned columns
    more = readout.reproduction_table(tmp_path, rows=1)
    assert len(more) == 4 and more[-1].startswith("... and 1 more runs")
    assert readout.reproduction_table(tmp_path / "nothing") == []
