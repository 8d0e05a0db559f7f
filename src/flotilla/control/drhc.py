"""Distributed receding-horizon formation control (DRHC).

Wang, He & Han (IFAC 2011), Algorithm 1, with the relative model (``model =
"relative"``, their Case B), and Dunbar & Murray (Automatica 2006) with absolute
models (``model = "absolute"``, Case A). One :class:`DRHCController` per vehicle:

1. At ``t_0`` solve with every assumed control zero and no compatibility constraint.
2. At each update, measure (own absolute state for a leader; the relative state
   to the leader, or both absolute states, for a follower), read the leader's
   assumed control from the inbox, and solve the local problem with the
   compatibility constraint ``‖u_i(s) − û_i(s)‖∞ ≤ δ²κ`` and the input bounds.
3. Apply the first interval; send the assumed control for the next update: the
   tail of the optimum padded with zero (Wang) or with the terminal feedback
   ``K e_N`` (Dunbar), ``padding = "zero" | "terminal"``.

Inputs are piecewise constant over the update period δ, the horizon is
``T = N δ``, and the cost is the paper's integral, computed exactly
(:mod:`flotilla.control.condensed`).
"""

from __future__ import annotations

import time
from collections.abc import Generator, Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import block_diag

from flotilla.control.base import (
    AssumedControl,
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
)
from flotilla.control.condensed import CondensedProblem
from flotilla.control.constraints import (
    Avoider,
    LocalAvoidance,
    RowRequest,
    RowSolution,
    solve_with_rows,
)
from flotilla.control.drhc_terms import (
    TermLayout,
    composite_model,
    input_reference_map,
    make_layout,
    reduction_map,
    successor_terms,
    term_weights,
)
from flotilla.control.local_nlp import LocalNLP
from flotilla.control.prediction import PredictionModel
from flotilla.control.terminal import TerminalIngredients, terminal_ingredients
from flotilla.errors import SolverError
from flotilla.formation.reference import OffsetSchedule, Reference
from flotilla.models.base import Array, LinearModel
from flotilla.solvers.base import QP, SOC, SolveStatus, make_solver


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
        (:mod:`flotilla.control.drhc_terms`).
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

    @property
    def compatibility_bound(self) -> float:
        """``δ² κ``."""
        return self.update_period**2 * self.kappa


