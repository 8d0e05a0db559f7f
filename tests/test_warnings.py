"""The warnings of :mod:`flotilla.warn`: for every check, one run that must warn and one that must not.

Each case runs ``flotilla run`` in process (short runs) and reads both what it printed and the
``warnings`` of its ``metrics.json``. The goal checks whose runs would be long (deadlocks,
livelocks) use trajectories written down in closed form, whose answer is known before the
metric runs; ``messages_rejected`` is checked on a real attack in tests/test_runtime_security.py.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from flotilla import warn
from flotilla.cli import main
from flotilla.collisions import trajectory_metrics
from flotilla.reproduce.common import warning_summary

ROOT = Path(__file__).resolve().parents[1]
BASE = "wang2011-sim1-relative"

#: two tree formations (roots a, b), a chain of two followers each; at 10 s the last follower of
#: each tree changes its own offset. Its error is then its own step, not one passed down the chain
#: (the run of the issue that warned string_gain 2.35 > 1)
TREES = """
name = "two-trees-step"
duration = 16.0
[model]
type = "double_integrator"
dimension = 2
[[vehicles]]
id = "a"
position = [0.0, 0.0]
[[vehicles]]
id = "a1"
position = [-2.0, 0.0]
leader = "a"
[[vehicles]]
id = "a2"
position = [-4.0, 0.0]
leader = "a1"
[[vehicles]]
id = "b"
position = [0.0, 10.0]
[[vehicles]]
id = "b1"
position = [-2.0, 10.0]
leader = "b"
[[vehicles]]
id = "b2"
position = [-4.0, 10.0]
leader = "b1"
[[formation.phases]]
start = 0.0
offsets = { a1 = [-2.0, 0.0], a2 = [-2.0, 0.0], b1 = [-2.0, 0.0], b2 = [-2.0, 0.0] }
leader_velocity = { a = [1.0, 0.0], b = [1.0, 0.0] }
[[formation.phases]]
start = 10.0
offsets = { a1 = [-2.0, 0.0], a2 = [-2.0, 2.0], b1 = [-2.0, 0.0], b2 = [-2.0, -2.0] }
[controller]
update_period = 0.2
horizon = 2.0
kappa = 25.0
u_max = 2.0
"""

#: a wheeled leader (FL-MPC, body radius 0.2 m) whose path runs through a 1 m box at BOX
WHEELED = """
name = "wheeled-box"
duration = 8.0
[model]
type = "unicycle"
dimension = 2
v_max = 1.0
omega_max = 3.141592653589793
body_radius = 0.2
[[vehicles]]
id = "1"
position = [0.0, 0.0]
heading = 0.0
[[vehicles]]
id = "2"
position = [-1.0, -1.0]
heading = 0.0
leader = "1"
[leaders.1]
path = { type = "line", start = [0.0, 0.0], velocity = [0.5, 0.0] }
[formation]
frame = "world"
[[formation.phases]]
start = 0.0
offsets = { "2" = [-1.0, -1.0] }
[[obstacles]]
shape = "box"
center = BOX
size = [1.0, 1.0]
[controller]
type = "fblin_mpc"
update_period = 0.05
"""

#: 1-D: two followers of a standing leader swap places at 1 s, so they must pass through each other
CROSS = """
name = "cross"
duration = 4.0
[model]
type = "double_integrator"
dimension = 1
[[vehicles]]
id = "a"
position = [0.0]
[[vehicles]]
id = "b"
position = [-1.0]
leader = "a"
[[vehicles]]
id = "c"
position = [-2.0]
leader = "a"
[[formation.phases]]
start = 0.0
offsets = { b = [-1.0], c = [-2.0] }
leader_velocity = { a = [0.0] }
[[formation.phases]]
start = 1.0
offsets = { b = [-2.0], c = [-1.0] }
[controller]
update_period = 0.2
horizon = 2.0
kappa = 25.0
u_max = 2.0
"""

SCALE_PRED = ['controller.topology="predecessor"', 'controller.input_reference="none"']
SWAP4 = ["vehicles.count=4", 'controller.avoidance.mode="off"']

#: check -> (scenario and overrides of a run that must warn, of one that must not)
CASES: dict[str, tuple[tuple[str, list[str]], tuple[str, list[str]]]] = {
    # Seiler, Pant & Hedrick: predecessor following with constant spacing amplifies link errors
    "string_gain": (("scale", ["vehicles.count=20", "duration=8.0", *SCALE_PRED]), ("TREES", [])),
    "place_drift": ((BASE, ["duration=3.0"]), ("scale", ["vehicles.count=12", "duration=2.0"])),
    "vehicle_collisions": (("CROSS", []), ("CROSS", ["formation.phases.1.start=3.9"])),
    "obstacle_collisions": (("WHEELED", ["obstacles.0.center=[2.0, 0.0]"]), ("WHEELED", ["obstacles.0.center=[2.0, 5.0]"])),
    "unfinished": (("swap-circle", [*SWAP4, "duration=3.0"]), ("swap-circle", SWAP4)),
    "updates_down": (
        (BASE, ["duration=3.0", 'network.outages=[{vehicle = "2", start = 1.0, end = 2.0}]']),
        (BASE, ["duration=3.0"]),
    ),
}


def _run(tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, sets: list[str]) -> tuple[list[str], list[str]]:
    """``flotilla run``: the names in its metrics.json's warnings, and its warning lines on stderr."""
    if name in ("TREES", "WHEELED", "CROSS"):
        path = tmp_path / f"{name.lower()}.toml"
        path.write_text({"TREES": TREES, "CROSS": CROSS, "WHEELED": WHEELED.replace("BOX", "[2.0, 0.0]")}[name])
        name = str(path)
    out = tmp_path / f"out{len(list(tmp_path.iterdir()))}"
    args = ["run", name, "--out", str(out), "--no-figures", "-q"]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 0
    err = capsys.readouterr().err
    ws = json.loads((out / "metrics.json").read_text())["warnings"]
    lines = [ln for ln in err.splitlines() if ln.startswith("flotilla: warning: ")]
    assert lines == warn.lines(ws)  # printed: one line per warning of metrics.json, in order
    for w in ws:
        assert w["value"] > w["threshold"] and "\n" not in w["message"]
    return [w["name"] for w in ws], lines


