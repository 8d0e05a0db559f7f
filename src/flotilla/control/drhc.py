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
from typing import Any, Literal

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
from flotilla.control.constraints import Avoider, LocalAvoidance, solve_with_rows
from flotilla.control.local_nlp import LocalNLP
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
    like : DRHCController, optional
        A controller of the same role and settings whose (read-only) matrices to share,
        so that a large fleet builds its condensed problem once.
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
        self.neighbors = () if leader is None else (leader,)
        self.compatibility_bound = (
            settings.compatibility_bound if settings.compatibility else np.inf
        )
        n, m, N = base.n_x, base.n_u, settings.horizon_steps
        self._n, self._m, self._N = n, m, N
        if like is not None and like.s == settings and (like.leader is None) == (leader is None):
            # the same local problem structure: share the matrices (read-only), own the solver
            for name in _SHARED:
                setattr(self, name, getattr(like, name))
        else:
            self._build_structure()
        self._build_solver()
        # keep-out rows (flotilla.control.constraints): listens to the vehicles it avoids
        self._avoid = None if avoider is None else LocalAvoidance(self, avoider)
        if avoider is not None:
            self.neighbors = tuple(dict.fromkeys((*self.neighbors, *avoider.others)))
        self.reset()

    def _build_structure(self) -> None:
        """Condensed problem, terminal ingredients and parameter maps (shareable, read-only)."""
        base, settings, leader = self.base, self.s, self.leader
        n, m, N = self._n, self._m, self._N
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
        pr = self.problem
        umax = np.inf if settings.u_max is None else float(settings.u_max)
        self._lb0 = np.full(N * m, -umax)
        self._ub0 = np.full(N * m, umax)
        self._soc_F: Array | None = None
        self._soc_G: Array | None = None
        if settings.terminal_epsilon is not None:
            L = np.linalg.cholesky(self.P)
            self._soc_F = L.T @ pr.EN[:, : pr.nu]
            self._soc_G = L.T @ pr.EN[:, pr.nu :]  # replaced by its reduced form below
        self._nlp = None
        if settings.solver == "casadi":
            self._nlp = LocalNLP(self.pm, self.Q, self.R, self.P, dt, N, settings.terminal_epsilon)
        # Without preview the references over the horizon are a linear map of one vector r
        # (the leader's reference position and velocity at t, or the follower's offset):
        # fold that map into the QP data, so per update only (z0, r, w) is assembled.
        self._reduced = not settings.preview
        self._T = self._reduction_map() if self._reduced else np.eye(pr.np_)
        self._F = pr.F @ self._T
        self._EN_U = pr.EN[:, : pr.nu]
        self._EN_p = pr.EN[:, pr.nu :] @ self._T
        if self._soc_G is not None:
            self._soc_G = self._soc_G @ self._T
        # the first interval's cost involves only z0, c0, u0, w0: keep that block of H0
        self._h0_idx = np.flatnonzero(np.abs(pr.H0).sum(axis=0) > 0)
        self._h0 = pr.H0[np.ix_(self._h0_idx, self._h0_idx)]

    def _build_solver(self) -> None:
        """This vehicle's own solver workspace and buffers."""
        settings, pr, N, m = self.s, self.problem, self._N, self._m
        solver = settings.solver
        if solver == "auto":
            solver = "clarabel" if settings.terminal_epsilon is not None else "daqp"
        self.solver_name = solver
        self._qp_solver = None
        if solver != "casadi":
            soc: tuple[SOC, ...] = ()
            if self._soc_F is not None:
                assert settings.terminal_epsilon is not None
                eps = float(np.sqrt(settings.terminal_epsilon))
                soc = (SOC(self._soc_F, np.zeros(self._soc_F.shape[0]), eps),)
            self._qp_solver = make_solver(solver)
            if soc and not self._qp_solver.supports_soc:
                raise SolverError(f"solver {solver!r} cannot impose the terminal set (needs cones)")
            self._qp = QP(pr.H, np.zeros(pr.nu), self._lb0.copy(), self._ub0.copy(), soc=soc)
            self._qp_solver.setup(self._qp)
        self._pos = _as_index(self.base.position_indices)
        self._vel = _as_index(self.base.velocity_indices)
        self._c = np.zeros((N + 1, self.pm.ne))  # velocities of follower references stay zero
        self._pr = np.zeros(self._T.shape[1])
        self._y = np.zeros(pr.nu + pr.np_)
        self._lb = np.empty(N * m)
        self._ub = np.empty(N * m)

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
        t_start = time.perf_counter()
        N, m, dt, pr = self._N, self._m, self.update_period, self.problem
        q = self._fill_parameters(t, observation, inbox)
        if self._avoid is not None:
            self._avoid.steer(t, observation, q)  # deadlock resolution (may move the goal)
        if self._k and abs(t - self._assumed_t0) > 1e-9 * max(1.0, abs(t)):
            self._shift_assumed(t)  # skipped updates (sequential schedule, outage): shift own plan
        if self._k == 0 or not self.s.compatibility:
            lb, ub = self._lb0, self._ub0
        else:
            b = self.compatibility_bound
            lb = np.maximum(self._lb0, self._assumed_flat - b, out=self._lb)
            ub = np.minimum(self._ub0, self._assumed_flat + b, out=self._ub)
        sol: Any  # a backend's Solution, or a RowSolution with keep-out rows
        if self._nlp is not None:
            sl = pr.slices
            p = self._T @ q
            w = p[sl["w"]].reshape(N, self.pm.mw) if self.pm.mw else None
            sol = self._nlp.solve(
                p[sl["z0"]],
                p[sl["c"]].reshape(N + 1, self.pm.ne),
                w,
                lb,
                ub,
                guess=self._assumed_flat,
            )
        else:
            assert self._qp_solver is not None
            f = self._F @ q
            rows = None if self._avoid is None else self._avoid.rows(t, observation, inbox, q, self._assumed_flat)
            if self._avoid is not None and self._k == 0 and self._avoid.avoider.others:
                sol = self._avoid.initial_plan()  # a plan the neighbours can trust from the start
            elif rows is not None and rows.count:
                sol = solve_with_rows(pr.H, f, lb, ub, rows, self._avoid.avoider.s, self.solver_name)  # type: ignore[union-attr]
            else:
                soc_g = None if self._soc_G is None else (self._soc_G @ q,)
                self._qp_solver.update(f=f, lb=lb, ub=ub, soc_g=soc_g)
                sol = self._qp_solver.solve()
        status = sol.status
        fallback = not status.ok
        if fallback:
            U = self._assumed_flat.copy()
        elif self._nlp is not None:
            U = np.minimum(np.maximum(sol.x, lb), ub)
        else:
            U = sol.x
        controls = U.reshape(N, m)
        assumed = np.empty((N, m))
        assumed[:-1] = controls[1:]
        if self.s.padding == "terminal":
            pad = self.terminal.K @ (self._EN_U @ U + self._EN_p @ q)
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
        p = self._T @ q
        y = self._y
        y[: pr.nu] = U
        y[pr.nu :] = p
        const = float(p @ (pr.K @ p))
        if fallback or self._nlp is not None:
            cost = float(0.5 * U @ (pr.H @ U) + (pr.F @ p) @ U) + const
        else:
            cost = sol.cost + const
        ys = y[self._h0_idx]
        stage = float(ys @ (self._h0 @ ys))
        E = (pr._E @ y).reshape(N + 1, self.pm.ne)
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
    def _reduction_map(self) -> Array:
        """``p = T (z0, r, w)`` when references are held over the horizon (no preview)."""
        pr, N, ne = self.problem, self._N, self.pm.ne
        d = len(self.base.position_indices)
        pos = list(self.base.position_indices)
        vel = list(self.base.velocity_indices)
        nr = 2 * d if self.leader is None else d
        G = np.zeros(((N + 1) * ne, nr))
        for j in range(N + 1):
            rows = j * ne
            for a, i in enumerate(pos):
                G[rows + i, a] = 1.0
                if self.leader is None:
                    G[rows + i, d + a] = (
                        j * self.update_period
                    )  # position moves with the held velocity
            if self.leader is None:
                for a, i in enumerate(vel):
                    G[rows + i, d + a] = 1.0
        nz, nw = self.pm.nz, N * self.pm.mw
        T = np.zeros((pr.np_, nz + nr + nw))
        T[:nz, :nz] = np.eye(nz)
        T[nz : nz + (N + 1) * ne, nz : nz + nr] = G
        T[nz + (N + 1) * ne :, nz + nr :] = np.eye(nw)
        return T

    def _fill_parameters(self, t: float, obs: Observation, inbox: Inbox) -> Array:
        """The parameter vector of this update: ``(z0, r, w)`` (no preview) or the full ``p``."""
        N, n, m, nz = self._N, self._n, self._m, self.pm.nz
        q = self._pr
        if self.leader is None:
            q[:nz] = obs.absolute[self.vehicle]
        elif self.s.model == "relative":
            q[:nz] = obs.relative[(self.vehicle, self.leader)]
        else:
            q[:n] = obs.absolute[self.vehicle]
            q[n:nz] = obs.absolute[self.leader]
        if self.leader is not None:
            q[q.shape[0] - N * m :] = inbox.assumed_controls(self.leader, t, N, m).reshape(-1)
        if self._reduced:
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

    def __repr__(self) -> str:
        role = "leader" if self.leader is None else f"follower of {self.leader!r}"
        return f"DRHCController({self.vehicle!r}, {role}, model={self.s.model!r}, solver={self.solver_name!r})"


#: attributes a controller with the same settings and role can share (read-only)
_SHARED = (
    "pm", "Q", "R", "terminal", "P", "problem", "_lb0", "_ub0", "_soc_F", "_soc_G", "_nlp",
    "_reduced", "_T", "_F", "_EN_U", "_EN_p", "_h0_idx", "_h0",
)


def _as_index(indices: tuple[int, ...]) -> slice | Array:
    """A slice when the indices are contiguous (faster to assign through), else an index array."""
    if indices and list(indices) == list(range(indices[0], indices[-1] + 1)):
        return slice(indices[0], indices[-1] + 1)
    return np.asarray(indices, dtype=int)


__all__ = ["DRHCController", "DRHCSettings", "SolveStatus"]
