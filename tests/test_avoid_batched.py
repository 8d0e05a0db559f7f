"""The batched keep-out solve (solvers/batched_rows.py, control/keepout/batch.py, control/keepout/fleet_rows.py).

- the batched active-set method against DAQP, problem by problem (a second solver), on random
  QPs with box bounds and general rows, started cold and from a guess;
- in a closed-loop swap, every local problem the fleet solved in its batch against
  ``solve_with_rows`` (DAQP with a tight primal tolerance: with its default 1e-6 a row may be
  violated by ~1e-6, and the poorly conditioned problems then differ by ~1e-4 in the inputs)
  on the same problem;
- the rows the fleet builds for all vehicles at once are the per-vehicle rows: the fleet with
  them and one-by-one solves equals one controller per vehicle to 1e-9.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from flotilla import scenario as S
from flotilla.build import build
from flotilla.collisions import avoidance_metrics
from flotilla.control.drhc.fleet import AvoidingFleet
from flotilla.control.keepout.batch import RowBatchSolver
from flotilla.control.keepout.rows import RowRequest, Rows, RowSolution, solve_with_rows
from flotilla.control.keepout.settings import AvoidanceSettings
from flotilla.solvers.base import QP, make_solver
from flotilla.solvers.batched_rows import BatchedRowQP

TOL = 1e-7  # m/s² on the inputs: the batch against DAQP


def _random_batch(rng: np.random.Generator, B: int, n: int, R: int) -> tuple[np.ndarray, ...]:
    M = rng.normal(size=(n, n))
    P = M @ M.T + np.eye(n)
    q = 3 * rng.normal(size=(B, n))
    lb, ub = -np.ones((B, n)), np.ones((B, n))
    lb[:, -2:], ub[:, -2:] = 0.0, np.inf  # two slack-like variables
    C = rng.normal(size=(B, R, n))
    C[:, :, -2:] = rng.integers(0, 2, size=(B, R, 2))
    low = rng.normal(size=(B, R))
    low[:, -3:] = -np.inf  # padding rows
    return P, q, lb, ub, C, low


@pytest.mark.parametrize("warm", [False, True])
def test_the_batched_active_set_solves_what_daqp_solves(rng: np.random.Generator, warm: bool) -> None:
    P, q, lb, ub, C, low = _random_batch(rng, 200, 12, 10)
    guess = np.clip(0.3 * rng.normal(size=q.shape), lb, ub) if warm else None
    sol = BatchedRowQP(P, max_iter=60).solve(q, lb, ub, C, low, guess)
    assert sol.converged.mean() >= 0.95
    for b in np.flatnonzero(sol.converged):
        keep = np.isfinite(low[b])
        d = make_solver("daqp")
        d.setup(QP(P, q[b], lb[b], ub[b], C[b][keep], low[b][keep], np.full(int(keep.sum()), np.inf)))
        ref = d.solve()
        assert ref.status.ok
        np.testing.assert_allclose(sol.x[b], ref.x, atol=TOL)
        # KKT of the batch's own answer: feasible, multipliers non-negative
        assert np.all(C[b][keep] @ sol.x[b] >= low[b][keep] - 1e-8)
        assert np.all(sol.multipliers[b] >= -1e-6)


def test_rows_on_fixed_variables_only_and_dependent_rows_do_not_break_the_batch() -> None:
    """Degenerate working sets: a row repeated, a row that only the slack can satisfy."""
    P = np.diag([2.0, 1.0, 1.0])
    q = np.array([[-4.0, 0.0, 1e3], [0.0, -3.0, 1e3]])
    lb = np.array([[-1.0, -1.0, 0.0]] * 2)
    ub = np.array([[1.0, 1.0, np.inf]] * 2)
    C = np.array([[[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]] * 2)  # x0 ≥ ., twice; s ≥ .
    low = np.array([[0.5, 0.5, 0.2], [0.5, 0.5, -np.inf]])
    sol = BatchedRowQP(P).solve(q, lb, ub, C, low)
    assert sol.converged.all()
    np.testing.assert_allclose(sol.x[0], [1.0, 0.0, 0.2], atol=1e-9)  # x0 at its bound, s at its row
    np.testing.assert_allclose(sol.x[1], [0.5, 1.0, 0.0], atol=1e-9)


class _Checked(RowBatchSolver):
    """Checks every batched solution against one-by-one DAQP on the same problem."""

    def __init__(self) -> None:
        super().__init__()
        self.checked = 0
        self.worst = 0.0

    def solve(self, requests: Sequence[RowRequest], guesses: Sequence[np.ndarray]) -> list[RowSolution]:
        out = super().solve(requests, guesses)
        for req, got in zip(requests, out, strict=True):
            self._check(req, got.status.ok, got.x, got.slack)
        return out

    def solve_flat(self, H, f, lb, ub, rows, guesses, soft, penalty, generate=False):  # type: ignore[no-untyped-def]
        """The array path's batches (control/drhc/leaders.py): every converged problem against DAQP."""
        got = super().solve_flat(H, f, lb, ub, rows, guesses, soft, penalty, generate)
        settings = AvoidanceSettings(mode="soft" if soft else "hard", penalty=float(np.max(penalty)))
        for b in np.flatnonzero(got.converged):
            mine = np.flatnonzero(rows.owner == b)  # its rows in their order (corridors: not all together)
            A, lower = rows.take(mine)  # (corridors: position rows mapped onto the inputs)
            r = Rows(A, lower, 0, (), rows.groups[mine])
            self._check((H, f[b], lb[b], ub[b], r, settings, "daqp"), True, got.x[b], got.slack[b])
        return got

    def _check(self, req: RowRequest, ok: bool, x: np.ndarray, slack: float) -> None:
        ref = solve_with_rows(*req, options={"primal_tol": 1e-10})  # DAQP, tight (default 1e-6)
        assert ref.status.ok and ok
        self.worst = max(self.worst, float(np.abs(x - ref.x).max()))
        assert slack == pytest.approx(ref.slack, abs=1e-6)
        self.checked += 1


