"""The run figures mark what a control engineer looks for, for every family, at N = 4 and N = 1,000.

Each figure is read back through its artists (lines, markers, legend entries, labels) and
compared with numbers computed here from the run's arrays or from the scenario itself:
starts, goals and who reached them, time marks at round times, reference places, the
closest approach and the contacts (brute force over every pair and log step), ±u_max,
speeds against ``v_max``, and the place error against the depth in the chain (from the
scenario's offsets). A family whose schema lists its vehicles one by one (Fukushima's
MIQP, the wheeled robots) is drawn at N = 1,000 from its own 4-vehicle run tiled 250
times side by side: the figures read only the :class:`Result`, so this tests them on
that family's result layout at that size.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pytest

from flotilla import build, scenario
from flotilla.collisions import GOAL_TOLERANCE, pair_contacts
from flotilla.sim.result import Result
from flotilla.viz.figures import (
    MAX_SERIES,
    chain,
    inputs,
    positions,
    round_step,
    run_figures,
    speed,
    subsample,
)

#: the runs are cached per worker: keep this module's tests on one
pytestmark = pytest.mark.xdist_group("figures")


@pytest.fixture(autouse=True)
def _close_figures() -> Any:
    yield
    plt.close("all")


#: one built-in of each family, run short: (family, scenario, --set lines)
SMALL = {
    "drhc-swap": ("swap-circle", ["vehicles.count=4", "duration=6.0"]),
    "drhc-chain": ("scale", ["vehicles.count=4", "duration=2.0"]),
    "consensus": ("elkamel2009-obstacle", ["duration=2.0"]),
    "fukushima": ("fukushima2005-four", ["duration=2.0"]),
    "wheeled": ("kamel2015-triangle", ["duration=4.0"]),
}


def _labels(ax: Any) -> list[str]:
    return [t.get_text() for t in ax.get_legend().get_texts()]


def _line(ax: Any, label: str) -> Any:
    found = [ln for ln in ax.get_lines() if ln.get_label() == label]
    assert len(found) == 1, [ln.get_label() for ln in ax.get_lines()]
    return found[0]


def _line_starting(ax: Any, prefix: str) -> Any | None:
    found = [ln for ln in ax.get_lines() if str(ln.get_label()).startswith(prefix)]
    assert len(found) <= 1, [ln.get_label() for ln in found]
    return found[0] if found else None


def _xy(line: Any) -> np.ndarray:
    return np.c_[np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)]


#: the Result arrays with a column per controller
PER_CONTROLLER = ("costs", "stage_costs", "solve_times", "iterations", "fallbacks", "statuses", "error_norms")


def _tile(r: Result, copies: int) -> Result:
    """``copies`` copies of a run side by side along x (each shifted past the last), renamed."""
    pos = list(r.position_indices)
    width = float(np.ptp(r.states[:, :, pos[0]])) + 10.0
    shift = np.zeros(r.states.shape[2])
    shift[pos[0]] = width

    def ids(c: int) -> list[str]:
        return [f"{v}.{c}" for v in r.vehicles]

    def name(v: str, c: int) -> str:
        return f"{v}.{c}" if v in r.vehicles else v  # a virtual leader keeps its name

    states = np.concatenate([r.states + c * shift for c in range(copies)], axis=1)
    meta = dict(r.meta)
    meta["pairs"] = [[name(f, c), name(j, c)] for c in range(copies) for f, j in r.meta.get("pairs", [])]
    meta["leaders"] = [name(v, c) for c in range(copies) for v in r.meta.get("leaders", [])]
    if "radii" in meta:
        meta["radii"] = list(r.meta["radii"]) * copies
    if r.meta.get("goals") is not None:
        G = np.asarray(r.meta["goals"], float)
        meta["goals"] = np.concatenate([G + c * np.r_[width, np.zeros(G.shape[1] - 1)] for c in range(copies)]).tolist()
    tile = lambda a, axis: np.concatenate([a] * copies, axis=axis)  # noqa: E731
    return dataclasses.replace(
        r,
        vehicles=tuple(v for c in range(copies) for v in ids(c)),
        controllers=tuple(tuple(f"{v}.{c}" for v in vs) for c in range(copies) for vs in r.controllers),
        states=states,
        inputs=tile(r.inputs, 1),
        errors=tile(r.errors, 1),
        plans=tile(r.plans, 1),
        compat_excess=tile(r.compat_excess, 1),
        **{k: tile(getattr(r, k), 1) for k in PER_CONTROLLER},
        meta=meta,
    )


def _consensus_file(tmp: Path, n: int) -> Path:
    """A consensus line of ``n`` agents capturing a target (each agent uses the one before it)."""
    lines = ['name = "consensus-line"', "duration = 0.2", "seed = 0",
             "[model]", 'type = "single_integrator"', "dimension = 2"]  # fmt: skip
    for k in range(1, n + 1):
        lines += ["[[vehicles]]", f'id = "{k}"', f"position = [{-14.0 - 0.1 * (k % 7)}, {1.5 * k}]"]
    nb = ", ".join(f'"{k}" = ["{"target" if k == 1 else k - 1}"]' for k in range(1, n + 1))
    cf = ", ".join(f'"{k}" = [0.0, {float(k)}]' for k in range(1, n + 1))
    lines += ["[target]", "position = [0.0, 0.0]", "velocity = [0.0, 0.0]",
              "[controller]", 'type = "consensus"', "update_period = 0.01", "[controller.consensus]",
              f"neighbors = {{ {nb} }}", f"configuration = {{ {cf} }}", "gain = 1.0", "capture_radius = 0.05",
              "[sim]", "plant_step = 0.01"]  # fmt: skip
    p = tmp / "consensus-line.toml"
    p.write_text("\n".join(lines))
    return p


_RUNS: dict[tuple[str, int], Result] = {}


def run_of(family: str, n: int, tmp: Path) -> Result:
    """The run of ``family`` with ``n`` vehicles (cached over the module: the runs are the slow part)."""
    key = (family, n)
    if key not in _RUNS:
        name, sets = SMALL[family]
        if n == 4:
            r = build.simulate(scenario.load(name, sets))
        elif family == "drhc-swap":
            r = build.simulate(scenario.load("swap-circle", ["vehicles.count=1000", "duration=1.0"]))
        elif family == "drhc-chain":
            r = build.simulate(scenario.load("scale", ["vehicles.count=1000", "duration=2.0"]))
        elif family == "consensus":
            r = build.simulate(scenario.load(str(_consensus_file(tmp, 1000))))
        else:
            small = run_of(family, 4, tmp)
            r = _tile(small, -(-1000 // len(small.vehicles)))
        _RUNS[key] = r
    return _RUNS[key]


def _brute_approach(r: Result) -> tuple[float, int]:
    """The smallest clearance over every pair and log step, and the pairs that ever touch."""
    P = r.states[:, :, list(r.position_indices)]
    radii = np.asarray(r.meta["radii"], float)
    best, touched = np.inf, 0
    V = P.shape[1]
    for i in range(V - 1):
        d = np.linalg.norm(P[:, i + 1 :] - P[:, i : i + 1], axis=2) - radii[i] - radii[i + 1 :]
        best = min(best, float(d.min()))
        touched += int((d < 0).any(axis=0).sum())
    return best, touched


CASES = [(f, n) for f in SMALL for n in (4, 1000)]


@pytest.mark.parametrize(("family", "n"), CASES, ids=[f"{f}-{n}" for f, n in CASES])
def test_positions_mark_starts_goals_times_places_and_approaches(family: str, n: int, tmp_path: Path) -> None:
    r = run_of(family, n, tmp_path)
    ax = positions(r).axes[0]
    V, pos = len(r.vehicles), list(r.position_indices)
    labels = _labels(ax)
    assert len(labels) == len(set(labels))  # no entry twice
    assert len(labels) <= 12
    if V > MAX_SERIES and r.meta.get("leaders"):
        assert sum(lab.startswith("leader") for lab in labels) == 1
    oned = len(pos) == 1
    if not oned:
        np.testing.assert_array_equal(_xy(_line(ax, "starts")), r.states[0][:, pos[:2]])
        # time marks: on each drawn path at every multiple of a round step
        marks = _line_starting(ax, "every ")
        assert marks is not None
        dt = float(re.match(r"every ([0-9.e+-]+) s", marks.get_label()).group(1))  # type: ignore[union-attr]
        assert dt == round_step(float(r.times[-1] - r.times[0]))
        n_marks = int(np.floor((r.times[-1] - r.times[0]) / dt + 1e-9))
        drawn = V if V <= MAX_SERIES else None
        pts = _xy(marks)
        if drawn is not None:
            assert len(pts) == n_marks * drawn
        k = [int(np.argmin(np.abs(r.times - (r.times[0] + m * dt)))) for m in range(1, n_marks + 1)]
        on_paths = r.states[k][:, :, pos[:2]].reshape(-1, 2)
        d = np.min(np.linalg.norm(pts[:, None, :] - on_paths[None, :, :], axis=2), axis=1)
        assert d.max() < 1e-9  # every mark is a vehicle's position at a marked time
    goals = r.meta.get("goals")
    if goals is not None:
        G = np.asarray(goals, float)
        np.testing.assert_allclose(_xy(_line(ax, "goals")), G[:, :2])
        reached = np.linalg.norm(r.states[-1][:, pos[: G.shape[1]]] - G, axis=1) <= GOAL_TOLERANCE
        ok, bad = _line_starting(ax, "reached"), _line_starting(ax, "not reached")
        assert (0 if ok is None else len(_xy(ok))) == int(reached.sum())
        assert (0 if bad is None else len(_xy(bad))) == int((~reached).sum())
    elif not oned:
        ref = _line_starting(ax, "reference places")
        assert ref is not None
        np.testing.assert_allclose(_xy(ref), (r.states[-1] - r.errors[-1])[:, pos[:2]])
    else:
        assert _line_starting(ax, "references") is not None
    if r.meta.get("radii") is not None:
        closest = _line_starting(ax, "closest: clearance ")
        assert closest is not None
        shown = float(re.search(r"clearance (-?[0-9.e+-]+) m", closest.get_label()).group(1))  # type: ignore[union-attr]
        if "every" not in closest.get_label():  # every log step seen: the run's exact figures
            if V <= 200:
                best, touched = _brute_approach(r)
            else:  # the metrics' KD-tree path
                touched, _, best, _ = pair_contacts(r.states[:, :, pos], np.asarray(r.meta["radii"], float))
            assert shown == pytest.approx(best, rel=5e-3, abs=1e-6)  # 3 figures
            contacts = _line_starting(ax, "contacts")
            assert (0 if contacts is None else len(_xy(contacts))) == touched


@pytest.mark.parametrize(("family", "n"), CASES, ids=[f"{f}-{n}" for f, n in CASES])
def test_inputs_and_speeds_draw_bounds_and_units(family: str, n: int, tmp_path: Path) -> None:
    r = run_of(family, n, tmp_path)
    ax = inputs(r).axes[0]
    labels = _labels(ax)
    assert len(labels) == len(set(labels))
    u_max = r.meta.get("u_max")
    bound = sorted(float(ln.get_ydata()[0]) for ln in ax.get_lines() if ln.get_linestyle() == "--" and
                   not str(ln.get_label()).endswith(": max"))  # fmt: skip
    assert bound == ([] if u_max is None else [-u_max, u_max])
    if u_max is not None:
        assert np.abs(r.inputs).max() <= u_max + 1e-9  # and the inputs keep it
    if all(name.startswith("a") and len(name) == 2 for name in r.input_names):  # double integrators
        assert ax.get_ylabel() == "input (m/s²)"
    fig = speed(r)
    vel = list(r.velocity_indices)
    if not vel:
        assert fig is None
        return
    assert fig is not None
    sax = fig.axes[0]
    assert sax.get_ylabel() == "speed (m/s)"
    S = np.linalg.norm(r.states[:, :, vel], axis=2)
    if len(r.vehicles) <= MAX_SERIES:
        for v, vid in enumerate(r.vehicles):
            np.testing.assert_allclose(_line(sax, f"vehicle {vid}").get_ydata(), S[:, v])
    else:
        np.testing.assert_allclose(_line_starting(sax, f"{len(r.vehicles)} vehicles: max").get_ydata(), S.max(axis=1))  # type: ignore[union-attr]
    v_max = r.meta.get("v_max")
    vline = _line_starting(sax, "v_max")
    assert (vline is None) == (v_max is None)


TREE = ["vehicles.count=40", "vehicles.topology=tree", "model.dimension=2", "vehicles.shape=grid",
        'formation.phases=[{start=0.0, leader_velocity={"0"=[1.0,0.5]}}]', "duration=2.0"]  # fmt: skip


@pytest.mark.parametrize("n", [4, 1000, "tree"])
def test_chain_shows_the_place_error_at_each_depth(n: int | str, tmp_path: Path) -> None:
    """The chain figure against place errors computed from the scenario's own offsets."""
    sets = TREE if n == "tree" else [f"vehicles.count={n}", "duration=2.0"]
    sc = scenario.load("scale", sets)
    r = build.simulate(sc) if n == "tree" else run_of("drhc-chain", int(n), tmp_path)
    ax = chain(r).axes[0]  # type: ignore[union-attr]
    # the desired position of the follower at depth d: the leader's plus d offsets
    offsets = {v.id: np.asarray(v.offset, float) for v in sc.vehicles if v.offset is not None}
    leader_of = {v.id: v.leader for v in sc.vehicles}
    index = {v: k for k, v in enumerate(r.vehicles)}
    q = r.states[-1][:, list(r.position_indices)]
    at_depth: dict[int, list[float]] = {}
    for vid in offsets:
        d, want, j = 0, np.zeros_like(q[0]), vid
        while leader_of[j] is not None:
            want, j, d = want + offsets[j], leader_of[j], d + 1
        at_depth.setdefault(d, []).append(float(np.linalg.norm(q[index[vid]] - q[index[j]] - want)))
    lines = [ln for ln in ax.get_lines() if ln.get_color() == ax.get_lines()[-1].get_color()]
    last = _line_starting(ax, f"t = {r.times[-1]:.3g} s")
    assert last is not None
    depths = np.asarray(last.get_xdata())
    np.testing.assert_array_equal(depths, sorted(at_depth))
    if n != "tree":
        np.testing.assert_array_equal(depths, np.arange(1, int(n) + 1))
    np.testing.assert_allclose(last.get_ydata(), [max(at_depth[int(d)]) for d in depths], atol=1e-9)
    if n == "tree":  # several followers per depth: the medians, dotted, in the last time's colour
        med = [ln for ln in lines if ln.get_linestyle() == ":"]
        assert len(med) == 1
        np.testing.assert_allclose(med[0].get_ydata(), [np.median(at_depth[int(d)]) for d in depths], atol=1e-9)
    assert chain(run_of("consensus", 4, tmp_path)) is None  # no leader-follower tree


def test_run_figures_write_the_marked_set(tmp_path: Path) -> None:
    r = run_of("drhc-chain", 4, tmp_path)
    names = [p.name for p in run_figures(r, tmp_path / "run")]
    assert names == ["positions.png", "formation_error.png", "inputs.png", "cost.png", "speed.png", "chain.png"]
    for p in names:
        assert (tmp_path / "run" / p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cons = [p.name for p in run_figures(run_of("consensus", 4, tmp_path), tmp_path / "cons")]
    assert cons == ["positions.png", "formation_error.png", "inputs.png", "cost.png"]


def test_subsample_keeps_both_ends() -> None:
    for n in (1, 5, 40, 41, 1000):
        idx = subsample(n)
        assert idx[0] == 0 and idx[-1] == n - 1 and len(idx) == min(n, 40)
        assert np.all(np.diff(idx) > 0)
