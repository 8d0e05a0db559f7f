"""Keep-out rows in the sparse centralized MPC (SparseCentralizedMPC with ``avoidance``).

- the same rows: at every update of a closed-loop swap run by the condensed centralized MPC
  (rows on the condensed inputs, DAQP with a tight tolerance), the sparse one, given the same
  linearization point, builds its rows on the states of OSQP's / Clarabel's sparse problem
  and finds the same inputs to the solvers' tolerance (a second formulation and solver);
- closed loop: the sparse centralized MPC keeps a small swap apart on the plant's log step,
  and every vehicle arrives;
- the matrix's pattern is kept while the pair set does not change (OSQP: values updated,
  not set up again).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import flotilla.control.drhc.centralized as C
from flotilla import scenario as S
from flotilla.build import build
from flotilla.collisions import avoidance_metrics
from flotilla.control.drhc.centralized import CentralizedMPC, SparseCentralizedMPC

ARGS = ["vehicles.count=6", "vehicles.route=straight", "controller.type=centralized"]  # head-on: straight references


@pytest.mark.parametrize("mode", ["soft", "hard"])
def test_the_sparse_rows_give_the_condensed_inputs(mode: str, monkeypatch: pytest.MonkeyPatch) -> None:
    args = [*ARGS, "duration=14", f"controller.avoidance.mode={mode}"]
    sim = build(S.load("swap-circle", [*args, "controller.formulation=condensed"])).simulator
    cond = sim.controllers[0]
    sparse = build(S.load("swap-circle", [*args, "controller.formulation=sparse"])).simulator.controllers[0]
    assert isinstance(cond, CentralizedMPC) and isinstance(sparse, SparseCentralizedMPC)
    assert sparse.avoid is not None and sparse.row_solver == "clarabel"
    tight = C.solve_with_rows
    # DAQP's default primal tolerance (1e-6) leaves rows violated by ~1e-6: tighten it
    monkeypatch.setattr(C, "solve_with_rows", lambda *a, **k: tight(*a, options={"primal_tol": 1e-10}))
    diffs: list[float] = []
    rows: list[int] = []
    plan = cond.plan

    def both(t: float, obs: Any, inbox: Any) -> Any:
        assert cond._avoid is not None
        sparse.prev = None if cond._avoid.prev is None else cond._avoid.prev.copy()
        ps = sparse.plan(t, obs, inbox)
        pc = plan(t, obs, inbox)
        assert pc.status.ok and ps.status.ok
        assert sparse.rows_last == cond._avoid.rows_last  # the same rows
        rows.append(sparse.rows_last)
        diffs.append(float(np.abs(pc.controls - ps.controls).max()))
        return pc

    monkeypatch.setattr(cond, "plan", both)
    m = avoidance_metrics(sim.run())
    assert sum(r > 0 for r in rows) > 0.9 * len(rows)
    d = np.array(diffs)
    assert np.median(d) < 1e-7 and d.max() < 1e-4  # m/s² (interior point 1e-10 vs active set)
    assert m["vehicle_collisions"] == 0


def test_the_sparse_centralized_mpc_keeps_a_swap_apart() -> None:
    sc = S.load("swap-circle", [*ARGS, "duration=25", "controller.formulation=sparse"])
    sim = build(sc).simulator
    assert isinstance(sim.controllers[0], SparseCentralizedMPC)
    m = avoidance_metrics(sim.run())
    assert m["vehicle_collisions"] == 0 and m["min_vehicle_clearance"] >= 0.1 - 1e-6  # margin 0.1
    assert m["success"]
    off = S.load("swap-circle", [*ARGS, "duration=25", "controller.formulation=sparse", "controller.avoidance.mode=off"])
    assert avoidance_metrics(build(off).simulator.run())["vehicle_collisions"] > 0


def test_osqp_keeps_the_pattern_while_the_pairs_stay() -> None:
    sc = S.load("swap-circle", [*ARGS, "duration=1", "controller.formulation=sparse", "controller.solver=osqp"])
    sim = build(sc).simulator
    c = sim.controllers[0]
    assert isinstance(c, SparseCentralizedMPC) and c.row_solver == "osqp"
    sim.run()
    # six vehicles 1 m apart on a circle, sensing 6 m: every pair in range at every update
    assert c.counts["setups"] == 1 and c.counts["updates"] == 4