@pytest.mark.parametrize(
    ("mode", "hard"),
    # corridors: the hard rows by constraint generation, in the batch or each by DAQP
    [("soft", "batched"), ("corridor", "batched"), ("corridor", "daqp")],
)
def test_every_batched_local_problem_of_a_swap_equals_daqps(mode: str, hard: str) -> None:
    args = ["vehicles.count=16", "duration=14", "controller.batch=always", f"controller.avoidance.mode={mode}"]
    sim = build(S.load("swap-circle", args)).simulator
    fleet = sim.controllers[0]
    assert isinstance(fleet, AvoidingFleet) and fleet.batched
    fleet.solver = checked = _Checked()
    checked.hard = hard
    m = avoidance_metrics(sim.run())
    solved = checked.counts["batched"] + checked.counts["unconverged"]  # the latter: DAQP alone
    assert checked.checked >= checked.counts["batched"] > 0.9 * solved and solved > 1000
    assert checked.worst < TOL
    assert m["vehicle_collisions"] == 0


def test_the_fleets_rows_are_the_per_vehicle_rows() -> None:
    args = ["vehicles.count=12", "duration=10"]
    a = build(S.load("swap-circle", [*args, "controller.batch=always"])).simulator
    fleet = a.controllers[0]
    assert isinstance(fleet, AvoidingFleet) and fleet._fleet_rows
    fleet.set_arrays(False)  # every vehicle through its own plan_steps (the array path: test_avoid_arrays.py)
    fleet.batched = False  # the fleet's rows, solved one by one as each vehicle would
    b = build(S.load("swap-circle", [*args, "controller.batch=never"])).simulator
    ra, rb = a.run(), b.run()
    np.testing.assert_allclose(ra.states, rb.states, rtol=0, atol=1e-9)
    assert fleet.counts["constrained_solves"] > 0
