"""What `flotilla bench` prints: a table per suite, each figure once, library warnings kept out of the rows."""

from __future__ import annotations

import warnings

import pytest

from flotilla import bench
from flotilla.bench import Record


def _fake_suites() -> dict[str, object]:
    def noisy(quick: bool) -> list[Record]:
        for _ in range(3):
            warnings.warn("a library's notice\nwith more lines", FutureWarning, stacklevel=1)
        return [Record("noisy.a", "median", 1.23456, "ms"), Record("noisy.b", "p95", 2.0, "ms")]

    def peers(quick: bool) -> list[Record]:
        return [Record("peer.x.local_solve", "median", 10.0, "us"), Record("peer.x.local_solve", "ratio_to_flotilla", 2.5, "x")]

    def twice(quick: bool) -> list[Record]:
        return [Record("twice.a", "median", 1.0, "ms"), Record("twice.a", "median", 1.1, "ms")]

    return {"noisy": noisy, "peers": peers, "twice": twice}


def test_grouped_by_suite_with_units_and_library_warnings_once(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(bench, "suites", _fake_suites)
    by_suite = bench.run_suites(["noisy", "peers"], quick=True, progress=False)
    assert list(by_suite) == ["noisy", "peers"] and len(by_suite["noisy"]) == 2
    err = capsys.readouterr().err
    assert err.count("a library's notice") == 1 and "with more lines" not in err  # once, one line
    text = bench.grouped_table(by_suite)
    assert text.startswith("## noisy (2 records)") and "## peers (2 records)" in text
    assert "| a | median | 1.235 | ms |" in text  # the suite's prefix dropped, 4 figures, the unit
    assert "| x.local_solve | ratio_to_flotilla | 2.5 | x |" in text
    assert "notice" not in text


def test_a_figure_measured_twice_is_a_defect(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bench, "suites", _fake_suites)
    assert bench.duplicates(_fake_suites()["twice"](True)) == [("twice.a", "median")]  # type: ignore[operator]
    with pytest.raises(ValueError, match="twice"):
        bench.run_suites(["twice"], quick=True, progress=False)
