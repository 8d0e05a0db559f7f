"""The run figures mark what a control engineer looks for: starts, goals, one leader entry, the input bound."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

from flotilla import build, scenario
from flotilla.viz.figures import inputs, positions


def _line(ax: object, label: str) -> object:
    found = [ln for ln in ax.get_lines() if ln.get_label() == label]  # type: ignore[attr-defined]
    assert len(found) == 1, [ln.get_label() for ln in ax.get_lines()]  # type: ignore[attr-defined]
    return found[0]


@pytest.mark.parametrize("n", [4, 60])
def test_positions_mark_every_start_and_goal(n: int) -> None:
    r = build.simulate(scenario.load("swap-circle", [f"vehicles.count={n}", "duration=1.0"]))
    fig = positions(r)
    ax = fig.axes[0]
    starts = _line(ax, "starts")
    np.testing.assert_array_equal(starts.get_xdata(), r.states[0, :, 0])  # type: ignore[attr-defined]
    np.testing.assert_array_equal(starts.get_ydata(), r.states[0, :, 1])  # type: ignore[attr-defined]
    goals = _line(ax, "goals")
    np.testing.assert_allclose(np.c_[goals.get_xdata(), goals.get_ydata()], np.asarray(r.meta["goals"])[:, :2])  # type: ignore[attr-defined]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert len(labels) == len(set(labels))  # no entry twice
    if n > 10:  # a large fleet: one entry for all its leaders, not one per leader
        assert sum(lab.startswith("leader") for lab in labels) == 1


def test_inputs_draw_the_bound_the_controller_keeps() -> None:
    sc = scenario.load("scale", ["vehicles.count=5", "duration=2.0"])
    assert sc.controller.u_max is not None
    r = build.simulate(sc)
    ax = inputs(r).axes[0]
    bound = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert sorted(float(ln.get_ydata()[0]) for ln in bound) == [-sc.controller.u_max, sc.controller.u_max]
    assert np.abs(r.inputs).max() <= sc.controller.u_max + 1e-9  # and the inputs keep it
    unbounded = build.simulate(scenario.load("wang2011-sim1-relative", ["duration=1.0"]))
    assert not [ln for ln in inputs(unbounded).axes[0].get_lines() if ln.get_linestyle() == "--"]
