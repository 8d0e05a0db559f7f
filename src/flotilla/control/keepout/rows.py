"""Linear rows ``A U ≥ lower`` of a local problem and the QP/MIQP that solves a problem with them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flotilla.control.keepout.settings import AvoidanceSettings
from flotilla.control.mpc.state_limits import LimitRows
from flotilla.models.base import Array
from flotilla.solvers.base import QP, SolveStatus, make_solver, solver_defaults


@dataclass(frozen=True)
class Rows:
    """Linear rows ``A U ≥ lower`` of a local problem, and where they came from.

    Attributes
    ----------
    A : ndarray, shape (R, n_u N)
    lower : ndarray, shape (R,)
    vehicle_rows : int
        How many of the rows keep out of vehicles (the rest: obstacles).
    binary : tuple of (ndarray, ndarray), optional
        Exact mode: per disjunction the faces' ``A`` (4 or 6) and ``lower``, imposed with binaries.
    groups : ndarray of int, shape (R − limits,), optional
        Rows of a group share one slack (one per neighbour or obstacle: the penalty is on
        the largest violation of each); default one slack per row.
    limits : int
        The last ``limits`` rows are state limits (:mod:`flotilla.control.mpc.state_limits`,
        appended by :func:`with_limits`): hard whatever the mode, unless ``limit_soft``.
    limit_steps : ndarray of int, shape (limits,), optional
        Soft state limits: the slack of each (one per predicted step).
    limit_soft : bool
        The state limits are soft (the measured state is outside them).
    limit_penalty : float
        ρ of the state limits' slacks.
    """

    A: Array
    lower: Array
    vehicle_rows: int = 0
    binary: tuple[tuple[Array, Array], ...] = ()
    groups: NDArray[Any] | None = None
    limits: int = 0
    limit_steps: NDArray[Any] | None = None
    limit_soft: bool = False
    limit_penalty: float = 0.0

    @property
    def count(self) -> int:
        return int(self.A.shape[0])

    @property
    def keepout(self) -> int:
        """Rows that keep out (the first ones; the rest are state limits)."""
        return self.count - self.limits


def with_limits(
    rows: Rows, limits: LimitRows, state: Array, soft: bool, penalty: float,
    lb: Array | None = None, ub: Array | None = None,
) -> Rows:
    """``rows`` (without state limits: any appended before are replaced) and the state-limit rows
    ``G U ≤ h − S state``, written ``−G U ≥ S state − h``; soft or hard as ``soft`` says.

    With the problem's bounds ``lb``, ``ub`` only the rows an input within them can reach are
    kept (:meth:`~flotilla.control.mpc.state_limits.LimitRows.reachable`; the rest hold anyway).
    """
    k = rows.keepout
    upper = limits.upper(state)
    G, steps = limits.G, limits.steps
    if lb is not None and ub is not None:
        keep = limits.reachable(lb, ub, upper)
        G, upper, steps = G[keep], upper[keep], steps[keep]
    return Rows(
        np.vstack([rows.A[:k], -G]), np.concatenate([rows.lower[:k], -upper]), rows.vehicle_rows,
        rows.binary, rows.groups, int(G.shape[0]), steps if soft else None, soft, float(penalty),
    )


#: ``w`` of the slacks' ``½ w s²`` (see :func:`solve_with_rows`), per m²
SLACK_WEIGHT = 1.0
#: ``ε`` of the binaries' ``ε β²`` (a positive definite Hessian for DAQP's branch and bound)
BINARY_WEIGHT = 1e-6


@dataclass(frozen=True)
class RowSolution:
    """A local problem solved with its rows."""

    x: Array
    status: SolveStatus
    cost: float
    iterations: int
    slack: float  # Σ s, m (soft mode); 0 otherwise


def solve_with_rows(
    H: Array, f: Array, lb: Array, ub: Array, rows: Rows, settings: AvoidanceSettings,
    solver: str = "daqp",
    options: Mapping[str, Any] | None = None,
) -> RowSolution:
    """Solve ``min ½UᵀHU + fᵀU`` s.t. ``lb ≤ U ≤ ub`` and the rows (soft, hard or exact).

    ``options`` go to the backend (e.g. ``{"primal_tol": 1e-9}`` for DAQP) unless binaries
    make it the branch and bound's.

    Soft: ``x = (U, s)``, rows ``A U + s ≥ lower``, ``s ≥ 0``, cost ``+ ρ Σ s + ½ w ‖s‖²``
    (``w`` = :data:`SLACK_WEIGHT`, so DAQP sees a well-conditioned positive definite
    Hessian). The quadratic term has zero slope at ``s = 0``, so the penalty stays exact:
    with ``ρ`` above the largest multiplier of the hard problem, ``s = 0`` whenever that
    problem is feasible. Exact: for each
    disjunction, binaries ``β`` with ``Σ β = 1`` and rows ``a_f U ≥ lower_f − M (1 − β_f)``
    (soft rows stay soft). The MIQP goes to the Fukushima family's backend (DAQP's branch
    and bound), with its tight feasibility settings.
    """
    nu, R = f.shape[0], rows.count
    Rk = rows.keepout  # the rest are state limits: slack only when limit_soft
    soft = settings.mode in ("soft", "exact")
    grp = np.arange(Rk) if rows.groups is None or rows.groups.shape[0] != Rk else rows.groups
    ns = (int(grp.max()) + 1 if Rk else 0) if soft else 0
    groups = rows.binary
    nb = sum(g[0].shape[0] for g in groups)
    ne = len(groups) if soft else 0  # one slack per disjunction (soft exact)
    lsteps = rows.limit_steps if rows.limit_soft and rows.limits else None
    nl = int(lsteps.max()) + 1 if lsteps is not None else 0
    n = nu + ns + ne + nb + nl
    Hx = np.zeros((n, n))
    Hx[:nu, :nu] = H
    fx = np.zeros(n)
    fx[:nu] = f
    lbx = np.concatenate([lb, np.zeros(ns + ne + nb + nl)])
    ubx = np.concatenate([ub, np.full(ns + ne, np.inf), np.ones(nb), np.full(nl, np.inf)])
    if ns + ne:
        Hx[nu : nu + ns + ne, nu : nu + ns + ne] = SLACK_WEIGHT * np.eye(ns + ne)
        fx[nu : nu + ns + ne] = settings.penalty
    if nb:
        Hx[nu + ns + ne : nu + ns + ne + nb, nu + ns + ne : nu + ns + ne + nb] = BINARY_WEIGHT * np.eye(nb)
    if nl:
        Hx[n - nl :, n - nl :] = SLACK_WEIGHT * np.eye(nl)
        fx[n - nl :] = rows.limit_penalty
    n_g = len(groups)
    A = np.zeros((R + nb + n_g, n))
    lower = np.full(R + nb + n_g, -np.inf)
    upper = np.full(R + nb + n_g, np.inf)
    A[:R, :nu] = rows.A
    if ns:
        A[np.arange(Rk), nu + grp] = 1.0
    if lsteps is not None:
        A[Rk + np.arange(rows.limits), n - nl + lsteps] = 1.0
    lower[:R] = rows.lower
    r, col = R, nu + ns + ne
    for g, (Ag, lg) in enumerate(groups):
        F = Ag.shape[0]
        A[r : r + F, :nu] = Ag
        if ne:
            A[r : r + F, nu + ns + g] = 1.0
        A[r : r + F, col : col + F] = -settings.big_m * np.eye(F)
        lower[r : r + F] = lg - settings.big_m
        A[R + nb + g, col : col + F] = 1.0
        lower[R + nb + g] = upper[R + nb + g] = 1.0
        r += F
        col += F
    binary_vars = None
    name = solver
    opts: dict[str, Any] = dict(options or {})
    if nb:
        binary_vars = np.zeros(n, dtype=bool)
        binary_vars[nu + ns + ne : nu + ns + ne + nb] = True
        name = "daqp"
        opts = solver_defaults(name)
    backend = make_solver(name, **opts)
    keep = np.isfinite(lower) | np.isfinite(upper)
    backend.setup(QP(Hx, fx, lbx, ubx, A[keep], lower[keep], upper[keep], binary_vars=binary_vars))
    sol = backend.solve()
    x = sol.x[:nu]
    slack = float(sol.x[nu : nu + ns].sum()) if ns and sol.status.ok else 0.0
    cost = float(0.5 * x @ (H @ x) + f @ x) if sol.status.ok else float("nan")
    return RowSolution(x, sol.status, cost, sol.iterations, slack)


#: a local problem with rows, as :meth:`DRHCController.plan_steps` yields it: the arguments of
#: :func:`solve_with_rows` (``H, f, lb, ub, rows, settings, solver``)
RowRequest = tuple[Array, Array, Array, Array, Rows, AvoidanceSettings, str]


def rows_on_inputs(
    normals: Array, b: Array, steps: NDArray[np.intp], PU: Array, c: Array
) -> tuple[Array, Array]:
    """Half-planes on positions ``p_k = PU[k] U + c[k]`` as rows ``A U ≥ lower``.

    Parameters
    ----------
    normals : ndarray, shape (R, d)
    b : ndarray, shape (R,)
    steps : ndarray of int, shape (R,)
    PU : ndarray, shape (N, d, n_u N)
    c : ndarray, shape (N, d)
    """
    A = np.einsum("rd,rdu->ru", normals, PU[steps])
    lower = b - (normals * c[steps]).sum(axis=1)
    return A, lower


__all__ = [
    "BINARY_WEIGHT",
    "SLACK_WEIGHT",
    "RowRequest",
    "RowSolution",
    "Rows",
    "rows_on_inputs",
    "solve_with_rows",
    "with_limits",
]
