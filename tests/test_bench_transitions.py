"""``flotilla bench transitions`` runs the transitions study's geometries with the study's defaults."""

from __future__ import annotations

import pytest

from flotilla.bench import SUITES
from flotilla.bench.transitions import study_sets
from flotilla.reproduce import transitions as study


@pytest.mark.parametrize("case", ["random", "swap"])
def test_the_bench_runs_the_studys_default_method_at_n_1000(case: str) -> None:
    want = [
        *study.geometry_sets(case, 1000, 0),
        *study.METHODS[study.LARGE_METHODS[0]],
        *study.LARGE_SETS,
    ]
    got = study_sets(case, 1000, 0)
    assert sorted(got) == sorted(want)
    assert len(got) == len(set(got))


def test_an_unknown_case_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown case"):
        study_sets("ring", 10, 0)


def test_the_quick_suite_records_both_cases_within_its_window() -> None:
    recs = {(r.name, r.metric): r.value for r in SUITES["transitions"](True)}
    for case in ("random", "swap"):
        name = f"transitions.{case}.N30"
        assert recs[(f"{name}.window_start", "t")] == pytest.approx(0.2)
        assert recs[(f"{name}.updates", "count")] == pytest.approx(19)  # 0.2 ... 3.8 s
        assert recs[(f"{name}.fleet_update_cpu", "median")] > 0
        assert 0 <= recs[(f"{name}.fleet_update_cpu_within_delta", "share")] <= 1
        assert recs[(f"{name}.fallbacks", "count")] == 0  # corridors: feasible by construction
