"""State limits in closed loop: the speed on the plant's log step, the soft rows, every family path."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flotilla.build import build
from flotilla.cli import main
from flotilla.control.drhc.batched import BatchedDRHC
from flotilla.control.drhc.controller import DRHCController
from flotilla.metrics import LIMIT_TOL, compute, speeds
from flotilla.scenario import from_dict, load

TOL = 1e-6


def two_leaders(starts: list[list[float]], goals: list[list[float]], v_max: float, **extra: Any) -> dict[str, Any]:
    """Two 2-D leaders (each its own goal) and a follower of the first, relative model."""
    data: dict[str, Any] = {
        "name": "limits",
        "description": "state limits",
        "duration": 6.0,
        "seed": 0,
        "model": {"type": "double_integrator", "dimension": 2, "v_max": v_max},
        "vehicles": [
            {"id": "a", "position": starts[0]},
            {"id": "b", "position": starts[1]},
            {"id": "c", "position": [starts[0][0] - 1.0, starts[0][1]], "leader": "a", "offset": [-1.0, 0.0]},
        ],
        "leaders": {
            "a": {"waypoints": [[0.0, *starts[0]], [2.0, *goals[0]]]},
            "b": {"waypoints": [[0.0, *starts[1]], [2.0, *goals[1]]]},
        },
        "formation": {"phases": [{"start": 0.0}]},
        "controller": {"type": "drhc", "update_period": 0.2, "horizon": 2.0, "kappa": 50.0, "u_max": 4.0},
    }
    for k, v in extra.items():
        data.setdefault(k, {}).update(v) if isinstance(v, dict) else data.__setitem__(k, v)
    return data


def run(data: dict[str, Any]) -> tuple[Any, dict[str, Any], Any]:
    b = build(from_dict(data))
    r = b.simulator.run()
    return r, compute(r), b


coord = st.floats(-10, 10, allow_nan=False)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    sa=st.tuples(coord, coord), sb=st.tuples(coord, coord), ga=st.tuples(coord, coord), gb=st.tuples(coord, coord),
    vmax=st.floats(0.3, 2.0),
)
def test_the_logged_speed_never_exceeds_v_max(sa: Any, sb: Any, ga: Any, gb: Any, vmax: float) -> None:
    """Random starts and far goals (reached at up to ~7 m/s by the references): on the plant's
    log step no vehicle, leader or relative-model follower, is ever faster than v_max."""
    r, m, b = run(two_leaders([list(sa), list(sb)], [list(ga), list(gb)], vmax))
    sp = speeds(r)
    assert sp.max() <= vmax + TOL
    assert m["speed_violations"] == 0 and m["speed_max"] <= vmax + TOL
    assert m["fallbacks"] == 0
    for c in b.parts.controllers:  # the measured state was always inside: never soft
        assert isinstance(c, DRHCController) and c._limited is not None
        assert c._limited.counts["soft"] == 0 and c._limited.counts["retried"] == 0


def test_the_bound_binds_and_without_it_the_vehicles_are_faster() -> None:
    data = two_leaders([[0.0, 0.0], [0.0, 5.0]], [[10.0, 0.0], [-8.0, 5.0]], 1.0)
    _, m, _ = run(data)
    free = two_leaders([[0.0, 0.0], [0.0, 5.0]], [[10.0, 0.0], [-8.0, 5.0]], 1.0)
    del free["model"]["v_max"]
    r0, m0, _ = run(free)
    assert m["speed_max"] == pytest.approx(1.0, abs=1e-3)  # the polygon's vertices touch v_max
    assert speeds(r0).max() > 2.0
    assert "speed_violations" not in m0 and "speed_max" not in m0  # no bound: the metrics as before


def test_soft_rows_only_while_the_measured_state_is_outside() -> None:
    """A vehicle that starts at 3 m/s with v_max = 1 m/s: soft rows (no input can keep the first
    steps below v_max), counted as violations on the log, until it has slowed down; then hard."""
    data = two_leaders([[0.0, 0.0], [0.0, 5.0]], [[5.0, 0.0], [-5.0, 5.0]], 1.0)
    data["vehicles"][0]["velocity"] = [3.0, 0.0]
    r, m, b = run(data)
    a = next(c for c in b.parts.controllers if c.vehicles == ("a",))
    counts = a._limited.counts
    sp = speeds(r)[:, 0]
    over = np.flatnonzero(sp > 1.0 + LIMIT_TOL)
    # u_max = 4 m/s²: from 3 m/s to 1 m/s takes 0.5 s, so two to three updates start outside
    assert 2 <= counts["soft"] <= 3
    assert counts["retried"] == 0 and counts["hard"] == r.update_times.size - counts["soft"]
    assert m["speed_violations"] >= over.size > 0
    assert r.times[over].max() < 0.2 * (counts["soft"] + 1)  # over the bound only in the soft updates
    assert np.all(np.diff(sp[: over.max() + 1]) <= 1e-9)  # braking the whole time it is over
    assert sp[over.max() + 1 :].max() <= 1.0 + TOL  # and never over again
    for c in b.parts.controllers:
        if c is not a:
            assert c._limited.counts["soft"] == 0


def test_workspace_holds_on_the_log_step() -> None:
    data = two_leaders([[0.0, 0.0], [0.0, 2.0]], [[10.0, -6.0], [-9.0, 9.0]], 1.5)
    data["model"]["workspace"] = [[-2.0, 3.0], [-1.0, 4.0]]
    r, m, _ = run(data)
    assert m["workspace_violations"] == 0 and m["workspace_excess"] <= TOL
    P = r.states[:, :, :2]
    assert P[:, :, 0].max() > 2.9 and P[:, :, 0].min() < -1.5  # pressed against its walls


def test_batched_followers_match_one_controller_each() -> None:
    """BatchedDRHC (the row batch with the shared limit rows) against one DRHCController per follower."""
    over = ["vehicles.count=70", "duration=6", "model.v_max=1.2"]
    rs = {}
    for batch in ("always", "never"):
        b = build(load("scale", [*over, f"controller.batch={batch}"]))
        rs[batch] = (b.simulator.run(), b)
    ra, ba = rs["always"]
    rn, _ = rs["never"]
    batched = [c for c in ba.parts.controllers if isinstance(c, BatchedDRHC)]
    assert batched and batched[0].limit_counts["hard"] > 0
    assert np.abs(ra.inputs - rn.inputs).max() < 1e-6
    assert speeds(ra).max() <= 1.2 + TOL
    # the bound binds: without it the chain is faster
    r0 = build(load("scale", ["vehicles.count=70", "duration=6"])).simulator.run()
    assert speeds(r0).max() > 1.3


def test_keepout_rows_and_limits_in_one_problem_per_vehicle_and_in_the_fleets_batch() -> None:
    over = ["vehicles.count=8", "duration=14", "model.v_max=0.8", "vehicles.route=straight"]
    out = {}
    for batch in ("always", "never"):
        b = build(load("swap-circle", [*over, f"controller.batch={batch}"]))
        r = b.simulator.run()
        out[batch] = (r, compute(r))
        if batch == "always":  # the leaders planned with arrays, their limits in the batch
            arrays = b.parts.controllers[0].arrays
            assert arrays is not None and arrays.V == 8 and arrays.limit_counts["hard"] > 0
    for _, m in out.values():
        assert m["speed_max"] <= 0.8 + TOL and m["collisions"] == 0 and m["fallbacks"] == 0
    # one by one the problems go to DAQP at its default tolerance (1e-6), the batch solves to 1e-9:
    # poorly conditioned updates differ by ~1e-4 (docs/avoidance.md), and the loop carries it on
    assert np.abs(out["always"][0].inputs - out["never"][0].inputs).max() < 1e-3


@pytest.mark.parametrize("formulation", ["condensed", "sparse"])
def test_centralized_mpc_keeps_the_speed(formulation: str) -> None:
    data = two_leaders([[0.0, 0.0], [0.0, 5.0]], [[10.0, 0.0], [-8.0, 5.0]], 1.0)
    data["controller"] = {**data["controller"], "type": "centralized", "formulation": formulation}
    _, m, _ = run(data)
    assert m["speed_max"] <= 1.0 + TOL and m["speed_violations"] == 0 and m["fallbacks"] == 0
    assert m["speed_max"] > 0.99


def test_centralized_cone_against_polygon() -> None:
    """The condensed centralized MPC with Clarabel's exact cones and with DAQP's polygon: the same
    closed loop up to the polygon's 1 % (the cone may go up to 1 % faster where the polygon's face
    is inside the circle)."""
    res = {}
    for solver in ("daqp", "clarabel"):
        data = two_leaders([[0.0, 0.0], [0.0, 5.0]], [[10.0, 3.0], [-8.0, 7.0]], 1.0)
        data["controller"] = {**data["controller"], "type": "centralized", "formulation": "condensed", "solver": solver}
        res[solver] = run(data)
    (rp, mp, bp), (rc, mc, bc) = res["daqp"], res["clarabel"]
    assert bc.parts.controllers[0]._limited.use_cones and not bp.parts.controllers[0]._limited.use_cones
    assert mc["speed_max"] <= 1.0 + TOL and mp["speed_max"] <= 1.0 + TOL
    # the leaders run at the bound toward their far goals: their distance made good differs by no
    # more than 1 % of v_max over the run (the polygon's faces are ≥ 0.99 v_max out), and the cone
    # (the larger set) makes at least as much
    T = float(rp.times[-1])
    for i, goal in ((0, np.array([10.0, 3.0])), (1, np.array([-8.0, 7.0]))):
        made = [np.linalg.norm(goal - r.states[0, i, :2]) - np.linalg.norm(goal - r.states[-1, i, :2]) for r in (rp, rc)]
        assert made[1] >= made[0] - 1e-3
        assert made[1] - made[0] <= 0.01 * 1.0 * T + 1e-3


def test_sparse_and_condensed_agree() -> None:
    rs = []
    for formulation in ("condensed", "sparse"):
        data = two_leaders([[0.0, 0.0], [0.0, 5.0]], [[10.0, 0.0], [-8.0, 5.0]], 1.0)
        data["model"]["workspace"] = [[-3.0, 4.0], [-1.0, 6.0]]
        data["controller"] = {**data["controller"], "type": "centralized", "formulation": formulation}
        rs.append(run(data)[0])
    assert np.abs(rs[0].inputs - rs[1].inputs).max() < 1e-4


BAD = [
    (["--set", "model.v_max=0"], "model.v_max"),
    (["--set", "model.v_max=-1.0"], "model.v_max"),
    (["--set", "model.workspace=[[3.0, 3.0]]"], "model.workspace"),
    (["--set", "model.workspace=[[5.0, 1.0]]"], "model.workspace"),
    (["--set", "model.workspace=[[0.0, 5.0]]"], "model.workspace"),  # vehicle 1 starts at 10 m
    (["--set", "model.workspace=[[0.0, 20.0], [0.0, 1.0]]"], "model.workspace"),  # 1-D model
    (["--set", "model.v_max=1.0", "--set", "controller.solver=casadi"], "model.v_max"),
]


@pytest.mark.parametrize(("args", "expected"), BAD)
def test_bad_limits_exit_2_with_one_line(args: list[str], expected: str, capsys, tmp_path: Path) -> None:
    code = main(["run", "wang2011-sim1-relative", "--out", str(tmp_path / "o"), *args])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1, err
    assert lines[0].startswith("flotilla: error: ") and expected in lines[0]


def test_limits_in_a_family_without_them_exit_2(capsys, tmp_path: Path) -> None:
    code = main(["run", "elkamel2009-free", "--out", str(tmp_path / "o"), "--set", "model.v_max=1.0"])
    err = capsys.readouterr().err
    assert code == 2 and "model.v_max" in err and len(err.strip().splitlines()) == 1


def test_the_row_batch_against_daqp_member_by_member() -> None:
    """BatchedDRHC's limit solve (hard members without slacks, members outside the bound with
    them) against one LimitedQP per member on DAQP at a tight tolerance."""
    from flotilla.control.mpc.state_limits import LimitedQP

    b = build(load("scale", ["vehicles.count=40", "duration=1", "model.v_max=1.0", "controller.batch=always"]))
    batch = next(c for c in b.parts.controllers if isinstance(c, BatchedDRHC))
    st = batch.structure
    rng = np.random.default_rng(3)
    B, nu = 40, st.problem.nu
    own = np.column_stack([rng.uniform(-5, 5, B), rng.uniform(-1.6, 1.6, B)])  # some over 1 m/s
    f = rng.normal(scale=20.0, size=(B, nu))
    lb, ub = np.full((B, nu), -3.0), np.full((B, nu), 3.0)
    got = batch._solve_limited(f, lb, ub, own, np.zeros((B, nu)))
    assert batch.limit_counts["soft"] == int((np.abs(own[:, 1]) > 1.0).sum()) > 0
    ref = LimitedQP(st.problem.H, st.lb0, st.ub0, st.limits, "daqp", 1e4, options={"primal_tol": 1e-10})
    for i in range(B):
        s = ref.solve(f[i], lb[i], ub[i], own[i])
        assert s.status.ok and got.status[i].ok
        assert np.abs(got.x[i] - s.x).max() < 1e-6
        assert ref.last_soft == bool(abs(own[i, 1]) > 1.0)