@dataclass(frozen=True)
class DRHCStructure:
    """The read-only structure of one role's local problem, shared by every controller of that role.

    A large fleet builds it once (:func:`build_structure`) and every follower (and
    :class:`~flotilla.control.batched.BatchedDRHC`) reads it.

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
    return DRHCStructure(
        leader, pm, Q, R, P, terminal, problem, lb0, ub0, soc_F, soc_G, nlp, reduced, T, F,
        EN_U, EN_p, h0_idx, h0, layout,
    )


def drive_plan(steps: Generator[RowRequest, RowSolution, Plan], first: RowRequest | None = None) -> Plan:
    """Run :meth:`DRHCController.plan_steps` to its plan, solving its row problems one by one.

    ``first``: the request the generator already yielded. The plan's ``solve_time``
    includes the solves.
    """
    spent = 0.0
    try:
        request = next(steps) if first is None else first
        while True:
            t0 = time.perf_counter()
            sol = solve_with_rows(*request)
            spent += time.perf_counter() - t0
            request = steps.send(sol)
    except StopIteration as done:
        plan: Plan = done.value
    return replace(plan, solve_time=plan.solve_time + spent) if spent else plan


class DRHCController(Controller):
    """One vehicle's DRHC local problem.

    Parameters
    ----------
    vehicle : str
        Id of the vehicle this controller commands.
    base : LinearModel
        Its dynamics (every vehicle of a DRHC run shares the model).
    settings : DRHCSettings
    reference : Reference, optional
        Required for a leader: its desired trajectory.
    leader : str, optional
        Required for a follower: the vehicle it follows.
    offsets : OffsetSchedule, optional
        Required for a follower: desired ``q_i − q_leader`` in time.
    like : DRHCController, optional
        A controller of the same role and settings whose (read-only) structure to share,
        so that a large fleet builds its condensed problem once.
    root : str, optional
        The root leader of the follower's tree (``topology = "predecessor-leader"``).
    place_offsets : OffsetSchedule, optional
        Desired ``q_i − q_root`` in time (``topology = "predecessor-leader"``).
    structure : DRHCStructure, optional
        The structure to use (built from the settings if not given and no ``like``).
    successors : sequence of str
        The vehicle's own followers (``topology = "bidirectional"``).
    """

    def __init__(
        self,
        vehicle: str,
        base: LinearModel,
        settings: DRHCSettings,
        reference: Reference | None = None,
        leader: str | None = None,
        offsets: OffsetSchedule | None = None,
        like: DRHCController | None = None,
        root: str | None = None,
        place_offsets: OffsetSchedule | None = None,
        structure: DRHCStructure | None = None,
        successors: Sequence[str] = (),
        avoider: Avoider | None = None,
    ) -> None:
        if (reference is None) == (leader is None):
            raise ValueError("give a leader vehicle a reference, or a follower a leader (not both)")
        if leader is not None and offsets is None:
            raise ValueError("a follower needs an offset schedule")
        self.vehicle = vehicle
        self.vehicles = (vehicle,)
        self.base = base
        self.s = settings
        self.update_period = settings.update_period
        self.reference = reference
        self.leader = leader
        self.offsets = offsets
        self.compatibility_bound = (
            settings.compatibility_bound if settings.compatibility else np.inf
        )
        n, m, N = base.n_x, base.n_u, settings.horizon_steps
        self._n, self._m, self._N = n, m, N
        self.successors = tuple(successors) if leader is not None and settings.topology == "bidirectional" else ()
        if (
            structure is None and like is not None and like.s == settings
            and (like.leader is None) == (leader is None) and len(like.successors) == len(self.successors)
        ):
            structure = like.structure  # the same local problem: share the matrices (read-only)
        if structure is None:
            structure = build_structure(base, settings, leader is None, len(self.successors))
        self.structure: DRHCStructure = structure
        lay = structure.layout
        self.root = None
        self.place_offsets = place_offsets
        if lay is not None and "leader" in lay.terms:
            if root is None or place_offsets is None:
                raise ValueError("topology 'predecessor-leader' needs the root leader and place offsets")
            self.root = root
        nb = [] if leader is None else [leader]
        if self.root is not None and self.root != leader:
            nb.append(self.root)
        nb += [c for c in self.successors if c not in nb]
        if lay is not None and len(successor_terms(lay)) != len(self.successors):
            raise ValueError(f"vehicle {vehicle!r}: the structure has a different number of successors")
        self.neighbors = tuple(nb)
        self._build_solver()
        # keep-out rows (flotilla.control.constraints): listens to the vehicles it avoids
        self._avoid = None if avoider is None else LocalAvoidance(self, avoider)
        if avoider is not None:
            self.neighbors = tuple(dict.fromkeys((*self.neighbors, *avoider.others)))
        self.reset()

    # -- structure, read through public attributes of DRHCStructure ------------------------
    @property
    def pm(self) -> PredictionModel:
        return self.structure.pm

    @property
    def problem(self) -> CondensedProblem:
        return self.structure.problem

    @property
    def terminal(self) -> TerminalIngredients:
        return self.structure.terminal

    def _build_solver(self) -> None:
        """This vehicle's own solver workspace and buffers."""
        st, settings, N, m = self.structure, self.s, self._N, self._m
        pr = st.problem
        solver = settings.solver
        if solver == "auto":
            solver = "clarabel" if settings.terminal_epsilon is not None else "daqp"
        self.solver_name = solver
        self._qp_solver = None
        if solver != "casadi":
            soc: tuple[SOC, ...] = ()
            if st.soc_F is not None:
                assert settings.terminal_epsilon is not None
                eps = float(np.sqrt(settings.terminal_epsilon))
                soc = (SOC(st.soc_F, np.zeros(st.soc_F.shape[0]), eps),)
            self._qp_solver = make_solver(solver)
            if soc and not self._qp_solver.supports_soc:
                raise SolverError(f"solver {solver!r} cannot impose the terminal set (needs cones)")
            self._qp = QP(pr.H, np.zeros(pr.nu), st.lb0.copy(), st.ub0.copy(), soc=soc)
            self._qp_solver.setup(self._qp)
        self._pos = _as_index(self.base.position_indices)
        self._vel = _as_index(self.base.velocity_indices)
        self._c = np.zeros((N + 1, self.pm.ne))  # velocities of follower references stay zero
        self._pr = np.zeros(st.T.shape[1])
        self._y = np.zeros(pr.nu + pr.np_)
        self._lb = np.empty(N * m)
        self._ub = np.empty(N * m)

    # -- contract --------------------------------------------------------------------------
    def measurements(self) -> tuple[MeasurementRequest, ...]:
        if self.leader is None:
            return (MeasurementRequest("absolute", self.vehicle),)
        if self.s.model == "relative":
            out = [MeasurementRequest("relative", self.vehicle, self.leader)]
            if self.root is not None and self.root != self.leader:
                out.append(MeasurementRequest("relative", self.vehicle, self.root))
            out += [MeasurementRequest("relative", self.vehicle, c) for c in self.successors]
            lay = self.structure.layout
            if lay is not None and lay.headway:
                out.append(MeasurementRequest("absolute", self.vehicle))
            return tuple(out)
        return (
            MeasurementRequest("absolute", self.vehicle),
            MeasurementRequest("absolute", self.leader),
        )

    def reset(self) -> None:
        self._assumed = np.zeros((self._N, self._m))
        self._assumed_flat = self._assumed.reshape(-1)
        self._assumed_t0 = 0.0
        self._k = 0
        avoid = getattr(self, "_avoid", None)
        if avoid is not None:
            avoid.reset()

    def _shift_assumed(self, t: float) -> None:
        """Align the own assumed input with ``t`` (zero beyond the old horizon), as the neighbours do."""
        shift = int(round((t - self._assumed_t0) / self.update_period))
        a = np.zeros_like(self._assumed)
        if 0 < shift < self._N:
            a[: self._N - shift] = self._assumed[shift:]
        elif shift <= 0:
            a = self._assumed
        self._assumed = a
        self._assumed_flat = a.reshape(-1)
        self._assumed_t0 = t

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        return drive_plan(self.plan_steps(t, observation, inbox))

    def plan_steps(
        self, t: float, observation: Observation, inbox: Inbox
    ) -> Generator[RowRequest, RowSolution, Plan]:
        """:meth:`plan`, which yields its local problem when it has keep-out rows.

        The generator yields ``(H, f, lb, ub, rows, settings, solver)`` (the arguments of
        :func:`~flotilla.control.constraints.solve_with_rows`) and expects the
        :class:`~flotilla.control.constraints.RowSolution` back, so that a fleet
        (:class:`~flotilla.control.avoid_fleet.AvoidingFleet`) can solve the problems of
        all its vehicles in one batch; it returns the plan.
        """
        t_start = time.perf_counter()
        st = self.structure
        N, m, dt, pr = self._N, self._m, self.update_period, st.problem
        if self._k and abs(t - self._assumed_t0) > 1e-9 * max(1.0, abs(t)):
            self._shift_assumed(t)  # skipped updates (sequential schedule, outage): shift own plan
        q = self._fill_parameters(t, observation, inbox)
        if self._avoid is not None:
            self._avoid.steer(t, observation, q, inbox)  # deadlock resolution (may move the goal)
        if self._k == 0 or not self.s.compatibility:
            lb, ub = st.lb0, st.ub0
        else:
            b = self.compatibility_bound
            lb = np.maximum(st.lb0, self._assumed_flat - b, out=self._lb)
            ub = np.minimum(st.ub0, self._assumed_flat + b, out=self._ub)
        sol: Any  # a backend's Solution, or a RowSolution with keep-out rows
        if st.nlp is not None:
            sl = pr.slices
            p = st.T @ q
            w = p[sl["w"]].reshape(N, self.pm.mw) if self.pm.mw else None
            sol = st.nlp.solve(
                p[sl["z0"]],
                p[sl["c"]].reshape(N + 1, self.pm.ne),
                w,
                lb,
                ub,
                guess=self._assumed_flat,
            )
        else:
            assert self._qp_solver is not None
            f = st.F @ q
            rows = None if self._avoid is None else self._avoid.rows(t, observation, inbox, q, self._assumed_flat)
            if self._avoid is not None and self._k == 0 and self._avoid.avoider.others:
                sol = self._avoid.initial_plan()  # a plan the neighbours can trust from the start
            elif rows is not None and rows.count:
                t_out = time.perf_counter()
                sol = yield (pr.H, f, lb, ub, rows, self._avoid.avoider.s, self.solver_name)  # type: ignore[union-attr]
                t_start += time.perf_counter() - t_out  # the time away is the solver's, not this plan's
            else:
                soc_g = None if st.soc_G is None else (st.soc_G @ q,)
                self._qp_solver.update(f=f, lb=lb, ub=ub, soc_g=soc_g)
                sol = self._qp_solver.solve()
        status = sol.status
        fallback = not status.ok
        if fallback:
            U = self._assumed_flat.copy()
        elif st.nlp is not None:
            U = np.minimum(np.maximum(sol.x, lb), ub)
        else:
            U = sol.x
        controls = U.reshape(N, m)
        assumed = np.empty((N, m))
        assumed[:-1] = controls[1:]
        if self._avoid is not None and self._avoid.stop is not None:
            assumed[-1] = self._avoid.stop_input(U, q)  # corridors: every plan ends at rest
        elif self.s.padding == "terminal":
            eN = st.EN_U @ U + st.EN_p @ q
            pad = self.terminal.K @ eN[st.pad_rows]
            if self.s.u_max is not None:
                pad = np.clip(pad, -self.s.u_max, self.s.u_max)
            assumed[-1] = pad
        else:
            assumed[-1] = 0.0
        self._assumed = assumed
        self._assumed_flat = assumed.reshape(-1)
        self._assumed_t0 = t + dt
        self._k += 1
        if self._avoid is None:
            msg = AssumedControl(self.vehicle, t + dt, dt, assumed, self._k)
        else:
            msg = self._avoid.message(t, U, q, assumed[-1], assumed, self._k, inbox)
        elapsed = time.perf_counter() - t_start
        # diagnostics for the metrics (not part of computing the control)
        p = st.T @ q
        y = self._y
        y[: pr.nu] = U
        y[pr.nu :] = p
        const = float(p @ (pr.K @ p))
        if fallback or st.nlp is not None:
            cost = float(0.5 * U @ (pr.H @ U) + (pr.F @ p) @ U) + const
        else:
            cost = sol.cost + const
        ys = y[st.h0_idx]
        stage = float(ys @ (st.h0 @ ys))
        E = (pr.E @ y).reshape(N + 1, self.pm.ne)
        enorm = float(np.sqrt((E * E).sum(axis=1).max()))
        return Plan(
            self.vehicles,
            t,
            controls[:, None, :],
            cost,
            stage,
            status,
            elapsed,
            sol.iterations,
            fallback,
            (msg,),
            enorm,
        )

    # -- pieces ----------------------------------------------------------------------------
    def _fill_parameters(self, t: float, obs: Observation, inbox: Inbox) -> Array:
        """The parameter vector of this update: ``q = (z0, r, w)`` (no preview) or the full ``p``."""
        N, n, m, nz = self._N, self._n, self._m, self.pm.nz
        q = self._pr
        lay = self.structure.layout
        if lay is not None and not lay.paper:
            return self._fill_terms(t, obs, inbox, lay)
        if self.leader is None:
            q[:nz] = obs.absolute[self.vehicle]
        elif self.s.model == "relative":
            q[:nz] = obs.relative[(self.vehicle, self.leader)]
        else:
            q[:n] = obs.absolute[self.vehicle]
            q[n:nz] = obs.absolute[self.leader]
        if self.leader is not None:
            q[q.shape[0] - N * m :] = inbox.assumed_controls(self.leader, t, N, m).reshape(-1)
        if self.structure.reduced:
            if self.leader is None:
                assert self.reference is not None
                r = self.reference.state(t)
            else:
                assert self.offsets is not None
                r = self.offsets.offset(self.vehicle, t)
            q[nz : nz + r.shape[0]] = r
            return q
        c = self._c
        dt = self.update_period
        if self.leader is None:
            assert self.reference is not None
            ref = self.reference.sample(t, dt, N + 1, True)
            d = len(self.base.position_indices)
            c[:, self._pos] = ref[:, :d]
            if self.base.velocity_indices:
                c[:, self._vel] = ref[:, d : 2 * d]
        else:
            assert self.offsets is not None
            c[:, self._pos] = self.offsets.sample(self.vehicle, t, dt, N + 1, True)
        q[nz : nz + c.size] = c.reshape(-1)
        return q

    def _fill_terms(self, t: float, obs: Observation, inbox: Inbox, lay: TermLayout) -> Array:
        """``q`` of a follower with the string-stable terms (:mod:`flotilla.control.drhc_terms`)."""
        N, m, v = self._N, self._m, self.vehicle
        assert self.leader is not None and self.offsets is not None
        q = self._pr
        rel = obs.relative[(v, self.leader)]
        q[lay.z0("predecessor")] = rel
        q[lay.r("predecessor")] = self.offsets.offset(v, t)
        q[lay.w("predecessor")] = inbox.assumed_controls(self.leader, t, N, m).reshape(-1)
        if "leader" in lay.terms:
            assert self.root is not None and self.place_offsets is not None
            q[lay.z0("leader")] = rel if self.root == self.leader else obs.relative[(v, self.root)]
            q[lay.r("leader")] = self.place_offsets.offset(v, t)
            q[lay.w("leader")] = inbox.assumed_controls(self.root, t, N, m).reshape(-1)
        for term, c in zip(successor_terms(lay), self.successors):
            q[lay.z0(term)] = obs.relative[(v, c)]
            q[lay.r(term)] = -self.offsets.offset(c, t)
            q[lay.w(term)] = inbox.assumed_controls(c, t, N, m).reshape(-1)
        if "move" in lay.terms:
            q[lay.z0("move")] = 0.0
            q[lay.w("move")] = self._assumed_flat
        if lay.headway:
            q[lay.own_state] = obs.absolute[v]
        return q

    def __repr__(self) -> str:
        role = "leader" if self.leader is None else f"follower of {self.leader!r}"
        return f"DRHCController({self.vehicle!r}, {role}, model={self.s.model!r}, solver={self.solver_name!r})"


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


def _as_index(indices: tuple[int, ...]) -> slice | NDArray[np.intp]:
    """A slice when the indices are contiguous (faster to assign through), else an index array."""
    if indices and list(indices) == list(range(indices[0], indices[-1] + 1)):
        return slice(indices[0], indices[-1] + 1)
    return np.asarray(indices, dtype=int)


__all__ = ["DRHCController", "DRHCSettings", "DRHCStructure", "SolveStatus", "build_structure", "drive_plan"]
