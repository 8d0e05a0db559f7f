"""docs/extending.md's worked example: a family of one's own, registered without editing flotilla.

``examples/proportional`` is a package with one control module and one family module and an
entry point in the group ``flotilla.families``. Installing it writes that entry point into a
``*.dist-info`` folder on the path; :func:`installed` does just that in a temporary folder (what
``pip install`` would do, without touching the environment), so the ``flotilla`` commands run
in fresh processes find the family exactly as they would after ``pip install``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flotilla import build, registry, scenario
from flotilla.cli import main
from flotilla.control import check_controller
from flotilla.errors import ScenarioError
from flotilla.sim import Result

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "proportional"
SCENARIO = EXAMPLE / "proportional.toml"
TIMEOUT = 300


def installed(site: Path) -> dict[str, str]:
    """The environment of a process that sees the example as if pip-installed (entry point included)."""
    dist = site / "flotilla_proportional-0.1.0.dist-info"
    dist.mkdir(parents=True, exist_ok=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: flotilla-proportional\nVersion: 0.1.0\n")
    (dist / "entry_points.txt").write_text(
        "[flotilla.families]\nproportional = flotilla_proportional.family:FAMILY\n"
    )
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(site), str(EXAMPLE), env.get("PYTHONPATH", "")])
    return env


def flotilla(args: list[str], env: dict[str, str], cwd: Path) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "flotilla", *args]
    return subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=TIMEOUT)


@pytest.fixture
def family():
    """The example family, registered in this process with a registration call (and removed after)."""
    sys.path.insert(0, str(EXAMPLE))
    try:
        from flotilla_proportional.family import FAMILY

        registry.register(FAMILY)
        yield FAMILY
    finally:
        registry.unregister("proportional")
        sys.path.remove(str(EXAMPLE))


def test_registered_by_a_call_it_runs_and_keeps_the_contract(family, tmp_path: Path) -> None:
    sc = scenario.load(SCENARIO)
    run, twin = build.build(sc), build.build(sc)
    states = dict(zip(run.simulator.vehicles, run.simulator.x0))
    for c, c2 in zip(run.simulator.controllers, twin.simulator.controllers, strict=True):
        check_controller(c, run.model, states, twin=c2)
    assert main(["run", str(SCENARIO), "--out", str(tmp_path / "run"), "-q"]) == 0
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["speed_max_used"] <= 1.5 + 1e-12  # controller.options.speed_max
    assert m["formation_error_final"] < 1e-3


def test_followers_error_decays_as_the_closed_form(family) -> None:
    """Unsaturated, a follower's relative error obeys e_{k+1} = (1 − kδ) e_k exactly.

    The leader starts on its constant-velocity reference, so its input never changes and
    the one announced an update earlier is the one it holds: the relative motion over one
    period is (u_f − u_l) δ = k δ (d − rel), the error shrinks by 1 − kδ per update. At
    update 0 nothing has arrived yet (a neighbour never heard from applies zero), so the
    law holds from update 1 on.
    """
    sc = scenario.load(SCENARIO, ["controller.options.speed_max=1000.0", "controller.options.gain=3.0"])
    r = build.simulate(sc)
    S = int(round(0.1 / (r.times[1] - r.times[0])))
    for f in ("2", "3"):
        e = np.linalg.norm(r.errors[::S, r.vehicles.index(f)], axis=1)
        want = e[1] * (1 - 3.0 * 0.1) ** np.arange(len(e) - 1)
        np.testing.assert_allclose(e[1:], want, rtol=1e-9, atol=1e-12)


def test_its_options_are_validated(family) -> None:
    with pytest.raises(ScenarioError, match=r"controller\.options\.gain"):
        scenario.load(SCENARIO, ["controller.options.gain=-1.0"])
    with pytest.raises(ScenarioError, match=r"controller\.options\.spin"):
        scenario.load(SCENARIO, ["controller.options.spin=1"])
    with pytest.raises(ScenarioError, match=r"controller\.options"):
        scenario.load("wang2011-sim1-relative", ["controller.options.gain=1.0"])


def test_unknown_without_registration() -> None:
    with pytest.raises(ScenarioError, match=r"unknown controller type .proportional."):
        scenario.load(SCENARIO)


def test_installed_run_agents_animate(tmp_path: Path) -> None:
    """Through the entry point only: ``flotilla run``, ``flotilla agents`` (a process per vehicle), ``flotilla animate``."""
    env = installed(tmp_path / "site")
    p = flotilla(["run", str(SCENARIO), "--out", "run", "-q"], env, tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert "speed_max_used" in m and m["formation_error_final"] < 1e-3
    p = flotilla(["agents", str(SCENARIO), "--out", "ag", "-q", "--no-figures"], env, tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    np.testing.assert_allclose(
        Result.load(tmp_path / "ag").states, Result.load(tmp_path / "run").states, atol=1e-9
    )
    ma = json.loads((tmp_path / "ag" / "metrics.json").read_text())
    assert ma["speed_max_used"] == pytest.approx(m["speed_max_used"], abs=1e-9)
    p = flotilla(["animate", "run", "--out", "run/anim.gif", "--max-frames", "5", "-q"], env, tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert (tmp_path / "run" / "anim.gif").stat().st_size > 0
