"""Every code block of README.md and docs/*.md runs.

Each fenced block names its language. ``python`` blocks run as scripts; ``toml`` blocks are
scenarios (validated and simulated) or fragments of a ``pyproject.toml`` of the repository;
``sh`` blocks run line by line; ``text`` blocks are not code (trees, formulas).

A shell line runs in a fresh process in a scratch folder that has the repository's
``examples/`` (and a ``my-scenario.toml``, the reader's own file: a copy of the example), made
short so the suite stays quick, in the same way for every line:

- ``flotilla run`` / ``agents``: ``--set duration=…`` of about 2 s (at least one update, past
  a ``--kill``), a generated fleet of at most 200 vehicles;
  ``flotilla reproduce``: ``--seeds 1``; ``flotilla bench``: ``--quick``; ``flotilla sweep``:
  ``--seeds 1``, a local Ray instead of a cluster address; ``flotilla animate``: 5 frames;
  ``--live`` on a free port (``--live 0``);
  an optional part written ``[--flag value]`` runs both without and with it;
- ``make demo`` / ``make bench`` run their recipe's ``flotilla`` command, made short the same
  way; ``make test`` is this suite itself: its recipe must run ruff, mypy, lint-imports and pytest
  (so must ``make test-latest``'s); ``make lock`` (it asks PyPI) must write every lock file;
- ``ros2 ...`` (ROS 2 is not installable here): the bag it reads must be a rosbag2 folder
  written by the earlier line; the command itself runs only where ``ros2`` is installed;
- ``pip install -e ".[extras]"``: the extras must exist (the test environment has them all);
  ``pip install -e DIR`` makes the package importable and its entry points visible to the
  following lines (a ``*.dist-info`` with its ``entry_points.txt`` on ``PYTHONPATH``, which is
  what the installation writes).

Each shell line is a test of its own (after the earlier lines of its block that it needs);
the lines that run benchmarks, the network study or Ray are marked ``slow``. So that the
suite stays quick, a test process runs each computation once:

- an earlier line that a test needs runs the first time; later tests get a copy of the
  folders and files it wrote (the line's own test always runs it);
- a benchmark line whose suites ran already (``--quick``, whatever its ``--out``/``--json``)
  is not run again: ``make bench`` and ``flotilla bench --quick`` are one computation, and
  writing the report is the same code for every suite (``bench scale centralized --out``
  runs it). The benchmark lines share one xdist worker (``--dist loadgroup``) for that.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from flotilla import scenario
from flotilla.build import simulate

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LANGS = ("sh", "python", "toml", "text")
TIMEOUT = 600
#: an optional part of a documented command: ``[--flag value]``
OPTIONAL = re.compile(r"\[(--[^\]]+)\]")
#: a generated fleet of the docs is run with at most this many vehicles (the README's 10,000
#: are timed by ``flotilla bench scale``; here the common metrics' pairwise distances would dominate)
FLEET_MAX = 200
SLOW = re.compile(r"flotilla bench|make bench|reproduce network|--executor ray")
BENCH = re.compile(r"flotilla bench|make bench")


def blocks() -> list[tuple[str, int, str, str]]:
    """(file, line, language, text) of every fenced block."""
    out = []
    for path in DOCS:
        lines = path.read_text().splitlines()
        k = 0
        while k < len(lines):
            m = re.match(r"^```(\S*)\s*$", lines[k])
            if m:
                start, lang = k, m.group(1)
                k += 1
                body = []
                while not lines[k].startswith("```"):
                    body.append(lines[k])
                    k += 1
                out.append((path.relative_to(ROOT).as_posix(), start + 1, lang, "\n".join(body)))
            k += 1
    return out


BLOCKS = blocks()


def _id(b: tuple[str, int, str, str]) -> str:
    return f"{b[0]}:{b[1]}:{b[2]}"


def _params(lang: str) -> list:
    return [
        pytest.param(b, id=_id(b), marks=[pytest.mark.slow] if SLOW.search(b[3]) else [])
        for b in BLOCKS
        if b[2] == lang
    ]


def test_every_block_names_its_language() -> None:
    bad = [_id(b) for b in BLOCKS if b[2] not in LANGS]
    assert not bad, f"blocks without one of {LANGS}: {bad}"
    assert {b[2] for b in BLOCKS} >= {"sh", "python", "toml"}


# -- the scratch folder and the processes -------------------------------------------------------
@pytest.fixture
def scratch(tmp_path: Path) -> Path:
    (tmp_path / "examples").symlink_to(ROOT / "examples", target_is_directory=True)
    (tmp_path / "my-scenario.toml").write_text((ROOT / "examples" / "two-followers-2d.toml").read_text())
    return tmp_path


def _env(site: Path | None = None, extra: list[Path] | None = None) -> dict[str, str]:
    env = dict(os.environ)
    paths = [str(p) for p in ([site] if site else []) + (extra or [])]
    env["PYTHONPATH"] = os.pathsep.join([*paths, env.get("PYTHONPATH", "")])
    env["MPLBACKEND"] = "Agg"
    return env


def _run(argv: list[str], cwd: Path, env: dict[str, str]) -> None:
    p = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT)
    assert p.returncode == 0, f"{shlex.join(argv)} failed:\n{p.stdout[-1500:]}\n{p.stderr[-3000:]}"


# -- making a documented command short --------------------------------------------------------
def _duration_for(target: str, cwd: Path, args: list[str]) -> float:
    """About 2 s of the scenario (at least one update period, and past any ``--kill``)."""
    data = scenario.read_dict(cwd / target if (cwd / target).is_file() else target)
    sets = [a for i, a in enumerate(args) if i and args[i - 1] == "--set"]
    scenario.apply_overrides(data, sets)
    dt = float(data["controller"]["update_period"])
    want = 2.0
    for i, a in enumerate(args[:-1]):
        if a == "--kill":
            times = args[i + 1].rpartition("@")[2].split(":")
            want = max(want, max(float(x) for x in times) + 1.0)
    given = float(data["duration"]) if "duration" in data else want  # none: the goals' default
    return max(dt, min(given, round(want / dt) * dt))


def short(args: list[str], cwd: Path) -> list[str]:
    """The documented ``flotilla`` arguments, made short (module docstring)."""
    cmd = args[0]
    a = list(args)

    def replace(flag: str, value: str) -> None:
        if flag in a:
            a[a.index(flag) + 1] = value
        else:
            a.extend([flag, value])

    if cmd in ("run", "agents"):
        for i, x in enumerate(a):
            m = re.fullmatch(r"vehicles\.count=(\d+)", x)
            if m and int(m.group(1)) > FLEET_MAX:
                a[i] = f"vehicles.count={FLEET_MAX}"
        if not any(x.startswith("duration=") for x in a):
            a += ["--set", f"duration={_duration_for(a[1], cwd, a)!r}"]
    elif cmd == "reproduce":
        replace("--seeds", "1")
    elif cmd == "bench":
        if "--quick" not in a:
            a.append("--quick")
        a.append("-q")
    elif cmd == "sweep":
        replace("--seeds", "1")
        if "--ray-address" in a:
            i = a.index("--ray-address")
            del a[i : i + 2]  # a local Ray instead of a running cluster
    if "--live" in a:  # the default port may be taken: a free one, as `--live 0` does
        i = a.index("--live")
        if i + 1 == len(a) or a[i + 1].startswith("--"):
            a.insert(i + 1, "0")
    if cmd == "animate":
        replace("--max-frames", "5")
    return a


def _variants(line: str) -> list[list[str]]:
    """The words of a line; an optional ``[--flag value]`` gives one variant without, one with it."""
    m = OPTIONAL.search(line)
    if not m:
        return [shlex.split(line)]
    return [shlex.split(line[: m.start()] + line[m.end() :]), shlex.split(line[: m.start()] + m.group(1) + line[m.end() :])]


def _make_recipe(target: str) -> list[str]:
    """The recipe lines of a Makefile target, with the recipes of the targets it ``$(MAKE)``s."""
    text = (ROOT / "Makefile").read_text()
    m = re.search(rf"^{re.escape(target)}:.*\n((?:\t.*\n?)+)", text, flags=re.M)
    assert m, f"no target {target!r} in the Makefile"
    out = []
    for ln in m.group(1).splitlines():
        ln = ln.strip().lstrip("@")
        out.append(ln)
        if ln.startswith("$(MAKE)"):
            for word in ln.split()[1:]:
                if not word.startswith("-") and "=" not in word:
                    out += _make_recipe(word)
    return out


def _install(spec: str, site: Path, extra: list[Path]) -> None:
    """``pip install -e SPEC`` as far as the following lines can tell (module docstring)."""
    m = re.fullmatch(r"\.\[([\w,-]+)\]", spec)
    if m:
        extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
        missing = [e for e in m.group(1).split(",") if e not in extras]
        assert not missing, f"pyproject.toml has no extra {missing}"
        return
    pkg = ROOT / spec
    meta = tomllib.loads((pkg / "pyproject.toml").read_text())["project"]
    dist = site / f"{meta['name'].replace('-', '_')}-{meta['version']}.dist-info"
    dist.mkdir(parents=True, exist_ok=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {meta['name']}\nVersion: {meta['version']}\n")
    lines = []
    for group, eps in meta.get("entry-points", {}).items():
        lines.append(f"[{group}]")
        lines += [f"{k} = {v}" for k, v in eps.items()]
    (dist / "entry_points.txt").write_text("\n".join(lines) + "\n")
    extra.append(pkg)


#: benchmark computations already run in this process: (plugins installed, suites, quick)
_DONE: set[tuple[object, ...]] = set()


def _bench_key(argv: list[str], env: dict[str, str]) -> tuple[object, ...]:
    """What a ``flotilla bench`` line computes: its suites (all when none) and ``--quick``."""
    suites = [w for k, w in enumerate(argv[1:], 1) if not w.startswith("-") and argv[k - 1] not in ("--out", "--json")]
    return (env["PYTHONPATH"].count(os.pathsep) > 1, tuple(sorted(suites)), "--quick" in argv)


def _flotilla(args: list[str], cwd: Path, env: dict[str, str]) -> None:
    argv = short(args, cwd)
    key = _bench_key(argv, env) if argv[0] == "bench" else None
    if key in _DONE:
        return  # e.g. `make bench` and `flotilla bench --quick` (module docstring)
    _run([sys.executable, "-m", "flotilla", *argv], cwd, env)
    if key is not None:
        _DONE.add(key)


def _lines(text: str) -> list[str]:
    out = []
    for raw in text.splitlines():
        line = raw.split(" #")[0].strip()
        if line and not line.startswith("#"):
            out.append(line)
    return out


def _shell_params() -> list:
    out = []
    for b in BLOCKS:
        if b[2] != "sh":
            continue
        for i, line in enumerate(_lines(b[3])):
            marks = [pytest.mark.slow] if SLOW.search(line) else []
            if BENCH.search(line):
                marks.append(pytest.mark.xdist_group("bench"))  # one worker: each suite runs once
            out.append(pytest.param(b, i, id=f"{_id(b)}:{i}", marks=marks))
    return out


def _outputs(line: str) -> list[str]:
    """The folders and files a line writes (``--out``; ``flotilla run NAME`` writes ``out/NAME``)."""
    w = shlex.split(OPTIONAL.sub("", line))
    out = [w[k + 1] for k, x in enumerate(w[:-1]) if x in ("--out", "--mcap", "--ros2")]
    if w[:2] == ["flotilla", "run"] and "--out" not in w and w[2] in scenario.builtin_names():
        out.append(f"out/{w[2]}")
    return out


def _shell_line(line: str, scratch: Path, site: Path, extra: list[Path]) -> None:
    for words in _variants(line):
        env = _env(site, extra)
        if words[0] == "flotilla":
            _flotilla(words[1:], scratch, env)
        elif words[:2] in (["make", "test"], ["make", "test-latest"]):
            recipe = " ".join(_make_recipe(words[1]) + _make_recipe("lint"))
            for tool in ("ruff", "mypy", "lint-imports", "pytest"):
                assert tool in recipe, f"make {words[1]} does not run {tool}"
        elif words[:2] == ["make", "lock"]:  # writes the lock files from PyPI: only its recipe is checked
            recipe = _make_recipe("lock")
            assert any("uv lock" in r for r in recipe), "make lock does not run uv lock"
            for name in ("bootstrap", "demo", "test", "bench"):
                assert any(f"{name}.txt" in r for r in recipe), f"make lock does not write {name}.txt"
        elif words[0] == "make":
            cmds = [r for r in _make_recipe(words[1]) if r.startswith("$(BIN)/flotilla")]
            assert cmds, f"make {words[1]} runs no flotilla command"
            for c in cmds:
                c = c.replace("$(BIN)/flotilla", "flotilla").replace("$(OUT)", "out/wang2011")
                _flotilla(shlex.split(c)[1:], scratch, env)
        elif words[:3] == ["pip", "install", "-e"]:
            _install(words[3], site, extra)
        elif words[0] == "ros2":
            for w in words:  # a bag an earlier line wrote
                if w.startswith("out/"):
                    assert (scratch / w / "metadata.yaml").is_file(), f"{w} is not a rosbag2 folder"
            if shutil.which("ros2") is None:
                pytest.skip("ROS 2 is not installed here (the bag it reads was checked)")
            _run(words, scratch, env)
        else:
            raise AssertionError(f"no rule to run {line!r}")


def _earlier(block: tuple[str, int, str, str], index: int) -> list[str]:
    """The shell lines of the same document before this one."""
    out: list[str] = []
    for b in BLOCKS:
        if b[0] == block[0] and b[2] == "sh" and b[1] < block[1]:
            out += _lines(b[3])
    return out + _lines(block[3])[:index]


#: what the lines run in this process wrote, by (the installs before it, the line): a copy
_WRITTEN: dict[tuple[str, ...], Path] = {}


@pytest.fixture(scope="session")
def written(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where :data:`_WRITTEN` keeps its copies."""
    return tmp_path_factory.mktemp("written")


