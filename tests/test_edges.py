"""Issue 15, trust the edges: every bad input is one line and exit 2, and no folder is left behind.

Each case of the issue has a test here; the property test at the end throws random
scenario dicts and ``--set`` overrides at ``flotilla run``.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import stat
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flotilla import fsio, limits, scenario
from flotilla.cli import main
from flotilla.errors import ScenarioError
from flotilla.sim.result import Result

BASE = "wang2011-sim1-relative"
RUN_FILES = ("scenario.toml", "metrics.json", "trajectory.csv", "updates.csv", "result.npz", "result.json")
FIGURES = ("positions.png", "formation_error.png", "inputs.png", "cost.png")


def run_cli(args: list[str]) -> tuple[int, str]:
    """``main(args)`` with stderr captured: (status, stderr)."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(args)
        except SystemExit as exc:  # argparse
            code = int(exc.code or 0)
    return code, err.getvalue()


def one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("flotilla: error: "), err
    assert "Traceback" not in err
    return lines[0]


def assert_complete_run(d: Path, figures: bool = True) -> None:
    """Every file of a run folder is there and reads back."""
    assert (d / fsio.MARKER).is_file()
    for f in RUN_FILES:
        assert (d / f).is_file(), f
    json.loads((d / "metrics.json").read_text())
    tomllib.loads((d / "scenario.toml").read_text())
    r = Result.load(d)
    rows = (d / "trajectory.csv").read_text().splitlines()
    assert len(rows) == 1 + len(r.times) * len(r.vehicles)
    for f in FIGURES:
        assert (d / f).is_file() == figures, f
        if figures:
            assert (d / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# -- non-finite values ---------------------------------------------------------------------
NON_FINITE = [
    (["--set", "duration=inf"], "duration"),
    (["--set", "controller.horizon=inf"], "controller.horizon"),
    (["--set", "controller.kappa=inf"], "controller.kappa"),
    (["--set", "formation.phases.0.offsets.2=[inf]"], "formation.phases[0].offsets.2"),
    (["--set", "vehicles.0.position=[1e308]"], "vehicles[0].position"),
    (["--set", "vehicles.0.velocity=[nan]"], "vehicles[0].velocity"),
    (["--set", "controller.u_max=inf"], "controller.u_max"),
    (["--set", "sensors.absolute_position_std=inf"], "sensors.absolute_position_std"),
    (["--set", "network.delay=nan"], "network.delay"),
    (
        ["--set", "leaders.1.waypoints=[[0.0, 10.0], [5.0, nan], [10.0, 20.0]]",
         "--set", "formation.phases.0.leader_velocity={}", "--set", "formation.phases.1.leader_velocity={}"],
        "leaders.1.waypoints",
    ),
]


@pytest.mark.parametrize(("args", "key"), NON_FINITE)
def test_non_finite_and_huge_numbers_are_refused(args: list[str], key: str, tmp_path: Path) -> None:
    code, err = run_cli(["run", BASE, "--out", str(tmp_path / "o"), "-q", *args])
    assert code == 2
    line = one_line(err)
    assert key in line
    assert "finite" in line or "magnitude" in line
    assert not (tmp_path / "o").exists()
    assert os.listdir(tmp_path) == [], "no temporary folder is left either"


def _inf_value(annotation: object) -> object:
    """A value of this type holding an inf somewhere, or None when the type holds no float."""
    import types
    import typing

    if annotation is float:
        return float("inf")
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        for a in args:
            v = _inf_value(a)
            if v is not None:
                return v
    if origin is list:
        v = _inf_value(args[0])
        return None if v is None else [v]
    if origin is dict:
        v = _inf_value(args[1])
        return None if v is None else {"k": v}
    return None


def test_every_float_key_of_the_schema_refuses_inf() -> None:
    """Finiteness is generic: for every float anywhere in every model of the schema, inf is refused."""
    from pydantic import ValidationError

    def models(cls: type) -> list[type]:
        return [cls, *(m for sub in cls.__subclasses__() for m in models(sub))]

    checked = 0
    for model in models(scenario._Strict):
        for name, f in model.model_fields.items():
            value = _inf_value(f.annotation)
            if value is None:
                continue
            with pytest.raises(ValidationError) as e:
                model.model_validate({name: value})
            assert any(
                err["type"] == "finite_number" and err["loc"][0] == name for err in e.value.errors()
            ), (model.__name__, name)
            checked += 1
    assert checked > 80


# -- sizes ---------------------------------------------------------------------------------
SIZES = [
    ("scale", ["--set", "vehicles.count=10000000"], "vehicles"),
    ("scale", ["--set", "vehicles.count=1000000000"], "vehicles"),
    (BASE, ["--set", "duration=1e9"], "duration"),
    (BASE, ["--set", "controller.horizon=2000"], "controller.horizon"),
    (BASE, ["--set", "sim.plant_step=1e-9"], "sim.plant_step"),
]


@pytest.mark.parametrize(("name", "args", "key"), SIZES)
def test_sizes_are_estimated_and_refused_before_allocating(
    name: str, args: list[str], key: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(limits, "memory_limit", lambda: 4.0 * 2**30)  # a 8 GiB machine
    import time

    t0 = time.perf_counter()
    code, err = run_cli(["run", name, "--out", str(tmp_path / "o"), "-q", *args])
    assert time.perf_counter() - t0 < 10, "refused before the vehicles are made"
    assert code == 2
    line = one_line(err)
    assert key in line and "GiB" in line and "--allow-large" in line
    assert not (tmp_path / "o").exists()


def test_the_estimate_bounds_what_a_run_keeps(tmp_path: Path) -> None:
    """The log and plan terms are at least the bytes of the arrays the run really holds."""
    from flotilla.build import simulate

    for over in ([], ["sim.plant_step=0.01"], ["controller.horizon=4.0"]):
        data = scenario.apply_overrides(scenario.read_dict(BASE), ["duration=2.0", *over])
        est = limits.estimate(data)
        r = simulate(scenario.from_dict(data))
        log = r.states.nbytes + r.inputs.nbytes + r.errors.nbytes + r.times.nbytes
        assert est.terms["log"] >= log
        assert est.terms["plans"] >= sum(
            getattr(r, k).nbytes for k in ("plans", "costs") if isinstance(getattr(r, k, None), np.ndarray)
        )


def test_allow_large_lets_a_run_through(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(limits, "memory_limit", lambda: 1000.0)  # every run is "large"
    base = ["run", BASE, "--set", "duration=1.0", "-q", "--no-figures"]
    code, err = run_cli([*base, "--out", str(tmp_path / "a")])
    assert code == 2 and "--allow-large" in one_line(err)
    code, _ = run_cli([*base, "--out", str(tmp_path / "b"), "--allow-large"])
    assert code == 0
    assert_complete_run(tmp_path / "b", figures=False)


# -- files and paths -----------------------------------------------------------------------
def test_scenario_files_that_cannot_be_read(tmp_path: Path) -> None:
    bad = tmp_path / "latin1.toml"
    bad.write_bytes('name = "café"\n'.encode("latin-1"))
    code, err = run_cli(["run", str(bad)])
    assert code == 2 and "not UTF-8" in one_line(err)
    code, err = run_cli(["run", str(tmp_path)])
    assert code == 2 and "is a folder, not a scenario file" in one_line(err)


def test_out_problems_are_one_line_before_the_run(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    cases = [
        (str(f), "is a file"),
        (str(f / "sub"), "lies under"),
        ("/proc/flotilla-no-such-place", "cannot write"),
    ]
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        cases.append((str(ro / "x"), "permission denied"))
    for out, expected in cases:
        code, err = run_cli(["run", BASE, "--out", out, "-q"])
        assert code == 2
        line = one_line(err)
        assert "--out" in line and expected in line, line
    assert f.read_text() == "x"


def test_a_folder_that_is_not_a_run_is_never_written_into(tmp_path: Path) -> None:
    d = tmp_path / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("keep me")
    code, err = run_cli(["run", BASE, "--out", str(d), "-q", "--no-figures"])
    assert code == 2 and "not a flotilla folder" in one_line(err)
    assert sorted(os.listdir(d)) == ["notes.txt"]
    assert sorted(os.listdir(tmp_path)) == ["mine"]


@pytest.mark.parametrize("name", ["../../x", "/tmp/evil", "a/../../b", ".."])
def test_scenario_names_cannot_leave_the_output_root(
    name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    code, _ = run_cli(["run", BASE, "--set", f"name={json.dumps(name)}", "--set", "duration=1.0", "-q", "--no-figures"])
    assert code == 0
    assert os.listdir(tmp_path) == ["out"]
    (made,) = os.listdir(tmp_path / "out")
    assert not made.startswith(".") and "/" not in made
    assert_complete_run(tmp_path / "out" / made, figures=False)


# -- messages ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "args", "key"),
    [
        ("scale", ["--set", "vehicles.count=0"], "vehicles.count"),
        ("scale", ["--set", "vehicles.count=3.5"], "vehicles.count"),
        ("scale", ["--set", "vehicles.shape=grid"], "vehicles.shape"),  # a grid in 1-D
        (BASE, ["--set", "fleet=1"], "fleet"),
        (BASE, ["--set", "vehicles.0={}"], "vehicles[0]"),
        (BASE, ["--set", "controller=3"], "controller"),
    ],
)
def test_error_lines_quote_the_value_not_the_scenario(name: str, args: list[str], key: str) -> None:
    code, err = run_cli(["run", name, "-q", *args])
    assert code == 2
    line = one_line(err)
    assert key in line
    assert "description" not in line and "'name'" not in line, "the whole scenario is not dumped"
    assert len(line) < 200


# -- accepted but meaningless --------------------------------------------------------------
def test_meaningless_options_are_refused(tmp_path: Path) -> None:
    code, err = run_cli(["sweep", BASE, "--grid", "controller.kappa=20", "--seeds", "0", "--out", str(tmp_path / "s")])
    assert code == 2 and "--seeds" in one_line(err)
    code, err = run_cli(["reproduce", "wang2011", "--seeds", "0", "--out", str(tmp_path / "r")])
    assert code == 2 and "--seeds" in one_line(err)
    assert os.listdir(tmp_path) == []
    run = tmp_path / "run"
    assert run_cli(["run", BASE, "--set", "duration=2.0", "--out", str(run), "-q", "--no-figures"])[0] == 0
    for at in ("999", "-1", "nan"):
        code, err = run_cli(["animate", str(run), "--at", at, "--out", str(tmp_path / "f.png"), "-q"])
        assert code == 2 and "--at" in one_line(err)
    code, err = run_cli(["animate", str(run), "--size", "100000x100000", "-q"])
    assert code == 2 and "--size" in one_line(err)
    code, err = run_cli(["sweep", BASE, "--grid", "controller.kappa=20", "--seeds", "many"])
    assert code == 2 and "--seeds" in one_line(err)  # argparse's errors are one line too
    assert not (tmp_path / "f.png").exists()


# -- run folders ---------------------------------------------------------------------------
def test_a_rerun_replaces_the_folder_whole_with_umask_modes(tmp_path: Path) -> None:
    out = tmp_path / "o"
    base = ["run", BASE, "--set", "duration=1.0", "--out", str(out), "-q"]
    assert run_cli(base)[0] == 0
    assert_complete_run(out, figures=True)
    (out / "animation.mp4").write_bytes(b"old")  # a file of the earlier run
    assert run_cli([*base, "--no-figures"])[0] == 0
    assert_complete_run(out, figures=False)  # no figure of the first run is left beside the new data
    assert not (out / "animation.mp4").exists()
    mask = os.umask(0)
    os.umask(mask)
    for p in out.iterdir():
        assert stat.S_IMODE(p.stat().st_mode) == 0o666 & ~mask, p.name
    assert stat.S_IMODE(out.stat().st_mode) == 0o777 & ~mask
    assert sorted(os.listdir(tmp_path)) == ["o"]


def test_a_killed_writers_temporary_folder_is_removed_by_the_next(tmp_path: Path) -> None:
    dead = 2**22 + 12345  # above Linux's largest pid: no such process
    stale = tmp_path / f".o.flotilla-tmp-{dead}-0123abcd"
    stale.mkdir()
    (stale / "metrics.json").write_text("{")
    alive = tmp_path / f".o.flotilla-tmp-{os.getpid()}-0123abcd"  # a writer still at work
    alive.mkdir()
    assert run_cli(["run", BASE, "--set", "duration=1.0", "--out", str(tmp_path / "o"), "-q", "--no-figures"])[0] == 0
    assert sorted(os.listdir(tmp_path)) == sorted(["o", alive.name])


def test_an_interrupted_run_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from flotilla import runio

    def interrupted(*a: object, **k: object) -> None:
        raise KeyboardInterrupt  # Ctrl-C while drawing the figures

    monkeypatch.setattr(runio, "run_figures", interrupted)
    out = tmp_path / "o"
    code, _ = run_cli(["run", BASE, "--set", "duration=1.0", "--out", str(out), "-q"])
    assert code == 130
    assert os.listdir(tmp_path) == []


def test_output_folder_refuses_a_folder_of_another_kind(tmp_path: Path) -> None:
    with fsio.OutputFolder(tmp_path / "r", kind="reproduction") as tmp:
        (tmp / "report.md").write_text("r")
    assert fsio.kind_of(tmp_path / "r") == "reproduction"
    with pytest.raises(ScenarioError, match="reproduction folder, not a run folder"):
        with fsio.OutputFolder(tmp_path / "r", kind="run"):
            pass
    assert (tmp_path / "r" / "report.md").read_text() == "r"


def test_atomic_files_keep_the_old_content_on_error(tmp_path: Path) -> None:
    f = tmp_path / "a.json"
    with fsio.atomic_write(f) as fh:
        fh.write("old")
    with pytest.raises(RuntimeError), fsio.atomic_write(f) as fh:
        fh.write("new, half")
        raise RuntimeError
    assert f.read_text() == "old"
    assert os.listdir(tmp_path) == ["a.json"]


# -- the property test ---------------------------------------------------------------------
EDGE_FLOATS = [float("inf"), float("-inf"), float("nan"), 0.0, -0.0, -1.0, 0.5, 3.5, 1e308, 1e-308, 5e-324, 1e12, 2.0]
EDGE_INTS = [0, -1, 1, 3, 2**63 - 1, 10**9, 10**7]
EDGE_TEXT = ["1.0", "0.4", "2", "inf", "nan", "-inf", "1e308", "0", "-1", "3.5", "[1.0]", "[inf]", "[nan, 1.0]", "{}", "[]", "abc",
             '"../../x"', "true", "1e-9", "[[0.0, nan]]", "{count = 3}", "2000", '""', "[1.0, 2.0, 3.0]"]  # fmt: skip
EXTRA_KEYS = ["vehicles.count", "fleet", "sim.plant_step", "controller.u_max", "sensors.absolute_position_std",
              "name", "controller.horizon", "network.loss", "network.delay", "vehicles.0.position.0", "vehicles",
              "formation.phases.0.start", "leaders.1.waypoints", "controller.type", "model.dimension", "seed"]  # fmt: skip


def _paths(d: object, prefix: str = "") -> list[str]:
    """Dotted paths of the leaves (numbers, strings) of a scenario dict."""
    out = []
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else []
    for k, v in items:
        out += _paths(v, f"{prefix}{k}.") if isinstance(v, dict | list) else [f"{prefix}{k}"]
    return out


BASES = {
    "listed": scenario.apply_overrides(scenario.read_dict(BASE), ["duration=1.0"]),
    "generated": scenario.apply_overrides(scenario.read_dict("scale"), ["duration=1.0", "vehicles.count=4"]),
}
KEYS = sorted(set().union(*(_paths(b) for b in BASES.values())) | set(EXTRA_KEYS))
values = st.one_of(
    st.floats(0.05, 20.0),  # plausible values, so that many examples run
    st.integers(1, 4),
    st.sampled_from(EDGE_FLOATS),
    st.sampled_from(EDGE_INTS),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.sampled_from(["", "x", "drhc", "../..", "\x00"]),
    st.lists(st.sampled_from(EDGE_FLOATS), max_size=3),
    st.booleans(),
)


def _set_in(data: dict, key: str, value: object) -> None:
    try:
        scenario.apply_overrides(data, [f"{key}=0"])  # creates the path, validates the key's form
    except ScenarioError:
        return
    node: object = data
    parts = key.split(".")
    for part in parts[:-1]:
        node = node[int(part)] if isinstance(node, list) else node[part]  # type: ignore[index]
    if isinstance(node, list):
        node[int(parts[-1])] = value
    elif isinstance(node, dict):
        node[parts[-1]] = value


@pytest.mark.parametrize("base", sorted(BASES))
@settings(max_examples=80, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])  # fmt: skip
@given(
    edits=st.lists(st.tuples(st.sampled_from(KEYS), values), max_size=2),
    sets=st.lists(st.tuples(st.sampled_from(KEYS), st.sampled_from(EDGE_TEXT)), max_size=2),
)
def test_property_any_scenario_and_overrides_give_a_folder_or_one_line(
    base: str, edits: list[tuple[str, object]], sets: list[tuple[str, str]], tmp_path_factory: pytest.TempPathFactory
) -> None:
    """A listed fleet and a generated one, edited in the file and overridden with --set."""
    tmp = tmp_path_factory.mktemp("prop")
    data = json.loads(json.dumps(BASES[base]))
    for key, value in edits:
        _set_in(data, key, value)
    f = tmp / "s.toml"
    try:
        f.write_text(tomli_w.dumps(data))
    except (TypeError, ValueError):  # not representable in TOML (a null byte...): not a scenario file
        return
    out = tmp / "o"
    args = ["run", str(f), "--out", str(out), "-q", "--no-figures"]
    for key, text in sets:
        args += ["--set", f"{key}={text}"]
    code, err = run_cli(args)
    if code == 0:
        assert_complete_run(out, figures=False)
        assert sorted(os.listdir(tmp)) == ["o", "s.toml"]
    else:
        assert code == 2, err
        one_line(err)
        assert sorted(os.listdir(tmp)) == ["s.toml"], "nothing is written for a rejected scenario"


# -- sweeps --------------------------------------------------------------------------------
SWEEP = ["--set", "duration=1.0", "--grid", "controller.kappa=20,50", "--workers", "1", "-q", "--no-figures"]


def _records(out: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in (out / "runs").glob("*.json")}


def test_sweep_job_ids_follow_the_scenarios_content(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from flotilla import sweep

    f = tmp_path / "s.toml"
    f.write_text(tomli_w.dumps(scenario.read_dict(BASE)))
    out = tmp_path / "sw"
    assert run_cli(["sweep", str(f), "--out", str(out), *SWEEP])[0] == 0
    first = _records(out)
    assert len(first) == 2
    # the same content under another name or path: the same ids, nothing rerun
    g = tmp_path / "copy.toml"
    g.write_text(f.read_text())
    grid = sweep.parse_grid(["controller.kappa=20,50"])
    assert {j.id for j in sweep.jobs(str(g), grid, base=["duration=1.0"])} == set(first)
    # edit the scenario: new ids, the edited runs are computed, the table shows them
    data = scenario.read_dict(str(f))
    data["vehicles"][0]["position"] = [12.0]
    f.write_text(tomli_w.dumps(data))
    assert run_cli(["sweep", str(f), "--out", str(out), *SWEEP])[0] == 0
    second = _records(out)
    assert len(second) == 4 and set(first) < set(second)
    import csv

    with open(out / "results.csv", newline="") as fh:
        ids = [r["id"] for r in csv.DictReader(fh)]
    assert set(ids) == set(second) - set(first)
    # another flotilla version: other ids
    monkeypatch.setattr(sweep, "__version__", "99.0")
    assert {j.id for j in sweep.jobs(str(f), grid, base=["duration=1.0"])}.isdisjoint(second)


@pytest.mark.parametrize("content", ["", "{", '{"id": "x"}', "[]", "\x00\x01"])
def test_a_corrupt_or_empty_job_file_is_recomputed(content: str, tmp_path: Path) -> None:
    out = tmp_path / "sw"
    assert run_cli(["sweep", BASE, "--out", str(out), *SWEEP])[0] == 0
    good = _records(out)
    victim = out / "runs" / f"{sorted(good)[0]}.json"
    victim.write_text(content)
    code, err = run_cli(["sweep", BASE, "--out", str(out), *SWEEP])
    assert code == 0, err
    again = _records(out)
    assert again.keys() == good.keys()
    assert again[victim.stem]["metrics"]["formation_error_rms"] == good[victim.stem]["metrics"]["formation_error_rms"]


def test_a_second_sweep_on_a_folder_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "sw"
    with fsio.SweepFolder(out):  # a sweep at work on it
        code, err = run_cli(["sweep", BASE, "--out", str(out), *SWEEP])
        assert code == 2 and "another flotilla sweep" in one_line(err)
        assert list((out / "runs").iterdir()) == []
    assert run_cli(["sweep", BASE, "--out", str(out), *SWEEP])[0] == 0  # the lock went with it
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "data.csv").write_text("1")
    code, err = run_cli(["sweep", BASE, "--out", str(mine), *SWEEP])
    assert code == 2 and "not a flotilla folder" in one_line(err)
    assert os.listdir(mine) == ["data.csv"]


def test_agents_options_are_range_checked(tmp_path: Path) -> None:
    for flag, value in (("--deadline", "0"), ("--start-timeout", "-1"), ("--port-base", "70000")):
        code, err = run_cli(["agents", BASE, flag, value, "--out", str(tmp_path / "a"), "-q"])
        assert code == 2 and flag in one_line(err)
    assert os.listdir(tmp_path) == []


def test_the_estimate_knows_when_a_trajectory_csv_is_written() -> None:
    from flotilla.sim import result

    assert limits.CSV_MAX_ROWS == result.CSV_MAX_ROWS
    assert result.CSV_MAX_ROWS is limits.CSV_MAX_ROWS  # one constant, imported (not a copy)


# -- reproductions called from Python write atomically too --------------------------------------
def test_the_reproduction_wrapper_publishes_whole_or_leaves_the_folder_as_it_was(tmp_path: Path) -> None:
    from flotilla.reproduce.common import reproduction

    calls: list[Path] = []

    @reproduction
    def fake(out: Path, fail: bool = False) -> Path:
        calls.append(out)
        assert out.name.startswith(".r.flotilla-tmp-")  # a temporary sibling, not the target
        (out / "part.txt").write_text("half")
        if fail:
            raise KeyboardInterrupt
        (out / "report.md").write_text("# done\n")
        return out / "report.md"

    target = tmp_path / "r"
    assert fake(target) == target / "report.md"
    assert fsio.kind_of(target) == "reproduction" and sorted(os.listdir(tmp_path)) == ["r"]
    before = {p.name: p.read_bytes() for p in target.iterdir()}
    with pytest.raises(KeyboardInterrupt):
        fake(target, fail=True)
    assert {p.name: p.read_bytes() for p in target.iterdir()} == before  # untouched
    assert sorted(os.listdir(tmp_path)) == ["r"]  # no temporary sibling left
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "data.csv").write_text("1")
    with pytest.raises(ScenarioError, match="not a flotilla folder"):
        fake(mine)
    assert len(calls) == 2 and os.listdir(mine) == ["data.csv"]  # refused before any work


def test_a_reproduction_called_from_python_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from flotilla.reproduce import wang2011

    out = tmp_path / "w"
    report = wang2011.reproduce(out, seeds=1, progress=False)
    assert report == out / "report.md" and report.is_file()
    assert "nan" not in report.read_text()  # one seed: the mean, without an undefined sd
    assert fsio.kind_of(out) == "reproduction" and os.listdir(tmp_path) == ["w"]
    assert len(Result.load(out / "runs" / "wang2011-sim1-relative").times) > 1
    first = {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def interrupted(*args: object, **kwargs: object) -> Path:
        raise KeyboardInterrupt  # Ctrl-C after the runs and figures, before the report

    monkeypatch.setattr(wang2011, "finish", interrupted)
    with pytest.raises(KeyboardInterrupt):
        wang2011.reproduce(out, seeds=1, progress=False)
    now = {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert now == first and os.listdir(tmp_path) == ["w"]


def test_ctrl_c_during_the_swap_waits_until_the_new_folder_is_in_place(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A Ctrl-C between the two renames used to leave the old folder aside (found by the
    interrupt test: a `.o.flotilla-old-<pid>-…` left after one of 10 SIGINTs)."""
    import signal

    target = tmp_path / "o"
    with fsio.OutputFolder(target) as tmp:
        (tmp / "a.txt").write_text("old")
    real_rename = os.rename

    def rename_then_interrupted(src: str | Path, dst: str | Path) -> None:
        real_rename(src, dst)
        if ".flotilla-old-" in str(dst):
            signal.raise_signal(signal.SIGINT)  # Ctrl-C right after the old folder went aside

    monkeypatch.setattr(fsio.os, "rename", rename_then_interrupted)
    # Python's own Ctrl-C handler, also when pytest was started with SIGINT ignored (a shell's `&`)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            with fsio.OutputFolder(target) as tmp:
                (tmp / "a.txt").write_text("new")
    finally:
        signal.signal(signal.SIGINT, previous)
    assert (target / "a.txt").read_text() == "new"  # the swap completed, then the interrupt
    assert sorted(os.listdir(tmp_path)) == ["o"]  # nothing left aside
