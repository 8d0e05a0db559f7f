"""No traceback on any path a user can reach: the CLI fuzzed over its own flags and hostile values,
and the failures of the world it runs in (a bad --host, Ray that cannot start or be reached, a
port taken between check and bind, a full disk, a read-only --out).

Every outcome is an exit status in {0, 2, 130} and, on failure, one line ``flotilla: error: ...``.
The fuzz calls the CLI's ``main`` in process (a traceback there is an exception out of ``main``);
the expensive back ends (benchmarks, reproductions, process fleets, sweeps, the string analysis) are replaced by
stand-ins that return at once, so what is fuzzed is the parsing and checking every command does
before it works; ``run`` is real and short. A few examples go through a real ``python -m
flotilla.cli`` to look for "Traceback" on its stderr.
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import resource
import signal
import socket
import subprocess
import sys
import types
from pathlib import Path
from typing import Any
from unittest import mock

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flotilla.cli import main, parser

BASE = "wang2011-sim1-relative"
OK = {0, 2, 130}

#: values a user may type anywhere
VALUES = [
    "", "-1", "0", "1", "0.2", "nan", "inf", "-inf", "1e309", "abc", "256.1.1.1", "::1", "0x10",
    "/nonexistent/dir/x", "/proc/x", "/dev/null", "a=b", "=1", "key=", "duration=0.2", "duration=-1",
    "controller.kappa=0", "vehicles.count=3", "vehicles.count=-2", "seed=1e3", "x.y.z=[",
    "controller.update_period=nan", "sim.plant_step=0", "1,2,3", "2,x", "[1, 2]", "{", "'", "é",
    "V@1", "1@1:0", "@", "64x64", "10x10", "99999x99999", "ray", "local", "synchronous",
]
SCENARIOS = [BASE, "nonexistent-scenario", "scale", "/dev/null", "", "../../etc/passwd", "swap-circle"]


def _options() -> dict[str, list[tuple[str, bool]]]:
    """Per command, its option strings and whether each takes a value (from the parser itself)."""
    out: dict[str, list[tuple[str, bool]]] = {}
    sub = next(a for a in parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, sp in sub.choices.items():  # type: ignore[attr-defined]
        out[name] = [
            (a.option_strings[-1], a.nargs != 0)
            for a in sp._actions
            if a.option_strings and a.option_strings[-1] not in ("--help", "--allow-large")
        ]
    return out


OPTIONS = _options()


@st.composite
def argv(draw: Any, out: str) -> list[str]:
    command = draw(st.sampled_from(sorted(OPTIONS)))
    args = [command]
    if command in ("run", "agents", "sweep", "analyze"):
        if command == "analyze":
            args.append(draw(st.sampled_from(["string", "nothing"])))
        args.append(draw(st.sampled_from(SCENARIOS)))
    elif command == "reproduce":
        args.append(draw(st.sampled_from(["wang2011", "nopaper", ""])))
    elif command in ("animate", "export"):
        args.append(draw(st.sampled_from([out, "/nonexistent", "/dev/null"])))
    elif command == "bench":
        args += draw(st.lists(st.sampled_from(["nosuite", "solvers", "scale"]), max_size=2))
    for flag, takes in draw(st.lists(st.sampled_from(OPTIONS[command]), max_size=4)) if OPTIONS[command] else []:
        args.append(flag)
        if takes:
            args.append(draw(st.sampled_from([*VALUES, out])))
    if command == "run":
        args += ["--set", "duration=0.4", "--no-figures"]  # every run short (the last --set wins)
    return args


def _stand_ins() -> contextlib.ExitStack:
    """The expensive back ends, replaced by ones that return at once (see the module docstring)."""
    stack = contextlib.ExitStack()
    stack.enter_context(mock.patch("flotilla.bench.run_suites", lambda *a, **k: {}))  # what the CLI calls
    stack.enter_context(mock.patch("flotilla.bench.run", lambda *a, **k: []))
    stack.enter_context(mock.patch("flotilla.runtime.launcher.run_agents", lambda *a, **k: 0))
    stack.enter_context(mock.patch("flotilla.sweep.run_sweep", lambda *a, **k: Path("results.csv")))
    fake = types.SimpleNamespace(reproduce=lambda out, **k: Path(out) / "report.md")
    stack.enter_context(mock.patch("flotilla.reproduce.get", lambda name: fake))
    stack.enter_context(mock.patch("flotilla.cli._print_warnings", lambda m: None))

    def analysis(sc: Any, out: Path) -> tuple[Path, Path]:
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "string.json").write_text("{}")
        return Path(out) / "string.json", Path(out) / "string.png"

    stack.enter_context(mock.patch("flotilla.analyze.write_string_analysis", analysis))
    stack.enter_context(mock.patch("flotilla.analyze.summary_lines", lambda d: []))
    return stack


#: no fuzzed command line may take longer than this, s: every back end that works for long is a
#: stand-in, so one that does is a stand-in that no longer applies (the CLI calls something
#: else), and it must fail here rather than run a real benchmark for minutes
EXAMPLE_SECONDS = 60.0


class _TooLong(BaseException):  # not an Exception: nothing on the way may swallow it
    pass


def _call(args: list[str]) -> tuple[int, str]:
    err = io.StringIO()

    def alarm(signum: int, frame: Any) -> None:
        raise _TooLong(f"{args} ran for more than {EXAMPLE_SECONDS:g} s: a stand-in no longer applies")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, EXAMPLE_SECONDS)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = main(args)
            except SystemExit as e:  # argparse: --help (0) or a usage error (2)
                code = int(e.code or 0)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
    return code, err.getvalue()


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_fuzzed_command_lines_exit_0_2_or_130_in_one_line(data: Any, tmp_path: Path) -> None:
    args = data.draw(argv(str(tmp_path / "o")))
    cwd = os.getcwd()
    os.chdir(tmp_path)  # a default out/ lands in the test's folder
    try:
        with _stand_ins():
            code, err = _call(args)  # an exception out of main is the traceback a user would see
    finally:
        os.chdir(cwd)
    assert code in OK, (args, code, err)
    errors = [ln for ln in err.splitlines() if ln.startswith("flotilla: error")]
    assert "Traceback" not in err, (args, err)
    if code == 2 and "usage:" not in err:
        assert len(errors) == 1, (args, err)


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_command_lines_in_a_real_process(data: Any, tmp_path: Path) -> None:
    args = data.draw(argv(str(tmp_path / "o")))
    if args[0] in ("bench", "reproduce", "agents", "sweep"):
        args.insert(1, "--help")  # a real one would run for minutes: its parser still runs
    p = subprocess.run([sys.executable, "-m", "flotilla", *args], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert p.returncode in OK, (args, p.stderr[-2000:])
    assert "Traceback" not in p.stderr, (args, p.stderr[-2000:])


# -- the failures of the world, one by one ------------------------------------------------------
def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("flotilla: error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("host", ["256.1.1.1", "10.250.1.1", "no such host", "nosuchhost.invalid"])
def test_a_bad_host_is_one_line_before_any_process(host: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with mock.patch("flotilla.runtime.launcher.run_agents", side_effect=AssertionError("started")):
        code = main(["agents", BASE, "--host", host, "--out", str(tmp_path / "o"), "-q"])
    assert code == 2
    assert "--host" in _one_error_line(capsys.readouterr().err)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("why", ["a node start that timed out", "refused"])
def test_ray_that_cannot_start_is_one_line_and_leaves_no_sweep_folder(
    why: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def init(**kwargs: Any) -> None:
        raise RuntimeError(f"{why}\nand 25 more lines of Ray's own")

    fake = types.SimpleNamespace(is_initialized=lambda: False, init=init, shutdown=lambda: None)
    with mock.patch.dict(sys.modules, {"ray": fake}):
        code = main(["sweep", BASE, "--grid", "duration=0.4", "--executor", "ray", "--out", str(tmp_path / "sw"), "-q"])
    assert code == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "--executor" in line and why in line
    assert os.listdir(tmp_path) == []  # no empty sweep folder


def test_an_unreachable_ray_cluster_is_one_line_at_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as s:  # a port nobody listens on (bound, not listening: refused)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        fake = types.SimpleNamespace(is_initialized=lambda: False, init=mock.Mock(side_effect=AssertionError), shutdown=lambda: None)
        with mock.patch.dict(sys.modules, {"ray": fake}):
            code = main(["sweep", BASE, "--grid", "duration=0.4", "--executor", "ray", "--ray-address",
                         f"127.0.0.1:{port}", "--out", str(tmp_path / "sw"), "-q"])  # fmt: skip
    assert code == 2
    assert "--ray-address" in _one_error_line(capsys.readouterr().err)
    assert not fake.init.called and os.listdir(tmp_path) == []


def test_a_port_taken_between_check_and_bind_is_named(tmp_path: Path) -> None:
    """The check passed (patched to, as if the port was free then); the bind meets the taker."""
    from flotilla import scenario
    from flotilla.runtime import security
    from flotilla.runtime.launcher import AgentOptions, prepare
    from flotilla.runtime.spec import PortInUse, RunSpec

    spec = prepare(scenario.load(BASE, ["duration=0.4"]), tmp_path / "run", tmp_path / "live", AgentOptions())
    try:
        with socket.socket() as s, mock.patch.object(RunSpec, "check_port", lambda self, p, port: None):
            s.bind(("127.0.0.1", spec.plant_port))
            s.listen()
            with pytest.raises(PortInUse, match=f"port {spec.plant_port} on 127.0.0.1 is in use"):
                spec.bus("plant", spec.plant_port, [], epoch=0)
    finally:
        security.remove_private(Path(spec.private))


def _limited(limit: int) -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))  # a disk that fills after `limit` bytes


@pytest.mark.parametrize(("limit", "flags"), [(1_000, ["--no-figures"]), (30_000, [])])  # the first JSON; a figure
def test_a_full_disk_is_one_line_and_publishes_nothing(limit: int, flags: list[str], tmp_path: Path) -> None:
    out = tmp_path / "o"
    p = subprocess.run(
        [sys.executable, "-m", "flotilla", "run", BASE, "--out", str(out), "--set", "duration=2.0", "-q", *flags],
        capture_output=True, text=True, timeout=300, preexec_fn=lambda: _limited(limit),
    )  # fmt: skip
    assert p.returncode == 2, p.stderr[-2000:]
    assert "File too large" in _one_error_line(p.stderr)
    assert os.listdir(tmp_path) == []  # neither the run folder nor its temporary sibling


def test_a_read_only_out_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The file system refuses with EROFS, as a read-only mount does (root ignores permissions)."""
    ro = tmp_path / "ro"
    ro.mkdir()
    real_access, real_mkdir = os.access, os.mkdir

    def access(path: Any, mode: int, *a: Any, **k: Any) -> bool:
        if str(path).startswith(str(ro)) and mode & os.W_OK:
            return False
        return real_access(path, mode, *a, **k)

    def mkdir(path: Any, *a: Any, **k: Any) -> None:
        if str(path).startswith(str(ro)):
            raise OSError(errno.EROFS, "Read-only file system", str(path))
        real_mkdir(path, *a, **k)

    for command in (["run", BASE], ["sweep", BASE, "--grid", "duration=0.4"], ["agents", BASE]):
        with mock.patch("os.access", access), mock.patch("os.mkdir", mkdir):
            code = main([*command, "--out", str(ro / "x"), "-q", "--set", "duration=0.4"])
        assert code == 2, command
        assert "--out" in _one_error_line(capsys.readouterr().err)
    assert os.listdir(ro) == []