def _keep(key: tuple[str, ...], outputs: list[str], scratch: Path, store: Path) -> None:
    """Copy what a line wrote (all of it, or nothing is kept) for the later tests that need it."""
    if key in _WRITTEN or not outputs or not all((scratch / o).exists() for o in outputs):
        return
    dest = store / str(len(_WRITTEN))
    for o in outputs:
        src, dst = scratch / o, dest / o
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_dir():
            shutil.copytree(src, dst, symlinks=True)
        else:
            shutil.copy2(src, dst)
    _WRITTEN[key] = dest


def _restore(key: tuple[str, ...], outputs: list[str], scratch: Path) -> bool:
    """Put a copy of what the line of ``key`` wrote into ``scratch``; False if there is none."""
    if key not in _WRITTEN:
        return False
    for o in outputs:
        src, dst = _WRITTEN[key] / o, scratch / o
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_dir():
            shutil.copytree(src, dst, symlinks=True, dirs_exist_ok=True)
        else:
            shutil.copy2(src, dst)
    return True


@pytest.mark.parametrize(("block", "index"), _shell_params())
def test_shell_line(block: tuple[str, int, str, str], index: int, scratch: Path, written: Path) -> None:
    """One line of a shell block, after the earlier lines of its document that it needs.

    Those are the installs and, transitively, the lines that write a folder or file it reads
    (run once per test process, then copied: module docstring).
    """
    line = _lines(block[3])[index]
    before = _earlier(block, index)
    needed = set(shlex.split(OPTIONAL.sub("", line)))
    chosen: list[str] = []
    for prev in reversed(before):
        if prev.startswith("pip install -e ") or needed & set(_outputs(prev)):
            chosen.insert(0, prev)
            needed |= set(shlex.split(OPTIONAL.sub("", prev)))
    site, extra = scratch / "site", []
    installs: list[str] = []
    for prev in chosen:
        key = (block[0], *installs, prev)
        if prev.startswith("pip install -e "):
            installs.append(prev)
        elif _restore(key, _outputs(prev), scratch):
            continue
        _shell_line(prev, scratch, site, extra)
        _keep(key, _outputs(prev), scratch, written)
    _shell_line(line, scratch, site, extra)
    _keep((block[0], *installs, line), _outputs(line), scratch, written)


@pytest.mark.parametrize("block", _params("python"))
def test_python_block(block: tuple[str, int, str, str], scratch: Path) -> None:
    _run([sys.executable, "-c", block[3]], scratch, _env())


@pytest.mark.parametrize("block", _params("toml"))
def test_toml_block(block: tuple[str, int, str, str]) -> None:
    data = tomllib.loads(block[3])
    if "duration" in data:  # a scenario
        sc = scenario.from_dict(data)
        dt = sc.controller.update_period
        simulate(scenario.from_dict({**data, "duration": max(dt, min(sc.duration, 1.0))}))
        return
    # a fragment of a pyproject.toml of the repository
    def contained(part: object, whole: object) -> bool:
        if isinstance(part, dict):
            return isinstance(whole, dict) and all(k in whole and contained(v, whole[k]) for k, v in part.items())
        return part == whole

    files = [ROOT / "pyproject.toml", *ROOT.glob("examples/*/pyproject.toml")]
    assert any(contained(data, tomllib.loads(f.read_text())) for f in files), (
        f"{_id(block)} is neither a scenario nor part of a pyproject.toml of the repository"
    )
