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
from dataclasses import dataclass
from typing import Literal

import numpy as np

from flotilla.control.base import (
    AssumedControl,
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
)
from flotilla.control.condensed import CondensedProblem
from flotilla.control.prediction import PredictionModel
from flotilla.control.terminal import terminal_ingredients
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

    @property
    def compatibility_bound(self) -> float:
        """``δ² κ``."""
        return self.update_period**2 * self.kappa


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
    """

    def __init__(
        self,
        vehicle: str,
        base: LinearModel,
        settings: DRHCSettings,
        reference: Reference | None = None,
        leader: str | None = None,
        offsets: OffsetSchedule | None = None,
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
        self.neighbors = () if leader is None else (leader,)
        self.compatibility_bound = settings.compatibility_bound if settings.compatibility else np.inf
        n, m, N = base.n_x, base.n_u, settings.horizon_steps
        self._n, self._m, self._N = n, m, N
        if leader is None:
            self.pm = PredictionModel.leader(base)
            Q = settings.Q if settings.Q is not None else np.eye(n)
        elif settings.model == "relative":
            self.pm = PredictionModel.relative(base)
            Q = settings.Q_rel if settings.Q_rel is not None else np.eye(n)
        elif settings.model == "absolute":
            self.pm = PredictionModel.absolute(base)
            Q = settings.Q_rel if settings.Q_rel is not None else np.eye(n)
        else:
            raise ValueError(f"unknown DRHC model {settings.model!r}")
        R = settings.R if settings.R is not None else np.eye(m)
        self.Q, self.R = np.asarray(Q, float), np.asarray(R, float)
        dt = settings.update_period
        self.terminal = terminal_ingredients(base.A, base.B, self.Q, self.R, dt)
        if settings.terminal_cost == "riccati":
            P = self.terminal.P_riccati
        else:
            P = settings.P if settings.P is not None else np.eye(n)
        self.P = np.asarray(P, float)
        self.problem = CondensedProblem(self.pm, self.Q, self.R, self.P, dt, N)
        solver = settings.solver
        if solver == "auto":
            solver = "clarabel" if settings.terminal_epsilon is not None else "daqp"
        self.solver_name = solver
        pr = self.problem
        umax = np.inf if settings.u_max is None else float(settings.u_max)
        self._lb0 = np.full(N * m, -umax)
        self._ub0 = np.full(N * m, umax)
        self._nlp = None
        self._qp_solver = None
        soc: tuple[SOC, ...] = ()
        if settings.terminal_epsilon is not None:
            L = np.linalg.cholesky(self.P)
            self._soc_F = L.T @ pr.EN[:, : pr.nu]
            self._soc_G = L.T @ pr.EN[:, pr.nu :]
            soc = (SOC(self._soc_F, np.zeros(n), float(np.sqrt(settings.terminal_epsilon))),)
        if solver == "casadi":
            from flotilla.control.local_nlp import LocalNLP

            self._nlp = LocalNLP(self.pm, self.Q, self.R, self.P, dt, N, settings.terminal_epsilon)
        else:
            self._qp_solver = make_solver(solver)
            if soc and not self._qp_solver.supports_soc:
                raise SolverError(f"solver {solver!r} cannot impose the terminal set (needs cones)")
            self._qp = QP(pr.H, np.zeros(pr.nu), self._lb0.copy(), self._ub0.copy(), soc=soc)
            self._qp_solver.setup(self._qp)
        # reference layout: positions and velocities in the model's state order
        self._pos = np.asarray(base.position_indices)
        self._vel = np.asarray(base.velocity_indices, dtype=int)
        self._c = np.zeros((N + 1, self.pm.ne))
        self.reset()

    # -- contract --------------------------------------------------------------------------
    def measurements(self) -> tuple[MeasurementRequest, ...]:
        if self.leader is None:
            return (MeasurementRequest("absolute", self.vehicle),)
        if self.s.model == "relative":
            return (MeasurementRequest("relative", self.vehicle, self.leader),)
        return (
            MeasurementRequest("absolute", self.vehicle),
            MeasurementRequest("absolute", self.leader),
        )

    def reset(self) -> None:
        self._assumed = np.zeros((self._N, self._m))
        self._k = 0
        self._last_U: Array | None = None

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        t_start = time.perf_counter()
        N, m, dt = self._N, self._m, self.update_period
        z0, w = self._initial_state(observation, inbox, t)
        c = self._references(t)
        pr = self.problem
        p = pr.parameters(z0, c, w)
        first = self._k == 0
        lb, ub = self._lb0, self._ub0
        if not first and self.s.compatibility:
            a = self._assumed.ravel()
            b = self.compatibility_bound
            lb = np.maximum(lb, a - b)
            ub = np.minimum(ub, a + b)
        if self._nlp is not None:
            sol = self._nlp.solve(z0, c, w, lb, ub, guess=self._assumed.ravel())
        else:
            assert self._qp_solver is not None
            soc_g = None if self.s.terminal_epsilon is None else (self._soc_G @ p,)
            self._qp_solver.update(f=pr.F @ p, lb=lb, ub=ub, soc_g=soc_g)
            sol = self._qp_solver.solve()
        fallback = not sol.status.ok
        U = self._assumed.ravel().copy() if fallback else np.clip(sol.x, lb, ub)
        y = np.concatenate([U, p])
        cost = float(0.5 * U @ (pr.H @ U) + (pr.F @ p) @ U + p @ (pr.K @ p))
        stage = float(y @ (pr.H0 @ y))
        E = pr.errors(U, p)
        controls = U.reshape(N, m)
        if self.s.padding == "terminal":
            pad = self.terminal.K @ E[-1]
            if self.s.u_max is not None:
                pad = np.clip(pad, -self.s.u_max, self.s.u_max)
        else:
            pad = np.zeros(m)
        self._assumed = np.vstack([controls[1:], pad[None, :]])
        self._k += 1
        msg = AssumedControl(self.vehicle, t + dt, dt, self._assumed, self._k)
        elapsed = time.perf_counter() - t_start
        return Plan(
            vehicles=self.vehicles,
            t=t,
            controls=controls[:, None, :],
            cost=cost,
            stage_cost=stage,
            status=sol.status,
            solve_time=elapsed,
            iterations=sol.iterations,
            fallback=fallback,
            messages=(msg,),
            error_norm=float(np.sqrt((E * E).sum(axis=1).max())),
        )

    # -- pieces ----------------------------------------------------------------------------
    def _initial_state(self, obs: Observation, inbox: Inbox, t: float) -> tuple[Array, Array | None]:
        if self.leader is None:
            return obs.absolute[self.vehicle], None
        w = inbox.assumed_controls(self.leader, t, self._N, self._m)
        if self.s.model == "relative":
            return obs.relative[(self.vehicle, self.leader)], w
        return np.concatenate([obs.absolute[self.vehicle], obs.absolute[self.leader]]), w

    def _references(self, t: float) -> Array:
        N, dt = self._N, self.update_period
        c = self._c
        if self.leader is None:
            assert self.reference is not None
            ref = self.reference.sample(t, dt, N + 1, self.s.preview)
            d = len(self._pos)
            c[:, self._pos] = ref[:, :d]
            if len(self._vel):
                c[:, self._vel] = ref[:, d : 2 * d]
        else:
            assert self.offsets is not None
            c[:, self._pos] = self.offsets.sample(self.vehicle, t, dt, N + 1, self.s.preview)
            if len(self._vel):
                c[:, self._vel] = 0.0
        return c

    def __repr__(self) -> str:
        role = "leader" if self.leader is None else f"follower of {self.leader!r}"
        return f"DRHCController({self.vehicle!r}, {role}, model={self.s.model!r}, solver={self.solver_name!r})"


__all__ = ["DRHCController", "DRHCSettings", "SolveStatus"]
