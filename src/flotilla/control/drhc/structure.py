"""The settings and the read-only structure of a DRHC local problem, shared by every controller of a role.

:class:`DRHCSettings` are a run's settings; :func:`build_structure` builds, once per role (leader
or follower), the condensed problem, terminal ingredients and parameter maps
(:class:`DRHCStructure`) that :class:`~flotilla.control.drhc.controller.DRHCController`,
:class:`~flotilla.control.drhc.batched.BatchedDRHC` and the string-stability analysis read.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import block_diag

from flotilla.control.drhc.terms import (
    TermLayout,
    composite_model,
    input_reference_map,
    make_layout,
    reduction_map,
    term_weights,
)
from flotilla.control.mpc.condensed import CondensedProblem
from flotilla.control.mpc.local_nlp import LocalNLP
from flotilla.control.mpc.prediction import PredictionModel
from flotilla.control.mpc.state_limits import LimitRows, StateLimits, own_limit_rows
from flotilla.control.mpc.terminal import TerminalIngredients, terminal_ingredients
from flotilla.models.base import Array, LinearModel


@dataclass(frozen=True)
class DRHCSettings:
    """Settings shared by every vehicle of a DRHC run.

    Parameters
    ----------
    update_period : float
        δ, s.
    horizon_steps : int
        N; the horizon is ``T = N δ``.
    kappa : float
        κ of the compatibility constraint (bound ``δ² κ`` on ``|u − û|``), 1/s² · m/s².
    model : {"relative", "absolute"}
        Relative pair model (Wang et al.) or absolute models (Dunbar & Murray) for followers.
    Q : ndarray, shape (n_x, n_x)
        Leader tracking weight Q_i.
    Q_rel : ndarray, shape (n_x, n_x)
        Follower formation weight Q_ij.
    R : ndarray, shape (n_u, n_u)
        Input weight R_i.
    terminal_cost : {"paper", "riccati"}
        ``P = P_paper`` (identity in the paper) or the Riccati weight of the terminal feedback.
    P : ndarray, shape (n_x, n_x), optional
        The "paper" terminal weight (default identity).
    terminal_epsilon : float, optional
        If set, the terminal constraint ``‖e(T)‖²_P ≤ ε`` (a second-order cone).
    u_max : float, optional
        Bound on every input component, ``|u| ≤ u_max``.
    padding : {"zero", "terminal"}
        Tail of the assumed control: zero (Wang) or terminal feedback (Dunbar).
    compatibility : bool
        Impose the compatibility constraint after the first update.
    preview : bool
        Whether the horizon sees future phases of references and offsets.
    solver : str
        ``"auto"`` (DAQP, or Clarabel with a terminal set), ``"daqp"``, ``"osqp"``,
        ``"clarabel"`` or ``"casadi"`` (IPOPT on the model's CasADi expression).
    topology : {"predecessor", "predecessor-leader", "bidirectional"}
        Information a follower uses: its leader only (the paper), also its root
        leader's state and broadcast plan, or also its own followers' states and plans
        (:mod:`flotilla.control.drhc.terms`).
    Q_leader : ndarray, shape (n_x, n_x), optional
        Weight of the error to the root leader (default ``Q_rel``).
    move_weight : float
        Weight of the deviation of the own prediction from the own assumed trajectory.
    spacing : {"distance", "headway"}
        Constant distance (the paper) or constant time headway ``headway`` (s).
    headway : float
        Time headway h, s.
    input_reference : {"none", "predecessor", "leader"}
        Penalize ``u − u_ref`` with the predecessor's or root leader's assumed input.
    limits : StateLimits, optional
        Speed bound and workspace box on the vehicle's own state at every predicted step
        (:mod:`flotilla.control.mpc.state_limits`); a vehicle then also measures its own
        absolute state.
    """

    update_period: float
    horizon_steps: int
    kappa: float
    model: Literal["relative", "absolute"] = "relative"
    Q: Array | None = None
    Q_rel: Array | None = None
    R: Array | None = None
    terminal_cost: Literal["paper", "riccati"] = "paper"
    P: Array | None = None
    terminal_epsilon: float | None = None
    u_max: float | None = None
    padding: Literal["zero", "terminal"] = "zero"
    compatibility: bool = True
    preview: bool = False
    solver: str = "auto"
    topology: Literal["predecessor", "predecessor-leader", "bidirectional"] = "predecessor"
    Q_leader: Array | None = None
    move_weight: float = 0.0
    spacing: Literal["distance", "headway"] = "distance"
    headway: float = 0.0
    input_reference: Literal["none", "predecessor", "leader"] = "none"
    limits: StateLimits | None = None

    @property
    def compatibility_bound(self) -> float:
        """``δ² κ``."""
        return self.update_period**2 * self.kappa


@dataclass(frozen=True)
class DRHCStructure:
    """The read-only structure of one role's local problem, shared by every controller of that role.

    A large fleet builds it once (:func:`build_structure`) and every follower (and
    :class:`~flotilla.control.drhc.batched.BatchedDRHC`) reads it.

    Attributes
    ----------
    leader : bool
        True for a leader's (tracking) problem, False for a follower's.
    pm : PredictionModel
    Q, R, P : ndarray
        Running error weight, input weight and terminal weight of the condensed problem.
    terminal : TerminalIngredients
        Terminal feedback and Riccati weight of the vehicle model (``K`` pads the tail).
    problem : CondensedProblem
    lb0, ub0 : ndarray, shape (N m,)
        Input bounds (``±u_max`` or ``±inf``).
    soc_F, soc_G : ndarray or None
        Terminal cone ``‖soc_F U + soc_G q‖ ≤ √ε`` (None without a terminal set).
    nlp : LocalNLP or None
        The CasADi problem (``solver = "casadi"``).
    reduced : bool
        True when references are held over the horizon (no preview): ``p = T q``.
    T : ndarray, shape (n_p, n_q)
        ``p = T q`` (identity with preview).
    F : ndarray, shape (N m, n_q)
        Linear term ``f = F q``.
    EN_U, EN_p : ndarray
        Terminal error ``e_N = EN_U U + EN_p q``.
    h0_idx, h0 : ndarray
        Support and block of the first interval's cost.
    layout : TermLayout or None
        A follower's cost terms and where they sit in ``q`` (None for a leader).
    limits : LimitRows or None
        The state limits on the own inputs and the own measured absolute state.
    """

    leader: bool
    pm: PredictionModel
    Q: Array
    R: Array
    P: Array
    terminal: TerminalIngredients
    problem: CondensedProblem
    lb0: Array
    ub0: Array
    soc_F: Array | None
    soc_G: Array | None
    nlp: Any
    reduced: bool
    T: Array
    F: Array
    EN_U: Array
    EN_p: Array
    h0_idx: NDArray[np.intp]
    h0: Array
    layout: TermLayout | None
    limits: LimitRows | None = None

    @property
    def pad_rows(self) -> slice:
        """Rows of ``e_N`` the terminal feedback acts on (the predecessor error)."""
        return slice(0, self.terminal.K.shape[1])


def build_structure(
    base: LinearModel, settings: DRHCSettings, leader: bool, successors: int = 0
) -> DRHCStructure:
    """Condensed problem, terminal ingredients and parameter maps of one role.

    ``successors``: the number of followers of a follower (``topology = "bidirectional"``).
    """
    n, m, N = base.n_x, base.n_u, settings.horizon_steps
    layout: TermLayout | None = None
    u_ref = None
    if leader:
        pm = PredictionModel.leader(base)
        Q = settings.Q if settings.Q is not None else np.eye(n)
    else:
        Q = settings.Q_rel if settings.Q_rel is not None else np.eye(n)
        layout = make_layout(base, settings, successors)
        if settings.model == "relative" and layout.paper:
            pm = PredictionModel.relative(base)
        elif settings.model == "absolute" and layout.paper:
            pm = PredictionModel.absolute(base)
        elif settings.model not in ("relative", "absolute"):
            raise ValueError(f"unknown DRHC model {settings.model!r}")
        elif settings.model == "absolute":
            raise ValueError("the topology, move, headway and input-reference options need model = 'relative'")
        else:
            if settings.preview:
                raise ValueError("the topology, move, headway and input-reference options need preview = false")
            pm = composite_model(base, layout)
            QL = settings.Q_leader if settings.Q_leader is not None else Q
            Q = term_weights(layout, np.asarray(Q, float), np.asarray(QL, float), settings.move_weight)
            u_ref = input_reference_map(layout)
    R = np.asarray(settings.R if settings.R is not None else np.eye(m), float)
    Q = np.asarray(Q, float)
    dt = settings.update_period
    Q_model = Q[:n, :n]  # the predecessor's (or the leader's tracking) weight
    terminal = terminal_ingredients(base.A, base.B, Q_model, R, dt)
    if settings.terminal_cost == "riccati":
        P1 = terminal.P_riccati
    else:
        P1 = settings.P if settings.P is not None else np.eye(n)
    P1 = np.asarray(P1, float)
    ne = pm.ne
    if ne == n:
        P = P1
    else:  # one terminal block per term, scaled like its running weight
        P = np.asarray(block_diag(*[P1] * (ne // n)), float)
        assert layout is not None
        for k, t in enumerate(layout.terms):
            if t == "move":
                P[k * n : (k + 1) * n, k * n : (k + 1) * n] *= settings.move_weight
    problem = CondensedProblem(pm, Q, R, P, dt, N, u_ref)
    pr = problem
    umax = np.inf if settings.u_max is None else float(settings.u_max)
    lb0 = np.full(N * m, -umax)
    ub0 = np.full(N * m, umax)
    soc_F: Array | None = None
    soc_G: Array | None = None
    if settings.terminal_epsilon is not None:
        Lc = np.linalg.cholesky(P)
        soc_F = Lc.T @ pr.EN[:, : pr.nu]
        soc_G = Lc.T @ pr.EN[:, pr.nu :]
    nlp = None
    if settings.solver == "casadi":
        if layout is not None and not layout.paper:
            raise ValueError("the topology, move, headway and input-reference options need a QP solver")
        nlp = LocalNLP(pm, Q, R, P, dt, N, settings.terminal_epsilon)
    # Without preview the references over the horizon are a linear map of one vector r
    # (the leader's reference position and velocity at t, or the follower's offsets):
    # fold that map into the QP data, so per update only q = (z0, r, w) is assembled.
    reduced = not settings.preview
    if not reduced:
        T = np.eye(pr.np_)
    elif layout is not None and not layout.paper:
        T = reduction_map(layout, base, pr.np_)
    else:
        T = _reduction_map(base, pr, pm, N, dt, leader)
    F = pr.F @ T
    EN_U = pr.EN[:, : pr.nu]
    EN_p = pr.EN[:, pr.nu :] @ T
    if soc_G is not None:
        soc_G = soc_G @ T
    # the first interval's cost involves only z0, c0, u0, w0: keep that block of H0
    h0_idx = np.flatnonzero(np.abs(pr.H0).sum(axis=0) > 0)
    h0 = pr.H0[np.ix_(h0_idx, h0_idx)]
    limits = None
    if settings.limits is not None and settings.limits.active:
        if settings.solver == "casadi":
            raise ValueError("state limits (model.v_max, model.workspace) need a QP solver (not 'casadi')")
        limits = own_limit_rows(replace(settings.limits, u_max=settings.u_max), base, dt, N)
    return DRHCStructure(
        leader, pm, Q, R, P, terminal, problem, lb0, ub0, soc_F, soc_G, nlp, reduced, T, F,
        EN_U, EN_p, h0_idx, h0, layout, limits,
    )


def _reduction_map(
    base: LinearModel, pr: CondensedProblem, pm: PredictionModel, N: int, dt: float, leader: bool
) -> Array:
    """``p = T (z0, r, w)`` when references are held over the horizon (no preview)."""
    ne = pm.ne
    d = len(base.position_indices)
    pos = list(base.position_indices)
    vel = list(base.velocity_indices)
    nr = 2 * d if leader else d
    G = np.zeros(((N + 1) * ne, nr))
    for j in range(N + 1):
        rows = j * ne
        for a, i in enumerate(pos):
            G[rows + i, a] = 1.0
            if leader:
                G[rows + i, d + a] = j * dt  # position moves with the held velocity
        if leader:
            for a, i in enumerate(vel):
                G[rows + i, d + a] = 1.0
    nz, nw = pm.nz, N * pm.mw
    T = np.zeros((pr.np_, nz + nr + nw))
    T[:nz, :nz] = np.eye(nz)
    T[nz : nz + (N + 1) * ne, nz : nz + nr] = G
    T[nz + (N + 1) * ne :, nz + nr :] = np.eye(nw)
    return T


__all__ = ["DRHCSettings", "DRHCStructure", "build_structure"]