@pytest.mark.parametrize("check", list(CASES))
def test_must_warn(check: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    names, _ = _run(tmp_path, capsys, *CASES[check][0])
    assert check in names


@pytest.mark.parametrize("check", list(CASES))
def test_must_not_warn(check: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    names, _ = _run(tmp_path, capsys, *CASES[check][1])
    assert check not in names


def test_an_own_offset_step_is_not_string_instability(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The same two trees without the step fit the same gain as with it (≤ 1): the step is left out."""
    names, _ = _run(tmp_path, capsys, "TREES", [])
    with_step = json.loads(next(tmp_path.glob("out*/metrics.json")).read_text())
    assert with_step["string_gain"] is not None and with_step["string_gain"] < 1.0
    assert "string_gain" not in names
    # the follower's error after its step is its own offset change (2 m), far above what it inherited
    assert with_step["place_error_max"] == pytest.approx(2.0, abs=0.01)


def test_a_wheeled_obstacle_hit_is_not_called_a_vehicle_pair(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    names, lines = _run(tmp_path, capsys, "WHEELED", [])
    m = json.loads(next(tmp_path.glob("out*/metrics.json")).read_text())
    assert m["collisions"] > 0 and m["obstacle_collisions"] == 1 and m["vehicle_collisions"] == 0
    assert names == ["obstacle_collisions"]
    assert not any("pairs of vehicles" in ln for ln in lines)


def _closed_form(stall: bool) -> dict[str, object]:
    """Two vehicles driving 1 m/s to goals 10 m away; with ``stall`` the second stops 4 m short for 8 s
    (a deadlock) and the first circles 2 m from its goal for 8 s (a livelock: no progress, not stopped)."""
    t = np.round(np.arange(0.0, 30.0 + 1e-9, 0.02), 10)
    goals = np.array([[10.0, 0.0], [5.0, 10.0]])
    P = np.zeros((t.size, 2, 2))
    s = np.minimum(t, 10.0)
    P[:, 0, 0] = s
    P[:, 1, 0] = 5.0
    P[:, 1, 1] = s
    if stall:
        w = (t > 8.0) & (t < 16.0)
        phi = 2 * np.pi * (t[w] - 8.0) / 4.0
        P[w, 0] = goals[0] + 2.0 * np.stack([-np.cos(phi), np.sin(phi)], axis=1)
        P[(t >= 6.0) & (t < 14.0), 1] = [5.0, 6.0]
        P[t >= 14.0, 1, 1] = np.minimum(6.0 + (t[t >= 14.0] - 14.0), 10.0)
    V = np.gradient(P, t, axis=0)
    return trajectory_metrics(t, P, V, np.full(2, 0.25), goals)


@pytest.mark.parametrize("check", ["deadlocks", "livelocks"])
def test_goal_checks_on_closed_form_trajectories(check: str) -> None:
    stalled, clean = _closed_form(True), _closed_form(False)
    assert stalled[check] >= 1 and clean[check] == 0 and clean["unfinished"] == 0
    assert check in [w["name"] for w in warn.check(stalled)]
    assert warn.check(clean) == []


def test_rejected_messages_are_warned_and_none_is_not() -> None:
    """The check reads every ``rejected_*`` counter of the run's network metrics (a real attack:
    tests/test_runtime_security.py, insecure mode)."""
    m = {"network": {"rejected_replay": 99, "rejected_signature": 0, "delivered": 500}}
    (w,) = warn.check(m)
    assert w["name"] == "messages_rejected" and w["value"] == 99 and "rejected_replay 99" in w["message"]
    assert "rejected_signature" not in w["message"]
    assert warn.check({"network": {"rejected_replay": 0, "delivered": 500}}) == []


@pytest.mark.parametrize(
    ("sets", "key"),
    [
        (["vehicles.spacing=0.4"], "vehicles.spacing"),  # places closer than 2 radius = 0.5 m
        (["vehicles.spacing=0.6", "vehicles.jitter=0.3"], "vehicles.jitter"),  # a start moved into contact
    ],
)
def test_a_generated_fleet_that_would_start_in_contact_is_refused(
    sets: list[str], key: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["run", "scale", "--out", str(tmp_path / "o"), "-q", "--set", "vehicles.count=30",
                 *[x for s in sets for x in ("--set", s)]])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith(f"flotilla: error: {key}:"), err
    assert "2 radius = 0.5 m" in err[0]
    # the start the check refused, measured independently: some pair within 2 radius
    from scipy.spatial.distance import pdist

    from flotilla.formation.generate import generate_fleet

    spacing = float(sets[0].split("=")[1])
    jitter = float(sets[1].split("=")[1]) if len(sets) > 1 else 0.0
    assert pdist(generate_fleet(30, spacing=spacing, jitter=jitter, seed=0).positions).min() < 0.5


def test_every_check_is_documented_with_its_threshold() -> None:
    text = (ROOT / "docs" / "scenarios.md").read_text()
    section = text[text.index("### Warnings") :]
    for c in warn.CHECKS:
        row = re.search(rf"^\| `{c.name}` \|.*$", section, re.M)
        assert row, c.name
    assert {c.name for c in warn.CHECKS} >= set(CASES) | {"deadlocks", "livelocks", "messages_rejected"}


def test_sweep_warns_per_row_and_summarised(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sw"
    code = main(["sweep", BASE, "--grid", "duration=1.0,3.0", "--workers", "1", "--out", str(out), "-q", "--no-figures"])
    assert code == 0
    err = capsys.readouterr().err
    rows = {r["duration"]: r for r in csv.DictReader((out / "results.csv").open())}
    assert rows["3"]["warnings"] == "place_drift" and rows["1"]["warnings"] == ""
    assert "flotilla: warning: place_drift in 1 of 2 runs (duration=3.0 seed=0)" in err.splitlines()


def test_reproduce_summarises_its_runs_warnings(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for k, d in enumerate(("1.0", "3.0", "3.0")):
        assert main(["run", BASE, "--out", str(tmp_path / "runs" / f"r{k}"), "--set", f"duration={d}", "-q", "--no-figures"]) == 0
    assert warning_summary(tmp_path) == ["flotilla: warning: place_drift in 2 of 3 runs (r1, r2)"]
