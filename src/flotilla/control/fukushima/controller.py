"""Distributed MPC with mixed-integer collision avoidance (Fukushima, Kon & Matsuno, CDC-ECC 2005).

Each follower ``i`` of a virtual leader drives its offset point ``z_i`` (a distance ``d``
ahead of the axle, :mod:`flotilla.models.offset_point`) to the reference
``z_i^r = p_l + R(θ_l) μ_i``, ``μ_i = (r_i, l_i)`` in the leader's frame. The input
``(v, ω) = G(θ)⁻¹ (ż^r − λ e + w)`` makes the error ``e = z − z^r`` obey ``ė = −λ e + w``
and leaves ``w`` to a local MPC::

    minimise    ∫ wᵀ R w dt  over [t, t + T]       (T = N δ, w held over each δ)
    subject to  e⁺ = a e + b w                      (exact ZOH of ė = −λe + w)
                ‖z_i(t_k) − ẑ_j(t_k)‖∞ ≥ ψ          every other follower j, k = 1..N
                ‖w‖∞ ≤ w_max,   ‖e(t_k)‖∞ ≤ η,    ‖e(t + T)‖∞ ≤ η_T

where ``ẑ_j`` is the predicted trajectory that follower j last sent. The ∞-norm
constraint is a disjunction of four half-planes per step and pair,
``Δx ≥ ψ ∨ −Δx ≥ ψ ∨ Δy ≥ ψ ∨ −Δy ≥ ψ`` (``Δ = z_i − ẑ_j``), written with binaries and a
big-M Ψ: ``encoding = "paper"`` uses four binaries ``k_m`` per step and pair,
``±Δ_c + Ψ k_m ≥ ψ`` and ``Σ_m k_m ≤ 3`` (as in the slides); ``"log"`` uses two,
``(b₁, b₂)`` numbering the four disjuncts, which halves the depth of the branch and
bound. The result is a mixed-integer QP in ``x = (w_0, …, w_{N−1}, binaries)``.

Set up once, update vectors
---------------------------
:class:`LocalMIQP` builds ``H`` and ``A`` once per follower; per update only the row
bounds change: the measured error enters every row through ``a^k e_0``, the reference and
the other followers' predictions enter the big-M rows' lower bounds. The QP goes to one of
the backends behind :func:`~flotilla.solvers.base.make_solver`: ``"daqp"`` (DAQP's
branch and bound on binary rows, the default), ``"scip"`` (PySCIPOpt) or ``"enumerate"``
(every binary assignment, the test oracle). The binaries get the tiny cost ``ε b²``
(``binary_weight``) so that ``H`` is positive definite, as DAQP needs; it adds at most
``ε`` per binary set to one, and :attr:`MIQPSolution.cost` is the exact ``∫ wᵀ R w``.

Schedule and messages
---------------------
With ``sim.schedule = "sequential"`` only follower ``k mod n`` re-optimizes at update
``k``; the others keep executing their plan. A plan is ``L = N + n`` intervals long:
the optimized ``w`` followed by ``w = 0`` (the error then decays as ``e^{−λt}``; this is
the "append zero" of the paper, zero in ``w``, not in ``(v, ω)``), so a follower never
runs past its plan before its next turn. What a follower knows of the others arrives only
as :class:`PredictedTrajectory` messages: the sender's predicted offset points at
``t0, t0 + δ, …, t0 + L δ``, including the zero tail. At update 0 every follower
initializes (``w = 0``, no solve) and sends its first prediction (``plans_at_start``);
so the first optimization is follower 1's (index 1) at ``t = δ``, then 2, …, and
follower 0's at ``t = n δ``, each knowing every other follower's prediction.

The constant ``(v, ω)`` that the plant holds over an interval is, with
``hold = "exact"`` (default), the one that puts the offset point exactly on the
predicted sample (:meth:`~flotilla.models.offset_point.OffsetPoint.hold_inputs`), so the
collision constraints hold on the plant at every sample; ``hold = "linearizing"``
applies the paper's ``G(θ)⁻¹(ż^r − λe + w)`` evaluated at the sample and held (a
sampled version of the continuous law, with a small model mismatch).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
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
from flotilla.formation.leader_frame import follower_reference
from flotilla.formation.paths import Path, feedforward
from flotilla.models.base import Array, VehicleModel
from flotilla.models.offset_point import OffsetPoint, error_model
from flotilla.models.unicycle import wrap_angle
from flotilla.solvers.base import QP, QPSolver, SolveStatus, make_solver, solver_defaults

#: Tolerance on the collision constraint when counting violations, m.
COLLISION_TOL = 1e-6


# -- settings --------------------------------------------------------------------------------
@dataclass(frozen=True)
class FukushimaSettings:
    """Settings of one follower's local problem.

    Parameters
    ----------
    update_period : float
        δ, s (the sampling of the error model and the hold of ``w``).
    horizon : int
        N, steps (T = N δ).
    lam : float
        λ > 0 of ``ė = −λ e + w``, 1/s.
    eta : float
        η: bound on ``‖e(t_k)‖∞`` at every predicted sample (the feasibility constraint), m.
    terminal_bound : float, optional
        η_T: bound on ``‖e(t + T)‖∞`` (default η).
    psi : float
        ψ: safety distance between offset points in the ∞-norm, m.
    big_m : float
        Ψ, m.
    d : float
        Offset of the point ahead of the axle, m.
    R : ndarray, shape (2, 2)
        Weight on ``w``.
    w_max : float, optional
        Bound on ``‖w‖∞``, m/s (None: unbounded).
    collision : bool
        Impose the collision-avoidance constraints.
    encoding : {"paper", "log"}
        Four binaries per step and pair with ``Σ ≤ 3``, or two.
    solver : str
        MIQP backend: ``"daqp"``, ``"scip"`` or ``"enumerate"``.
    hold : {"exact", "linearizing"}
        How the plan becomes the ``(v, ω)`` held by the plant (module docstring).
    binary_weight : float
        ε of the ``ε b²`` cost of each binary (keeps ``H`` positive definite).
    solver_settings : mapping
        Passed to the backend.
    """

    update_period: float
    horizon: int = 3
    lam: float = 0.3
    eta: float = 0.6
    terminal_bound: float | None = None
    psi: float = 0.45
    big_m: float = 30.0
    d: float = 0.15
    R: Array = field(default_factory=lambda: np.eye(2))
    w_max: float | None = None
    collision: bool = True
    encoding: Literal["paper", "log"] = "paper"
    solver: str = "daqp"
    hold: Literal["exact", "linearizing"] = "exact"
    binary_weight: float = 1e-7
    solver_settings: Mapping[str, Any] = field(default_factory=dict)

    @property
    def eta_terminal(self) -> float:
        """η_T (η when not given)."""
        return self.eta if self.terminal_bound is None else self.terminal_bound


# -- the local MIQP -------------------------------------------------------------------------
#: per disjunct m: (sign s_m, axis c_m); the row is s_m Δ_c(k) ≥ ψ
_DISJUNCTS = ((1.0, 0), (-1.0, 0), (1.0, 1), (-1.0, 1))
#: ``encoding = "log"``: row m is relaxed by Ψ (coef_m · (b₁, b₂) + const_m)
_LOG_COEF = np.array([[1.0, 1.0], [-1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
_LOG_CONST = np.array([0.0, 1.0, 1.0, 2.0])


@dataclass(frozen=True)
class MIQPSolution:
    """One solve of :class:`LocalMIQP`.

    Parameters
    ----------
    w : ndarray, shape (N, 2)
        Optimal inputs (NaN when not ``status.ok``), m/s.
    status : SolveStatus
    cost : float
        ``δ Σ_k w_kᵀ R w_k`` (= ``∫ wᵀ R w``), without the binaries' ε.
    time : float
        Backend wall time, s.
    iterations : int
        Backend's count (DAQP: active-set iterations over the tree; SCIP: nodes;
        enumerate: QPs solved).
    binaries : ndarray
        The binaries' values.
    """

    w: Array
    status: SolveStatus
    cost: float
    time: float
    iterations: int
    binaries: Array


class LocalMIQP:
    """The local problem of one follower against ``n_others`` others, built once.

    Parameters
    ----------
    settings : FukushimaSettings
    n_others : int
        Number of other followers (0, or with ``collision = False``: a plain QP).

    Notes
    -----
    Variables ``x = (w_0x, w_0y, …, w_{N−1,y}, binaries)``; rows (in this order): the
    path bound (2N), the terminal bound (2), the big-M rows (4 per step and other
    follower, step-major) and, for ``encoding = "paper"``, one ``Σ k ≤ 3`` row per step
    and other follower. The binaries are variables with bounds [0, 1] marked in
    ``QP.binary_vars`` (DAQP branches on simple bounds far more robustly than on rows).
    """

    def __init__(self, settings: FukushimaSettings, n_others: int) -> None:
        s = settings
        self.settings = s
        N = s.horizon
        self.N = N
        self.J = n_others if s.collision else 0
        self.a, self.b = error_model(s.lam, s.update_period)
        a, b = self.a, self.b
        self.group = 4 if s.encoding == "paper" else 2
        nw = 2 * N
        nb = N * self.J * self.group
        n = nw + nb
        self.nw, self.nb, self.n = nw, nb, n
        # e(k) = a^k e0 + Γ[k−1] w_c, k = 1..N, per axis
        self.phi = a ** np.arange(1, N + 1)
        Gam = np.zeros((N, N))
        for k in range(1, N + 1):
            for j in range(k):
                Gam[k - 1, j] = a ** (k - 1 - j) * b
        E = np.zeros((N, 2, n))  # E[k−1, c] @ x = e_c(k) − a^k e0_c
        for c in range(2):
            E[:, c, c:nw:2] = Gam
        self.E = E
        rows: list[Array] = [E.reshape(2 * N, n), E[N - 1]]
        n_col = 4 * N * self.J
        C = np.zeros((N, self.J, 4, n))
        for k in range(N):
            for j in range(self.J):
                base = nw + (k * self.J + j) * self.group
                for m, (sgn, c) in enumerate(_DISJUNCTS):
                    C[k, j, m] = sgn * E[k, c]
                    if s.encoding == "paper":
                        C[k, j, m, base + m] = s.big_m
                    else:
                        C[k, j, m, base : base + 2] = s.big_m * _LOG_COEF[m]
        rows.append(C.reshape(n_col, n))
        n_sum = N * self.J if s.encoding == "paper" else 0
        S = np.zeros((n_sum, n))
        for g in range(n_sum):
            S[g, nw + 4 * g : nw + 4 * g + 4] = 1.0
        rows.append(S)
        A = np.vstack(rows)
        self.m = A.shape[0]
        self._sl = {
            "path": slice(0, 2 * N),
            "terminal": slice(2 * N, 2 * N + 2),
            "collision": slice(2 * N + 2, 2 * N + 2 + n_col),
            "sum": slice(2 * N + 2 + n_col, self.m),
        }
        lower = np.full(self.m, -np.inf)
        upper = np.full(self.m, np.inf)
        upper[self._sl["sum"]] = 3.0
        binary_vars = np.zeros(n, dtype=bool)
        binary_vars[nw:] = True
        H = np.zeros((n, n))
        Rd = 2.0 * s.update_period * np.asarray(s.R, float)
        for k in range(N):
            H[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = Rd
        H[nw:, nw:] = 2.0 * s.binary_weight * np.eye(nb)
        wm = math.inf if s.w_max is None else float(s.w_max)
        lb = np.concatenate([np.full(nw, -wm), np.zeros(nb)])
        ub = np.concatenate([np.full(nw, wm), np.ones(nb)])
        self.qp = QP(
            H, np.zeros(n), lb, ub, A, lower, upper, binary_vars=binary_vars if nb else None
        )
        self._lower = lower
        self._upper = upper
        # constant part of the collision rows' lower bounds: ψ − Ψ const_m
        const = np.full(4, s.psi)
        if s.encoding == "log":
            const = s.psi - s.big_m * _LOG_CONST
        self._col_const = const
        self._sign = np.array([d[0] for d in _DISJUNCTS])
        self._axis = np.array([d[1] for d in _DISJUNCTS])
        name = s.solver
        self.solver: QPSolver = make_solver(name, **{**solver_defaults(name), **s.solver_settings})
        self.solver.setup(self.qp)

    def bounds(
        self, e0: Array, z_ref: Array, others: Sequence[Array | None]
    ) -> tuple[Array, Array]:
        """Row bounds for one update.

        Parameters
        ----------
        e0 : ndarray, shape (2,)
            Measured error of the offset point, m.
        z_ref : ndarray, shape (N, 2)
            Reference of the offset point at ``t_1 … t_N``, m.
        others : sequence of (ndarray, shape (N, 2)) or None
            Each other follower's predicted offset point at ``t_1 … t_N`` (None: unknown,
            its rows are dropped).

        Returns
        -------
        lower, upper : ndarray, shape (m,)
        """
        s = self.settings
        N = self.N
        free = self.phi[:, None] * np.asarray(e0, float)[None, :]  # (N, 2)
        lower, upper = self._lower, self._upper
        lower[self._sl["path"]] = (-s.eta - free).ravel()
        upper[self._sl["path"]] = (s.eta - free).ravel()
        eT = s.eta_terminal
        lower[self._sl["terminal"]] = -eT - free[N - 1]
        upper[self._sl["terminal"]] = eT - free[N - 1]
        if self.J:
            low = np.empty((N, self.J, 4))
            zf = np.asarray(z_ref, float) + free  # z_i(k) − Γ w
            for j, zj in enumerate(others):
                if zj is None:
                    low[:, j, :] = -np.inf
                    continue
                delta = zf - np.asarray(zj, float)  # (N, 2)
                low[:, j, :] = self._col_const - self._sign * delta[:, self._axis]
            lower[self._sl["collision"]] = low.ravel()
        return lower, upper

    def solve(self, e0: Array, z_ref: Array, others: Sequence[Array | None]) -> MIQPSolution:
        """Update the bounds and solve (see :meth:`bounds` for the arguments)."""
        lower, upper = self.bounds(e0, z_ref, others)
        self.solver.update(lower=lower, upper=upper)
        sol = self.solver.solve()
        return self._solution(sol)

    def _solution(self, sol: Any) -> MIQPSolution:
        nw = self.nw
        if not sol.status.ok:
            return MIQPSolution(
                np.full((self.N, 2), np.nan), sol.status, math.nan, sol.time, sol.iterations,
                np.full(self.nb, np.nan),
            )  # fmt: skip
        w = np.asarray(sol.x[:nw], float).reshape(self.N, 2)
        R = np.asarray(self.settings.R, float)
        cost = float(self.settings.update_period * np.einsum("ki,ij,kj->", w, R, w))
        return MIQPSolution(w, sol.status, cost, sol.time, sol.iterations, sol.x[nw:].copy())

    def predict(self, e0: Array, w: Array) -> Array:
        """Errors ``e(t_1) … e(t_N)`` under ``w`` (N, 2), shape (N, 2)."""
        x = np.zeros(self.n)
        x[: self.nw] = np.asarray(w, float).ravel()
        return self.phi[:, None] * np.asarray(e0, float)[None, :] + self.E[:, :, :] @ x


# -- the virtual leader and the references ---------------------------------------------------
@dataclass(frozen=True)
class VirtualLeader:
    """The virtual leader: a fixed pose, or a path driven forwards (or in reverse).

    Parameters
    ----------
    position : (float, float)
        Where it stands when it has no path, m.
    heading : float
        Its heading when it has no path (or while its path stands still), rad.
    path : Path, optional
    reverse : bool
        Drive the path backwards-facing.

    Examples
    --------
    >>> z, zd = VirtualLeader((0.0, 0.0), 0.0).reference(np.array([0.0, 1.0]), (0.0, 0.5))
    >>> z.tolist(), zd.tolist()
    ([[0.0, 0.5], [0.0, 0.5]], [[0.0, 0.0], [0.0, 0.0]])
    """

    position: tuple[float, float] = (0.0, 0.0)
    heading: float = 0.0
    path: Path | None = None
    reverse: bool = False

    def state(self, t: float) -> tuple[float, float, float, float, float]:
        """``(x, y, θ, v, ω)`` at time ``t`` (m, m, rad, m/s, rad/s)."""
        if self.path is None:
            return (float(self.position[0]), float(self.position[1]), float(self.heading), 0.0, 0.0)
        x, y, dx, dy, ddx, ddy = self.path.at(t)
        th, v, om = feedforward(dx, dy, ddx, ddy, self.reverse)
        if dx == 0.0 and dy == 0.0:
            th = float(self.heading)
        return x, y, th, v, om

    def headings(self, times: Any) -> Array:
        """θ_l at ``times`` (s), rad."""
        return np.array([self.state(float(t))[2] for t in np.asarray(times, float)])

    def reference(self, times: Any, offset: Sequence[float]) -> tuple[Array, Array]:
        """A follower's reference ``z^r = p_l + R(θ_l) μ`` and its velocity at ``times``.

        Parameters
        ----------
        times : ndarray, shape (n,)
            s.
        offset : (float, float)
            μ = (r, l) in the leader's frame, m.

        Returns
        -------
        z, z_dot : ndarray, shape (n, 2)
            m and m/s.
        """
        times = np.asarray(times, float)
        ox, oy = float(offset[0]), float(offset[1])
        n = times.shape[0]
        z = np.empty((n, 2))
        zd = np.empty((n, 2))
        if self.path is None:
            p = follower_reference(*self.state(0.0), 0.0, 0.0, ox, oy, True)
            z[:] = p[:2]
            zd[:] = 0.0
            return z, zd
        for k in range(n):
            p = follower_reference(*self.state(float(times[k])), 0.0, 0.0, ox, oy, True)
            z[k] = p[:2]
            zd[k] = p[2:4]
        return z, zd


# -- messages ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class PredictedTrajectory(AssumedControl):
    """A follower's message: its predicted offset point over its plan.

    For this family ``controls`` holds *positions*, not inputs: row ``m`` is the predicted
    offset point ``ẑ(t0 + m dt)`` (m), ``m = 0 … L``, the last rows the ``w = 0`` tail. The
    rows are pairs of floats, so the message travels over the multi-process runtime as a
    plain :class:`~flotilla.control.base.AssumedControl`; :func:`predicted_positions` reads
    either.
    """


def predicted_positions(msg: AssumedControl | None, t: float, n: int) -> Array | None:
    """The sender's predicted offset points at ``t + δ, …, t + n δ``, shape (n, 2).

    The message is shifted by whole intervals; beyond its last row the last predicted
    position is held. ``None`` when no message was received.
    """
    if msg is None:
        return None
    P = np.asarray(msg.controls, float)
    shift = max(int(round((t - msg.t0) / msg.dt)), 0)
    idx = np.minimum(shift + np.arange(1, n + 1), P.shape[0] - 1)
    return P[idx]


# -- the controller ---------------------------------------------------------------------------
class FukushimaFollower(Controller):
    """One follower of Fukushima et al.'s distributed MPC (see the module docstring).

    Parameters
    ----------
    vehicle : str
    others : sequence of str
        The other followers (it reads their :class:`PredictedTrajectory` messages).
    settings : FukushimaSettings
    leader : VirtualLeader
    offset : (float, float)
        μ = (r, l) in the leader's frame, m.
    plan_length : int
        L ≥ N intervals of every plan (N + number of followers, so that a plan lasts
        until the follower's next turn under the sequential schedule).
    record : bool
        Keep every local problem's data in :attr:`recorded` (for the benchmark).

    Attributes
    ----------
    plans_at_start : bool
        True: the simulator's sequential schedule lets it plan at update 0 too (its
        initialization, ``w = 0``, and its first message).
    last : MIQPSolution or None
        The last solve.
    recorded : list of tuple
        ``(e0, z_ref, others)`` of every solve when ``record``.
    """

    plans_at_start = True

    def __init__(
        self,
        vehicle: str,
        others: Sequence[str],
        settings: FukushimaSettings,
        leader: VirtualLeader,
        offset: Sequence[float],
        plan_length: int,
        record: bool = False,
    ) -> None:
        self.vehicle = vehicle
        self.vehicles = (vehicle,)
        self.neighbors = tuple(others) if settings.collision else ()
        self.update_period = settings.update_period
        self.settings = settings
        self.leader = leader
        self.offset = (float(offset[0]), float(offset[1]))
        self.L = max(int(plan_length), settings.horizon)
        self.op = OffsetPoint(settings.d)
        self.a, self.b = error_model(settings.lam, settings.update_period)
        self.problem = LocalMIQP(settings, len(self.neighbors))
        self._R = np.asarray(settings.R, float)
        self._request = (MeasurementRequest("absolute", vehicle),)
        self.record = record
        self.recorded: list[tuple[Array, Array, list[Array | None]]] = []
        self.reset()

    def reset(self) -> None:
        """Forget the plan: the next update initializes again (``w = 0``)."""
        self._w: Array | None = None
        self._t0 = 0.0
        self._seq = 0
        self.last: MIQPSolution | None = None

    def measurements(self) -> tuple[MeasurementRequest, ...]:
        """Its own pose."""
        return self._request

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        """Initialize (first call) or solve the local MIQP, and send the new prediction."""
        t_start = time.perf_counter()
        s = self.settings
        N, L, dt = s.horizon, self.L, s.update_period
        pose = np.asarray(observation.absolute[self.vehicle], float)
        times = t + dt * np.arange(L + 1)
        zr, zr_dot = self.leader.reference(times, self.offset)
        e0 = self.op.point(pose) - zr[0]
        w = np.zeros((L, 2))
        status, fallback, iters, n_solves = SolveStatus.OPTIMAL, False, 0, 0
        if self._w is not None:
            others = [predicted_positions(inbox.messages.get(j), t, N) for j in self.neighbors]
            if self.record:
                self.recorded.append((e0.copy(), zr[1 : N + 1].copy(), others))
            sol = self.problem.solve(e0, zr[1 : N + 1], others)
            self.last = sol
            n_solves, iters, status = 1, sol.iterations, sol.status
            if sol.status.ok:
                w[:N] = sol.w
            else:  # the shifted plan with w = 0 appended (the candidate of Theorem 1)
                fallback = True
                shift = max(int(round((t - self._t0) / dt)), 0)
                tail = self._w[shift : shift + L]
                w[: tail.shape[0]] = tail
        e = np.empty((L + 1, 2))
        e[0] = e0
        for k in range(L):
            e[k + 1] = self.a * e[k] + self.b * w[k]
        zp = zr + e
        controls = self._controls(pose, zp, zr, zr_dot, e, w)
        self._w, self._t0 = w, t
        self._seq += 1
        msg = PredictedTrajectory(self.vehicle, t, dt, zp, self._seq)
        elapsed = time.perf_counter() - t_start
        wh = w[:N]
        cost = float(dt * np.einsum("ki,ij,kj->", wh, self._R, wh))
        return Plan(
            vehicles=self.vehicles,
            t=t,
            controls=controls[:, None, :],
            cost=cost,
            stage_cost=float(dt * w[0] @ self._R @ w[0]),
            status=status,
            solve_time=elapsed,
            iterations=int(iters),
            fallback=fallback,
            messages=(msg,),
            error_norm=float(np.abs(e[1 : N + 1]).max()),
            n_solves=n_solves,
        )

    def _controls(
        self, pose: Array, zp: Array, zr: Array, zr_dot: Array, e: Array, w: Array
    ) -> Array:
        """The ``(v, ω)`` held over each interval of the plan, shape (L, 2)."""
        op, dt, L = self.op, self.settings.update_period, self.L
        out = np.empty((L, 2))
        P = pose
        exact = self.settings.hold == "exact"
        for k in range(L):
            if exact:
                v, om = op.hold_inputs(P, zp[k + 1], dt)
            else:
                v, om = op.linearizing_inputs(P, zr[k], zr_dot[k], self.settings.lam, w[k])
            out[k] = (v, om)
            P = op.arc(P, v, om, dt)
        return out


# -- the simulator's error model ----------------------------------------------------------------
@dataclass(frozen=True)
class FukushimaFormation:
    """True errors of the followers' offset points, for the simulator's log.

    ``e[:2] = z_i − z_i^r`` (m); ``e[2]`` is the heading minus the leader's, wrapped.

    Parameters
    ----------
    vehicles : tuple of str
    leader : VirtualLeader
    offsets : mapping of str to (float, float)
    d : float
        m.
    """

    vehicles: tuple[str, ...]
    leader: VirtualLeader
    offsets: Mapping[str, tuple[float, float]]
    d: float

    def errors(self, t: float, x: Array, model: VehicleModel) -> Array:
        """Errors at time ``t`` for true states ``x`` (n_vehicles, 3); same shape."""
        st = self.leader.state(t)
        e = np.zeros_like(x)
        z = OffsetPoint(self.d).point(x)
        for k, v in enumerate(self.vehicles):
            ox, oy = self.offsets[v]
            p = follower_reference(*st, 0.0, 0.0, ox, oy, True)
            e[k, 0] = z[k, 0] - p[0]
            e[k, 1] = z[k, 1] - p[1]
            e[k, 2] = wrap_angle(x[k, 2] - st[2])
        return e


# -- Assumption 1 -------------------------------------------------------------------------------
#: The condition checked before a run (our reconstruction, PAPERS.md §4).
ASSUMPTION_1 = "η_T,i + η_T,j ≤ min_t ‖R(θ_l(t))(μ_i − μ_j)‖∞ − ψ for every pair of followers"


def rotated_inf_norm(v: Sequence[float], headings: Array) -> float:
    """``min_θ ‖R(θ) v‖∞`` over the given headings (rad), m."""
    th = np.asarray(headings, float).reshape(-1)
    c, s = np.cos(th), np.sin(th)
    vx, vy = float(v[0]), float(v[1])
    return float(np.min(np.maximum(np.abs(c * vx - s * vy), np.abs(s * vx + c * vy))))


def assumption1(
    offsets: Mapping[str, Sequence[float]],
    psi: float,
    eta_terminal: float,
    headings: Array,
) -> list[dict[str, Any]]:
    """Assumption 1 per pair of followers.

    Followers within ``η_T`` of their references (``‖e‖∞ ≤ η_T``) are then at least ψ
    apart in the ∞-norm (Lemma 1), which is what makes the ``w = 0`` tail of every plan
    collision-free and so the shifted plan a feasible candidate (Theorem 1). The
    references of i and j differ by ``R(θ_l)(μ_i − μ_j)``, whose ∞-norm depends on the
    leader's heading θ_l: the condition takes its smallest value over the run.

    Parameters
    ----------
    offsets : mapping of str to (float, float)
        μ of each follower, m.
    psi : float
        ψ, m.
    eta_terminal : float
        η_T of every follower, m.
    headings : ndarray
        The leader's headings over the run (its update times), rad.

    Returns
    -------
    list of dict
        Per pair: ``pair``, ``lhs`` (η_T,i + η_T,j), ``rhs`` (min ‖R Δμ‖∞ − ψ), ``holds``.

    Examples
    --------
    >>> r = assumption1({"1": (0.0, 0.5), "2": (0.0, -0.5)}, 0.45, 0.25, np.zeros(1))
    >>> r[0]["lhs"], round(r[0]["rhs"], 12), r[0]["holds"]
    (0.5, 0.55, True)
    """
    ids = list(offsets)
    out = []
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            mi, mj = offsets[ids[a]], offsets[ids[b]]
            dmu = (float(mi[0]) - float(mj[0]), float(mi[1]) - float(mj[1]))
            rhs = rotated_inf_norm(dmu, headings) - psi
            lhs = 2.0 * eta_terminal
            out.append(
                {"pair": [ids[a], ids[b]], "lhs": lhs, "rhs": rhs, "holds": lhs <= rhs + 1e-12}
            )
    return out


# -- metrics helpers on arrays ---------------------------------------------------------------
def pair_distances_inf(points: Array) -> tuple[Array, list[tuple[int, int]]]:
    """``‖z_i − z_j‖∞`` of every pair over time, shape (T, n_pairs), and the pairs."""
    V = points.shape[1]
    pairs = [(i, j) for i in range(V) for j in range(i + 1, V)]
    if not pairs:
        return np.zeros((points.shape[0], 0)), pairs
    D = np.stack([np.abs(points[:, i] - points[:, j]).max(axis=1) for i, j in pairs], axis=1)
    return D, pairs
