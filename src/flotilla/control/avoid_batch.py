"""The keep-out local problems of a fleet, solved in one batch.

Every vehicle of an :class:`~flotilla.control.avoid_fleet.AvoidingFleet` with keep-out rows
has the local problem of :func:`~flotilla.control.constraints.solve_with_rows`::

    minimize    ½ UᵀHU + fᵀU + ρ Σ_g s_g + ½ w Σ_g s_g²
    subject to  lb ≤ U ≤ ub,  s ≥ 0,  A U + s_{g(r)} ≥ lower      (soft: exact ℓ1 slacks)

(hard: no slacks). The vehicles share ``H``; their rows and slack groups differ. Padded to
the batch's largest number of slack groups (a padding slack is fixed at 0) and rows (a
padding row has ``lower = −inf``), all of them become one
:class:`~flotilla.solvers.batched_rows.BatchedRowQP` solve, started from each vehicle's
assumed input (its shifted previous plan, with zero slacks). A problem the batch did not
converge on, a mixed-integer one (``exact``), or one whose Hessian differs from the
batch's, is solved alone by :func:`~flotilla.control.constraints.solve_with_rows` (DAQP):
:class:`RowBatchSolver` counts these.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from flotilla.control.constraints import SLACK_WEIGHT, RowRequest, RowSolution, solve_with_rows
from flotilla.models.base import Array
from flotilla.solvers.base import SolveStatus
from flotilla.solvers.batched_rows import BatchedRowQP


class RowBatchSolver:
    """Solve many :data:`~flotilla.control.constraints.RowRequest` together (see the module).

    Parameters
    ----------
    max_iter : int
        Active-set iterations of the batch before a problem is solved alone.
    tol : float
        Primal and dual tolerance of the batch.
    """

    def __init__(self, max_iter: int = 60, tol: float = 1e-9) -> None:
        self.max_iter = max_iter
        self.tol = tol
        self._qps: dict[tuple[int, int], tuple[Array, BatchedRowQP]] = {}
        #: problems solved in the batch, alone because the batch did not converge, alone by kind
        self.counts = {"batched": 0, "unconverged": 0, "alone": 0, "iterations": 0}

    def _qp(self, H: Array, slacks: int) -> BatchedRowQP:
        key = (id(H), slacks)
        got = self._qps.get(key)
        if got is not None and got[0] is H:
            return got[1]
        nu = H.shape[0]
        P = np.zeros((nu + slacks, nu + slacks))
        P[:nu, :nu] = H
        P[nu:, nu:] = SLACK_WEIGHT * np.eye(slacks)
        qp = BatchedRowQP(P, self.max_iter, self.tol)
        self._qps[key] = (H, qp)
        return qp

    def solve(self, requests: Sequence[RowRequest], guesses: Sequence[Array]) -> list[RowSolution]:
        """Solutions in the order of ``requests``; ``guesses[i]`` is a point near problem ``i``'s ``U``."""
        out: list[RowSolution | None] = [None] * len(requests)
        batch: list[int] = []
        H0 = requests[0][0] if requests else None
        for i, (H, _, _, _, rows, s, _) in enumerate(requests):
            if s.mode in ("soft", "hard") and not rows.binary and H is H0 and rows.count:
                batch.append(i)
            else:
                out[i] = solve_with_rows(*requests[i])
                self.counts["alone"] += 1
        if batch:
            self._solve_batch(requests, guesses, batch, out)
        assert all(o is not None for o in out)
        return out  # type: ignore[return-value]

    def _solve_batch(
        self, requests: Sequence[RowRequest], guesses: Sequence[Array], batch: list[int],
        out: list[RowSolution | None],
    ) -> None:
        # one batch per mode (hard problems have no slacks)
        for mode in ("soft", "hard"):
            idx = [i for i in batch if requests[i][5].mode == mode]
            if idx:
                self._solve_mode(requests, guesses, idx, out, mode == "soft")

    def _solve_mode(
        self, requests: Sequence[RowRequest], guesses: Sequence[Array], idx: list[int],
        out: list[RowSolution | None], soft: bool,
    ) -> None:
        H = requests[idx[0]][0]
        nu = H.shape[0]
        B = len(idx)
        groups = []
        for i in idx:
            rows = requests[i][4]
            g = rows.groups if rows.groups is not None and rows.groups.shape[0] == rows.count else np.arange(rows.count)
            groups.append(g)
        G = max(int(g.max()) + 1 for g in groups) if soft else 0
        R = max(requests[i][4].count for i in idx)
        n = nu + G
        q = np.zeros((B, n))
        lb = np.zeros((B, n))
        ub = np.zeros((B, n))
        C = np.zeros((B, R, n))
        low = np.full((B, R), -np.inf)
        x0 = np.zeros((B, n))
        ng = np.zeros(B, dtype=int)
        for b, i in enumerate(idx):
            _, f, lo, up, rows, s, _ = requests[i]
            r = rows.count
            q[b, :nu] = f
            lb[b, :nu], ub[b, :nu] = lo, up
            C[b, :r, :nu] = rows.A
            low[b, :r] = rows.lower
            x0[b, :nu] = np.minimum(np.maximum(guesses[i], lo), up)
            if soft:
                k = int(groups[b].max()) + 1
                ng[b] = k
                q[b, nu:] = s.penalty
                ub[b, nu : nu + k] = np.inf
                C[b, np.arange(r), nu + groups[b]] = 1.0
        sol = self._qp(H, G).solve(q, lb, ub, C, low, x0)
        self.counts["iterations"] += sol.iterations
        for b, i in enumerate(idx):
            if not sol.converged[b]:
                out[i] = solve_with_rows(*requests[i])
                self.counts["unconverged"] += 1
                continue
            x = sol.x[b, :nu]
            f = requests[i][1]
            cost = float(0.5 * x @ (H @ x) + f @ x)
            slack = float(sol.x[b, nu : nu + ng[b]].sum()) if soft else 0.0
            out[i] = RowSolution(x.copy(), SolveStatus.OPTIMAL, cost, sol.iterations, slack)
            self.counts["batched"] += 1


__all__ = ["RowBatchSolver"]
