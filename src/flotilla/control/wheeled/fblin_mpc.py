"""Linear MPC of a feedback-linearized unicycle (Kamel & Zhang, ICIA 2015).

The loop of one robot at each update ``t_k``::

    reference (path, or leader pose + motion)  ->  z_r, ż_r, z̈_r      (exact derivatives)
    measured pose, compensator state ξ          ->  z_e = (z − z_r, ż − ż_r),  ż = ξ (cos θ, sin θ)
    condensed QP (built once)                   ->  u_e = argmin Σ z_eᵀ Q z_e + Σ u_eᵀ R u_e,
                                                    |u_e| ≤ u_max,  z_e⁺ = Ad z_e + Bd u_e
    feedforward                                 ->  u = u_e + z̈_r                  (commanded z̈)
    dynamic compensator (guarded)               ->  (a, ω) = M(θ, ξ)⁻¹ u
    hold over δ                                 ->  v = ξ + a δ / 2,  ξ ← ξ + a δ
    potential field (optional)                  ->  (v + Δv, ω + Δω), then the input limits

The error model is a double integrator per axis, discretized with forward Euler as
in the paper (``discretization = "euler"``) or exactly (``"zoh"``). The error
dynamics do not depend on the reference, so the QP's only parameter is ``z_e``:
per update one 4-vector, one matrix-vector product ``F z_e`` and a warm DAQP
solve. The stability variant adds the terminal weight ``P`` (the discrete Riccati
solution: the cost-to-go of the nominal controller ``u_e = K z_e``) and, with
``terminal = "set"``, the terminal set ``Z = {z : zᵀ P z ≤ ε}`` with the largest ε
for which the nominal controller respects the input bounds (a second-order cone,
solved by Clarabel). ``Z`` is invariant under ``K`` and ``P`` decreases along it by
exactly the stage cost, which are the theorem's three assumptions.

A follower's reference is ``p_f = p_l + R(θ_l) d`` from its leader's measured pose;
the leader's speed, acceleration and turn rate, which the derivatives need, come
from the leader's broadcast :class:`UnicycleBroadcast` (sent at the previous
update: the speed is the compensator state the leader will have now, exact; the
acceleration and turn rate are those it applied last, held).

Where the compensator is singular (``|ξ| < xi_min``) the controller uses the guard
of :class:`~flotilla.models.feedback_linearization.DynamicCompensator` and counts
the update in :attr:`FBLinMPCController.guard_count`.

Keep-out
--------
With ``keepout`` the QP gets linear rows on the predicted output positions
``p_k = r_k + Γ_k U + Φ_k z_e`` (``r_k`` the reference extrapolated with its velocity and
acceleration), soft (ℓ1 slacks) or hard, as :mod:`flotilla.control.keepout` builds them:
obstacle half-planes, and with ``others`` the other robots. The family sends no predicted
positions, so the robots keep out of each other with *buffered Voronoi cells* of the current
measured positions (Zhou et al. 2017): for each robot ``j`` within the sensing radius (nearest
``max_neighbors``), on every predicted step, ``nᵀ p_k ≥ nᵀ (p_i + p_j)/2 + D/2`` with
``n = (p_i − p_j)/‖p_i − p_j‖``; ``j`` writes the same plane with ``−n``.

The output linearized here is the body centre itself (the dynamic extension, no look-ahead
offset), so the body reaches ``r`` (``model.body_radius``) around the predicted point and
``D = r_i + r_j + margin``. Between two samples the robot holds ``(v, ω)``: it drives an arc
of speed ``|v| ≤ v_max`` and turn rate ``|ω| ≤ ω_max``, which bends at most
``v_max ω_max δ²/8`` (its sagitta) from the chord between the samples; with
``between_samples`` each robot's half of ``D`` grows by that bend (the face is the same on every
step and a half-plane is convex, so the chord itself stays in the cell). What the linear model
does not see is left to the next update: over one interval the held arc and the model's
parabola differ by ``δ³ (|a ω|/4 + |ξ| ω²/6)`` outside the guard band (a few 1e-5 m at δ = 0.05 s).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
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
from flotilla.control.keepout.geometry import (
    nearest_within,
    obstacle_rows,
    pair_factor,
    pair_keepout_rows,
)
from flotilla.control.keepout.rows import Rows, rows_on_inputs, solve_with_rows
from flotilla.control.keepout.settings import AvoidanceSettings
from flotilla.control.mpc.condensed_sampled import SampledCondensedProblem
from flotilla.control.mpc.terminal import discrete_terminal
from flotilla.control.wheeled.apf import APFSettings, PotentialFieldCorrection
from flotilla.errors import SolverError
from flotilla.formation.leader_frame import OffsetPhases, follower_reference
from flotilla.formation.paths import Path
from flotilla.models.base import Array
from flotilla.models.discretize import euler, zoh
from flotilla.models.feedback_linearization import DynamicCompensator
from flotilla.models.integrators import DoubleIntegrator
from flotilla.models.unicycle import Unicycle
from flotilla.solvers.base import QP, SOC, SolveStatus, make_solver


@dataclass(frozen=True)
class UnicycleBroadcast(AssumedControl):
    """A unicycle's message: its held input plus what a follower's reference needs.

    ``controls`` holds the ``(v, ω)`` applied from ``t0 − dt`` (one row), so the
    generic :class:`~flotilla.control.base.AssumedControl` readers still work.

    Parameters
    ----------
    speed : float
        Speed the sender will have at ``t0``, m/s (its compensator state, plus the
        potential-field correction it applied).
    acceleration : float
        ``ξ'`` it applied over the last interval, m/s² (held).
    turn_rate : float
        ω it applied over the last interval, rad/s (held).
    """

    speed: float = 0.0
    acceleration: float = 0.0
    turn_rate: float = 0.0


@dataclass(frozen=True)
class FBLinMPCSettings:
    """Settings of one feedback-linearized linear MPC.

    Parameters
    ----------
    update_period : float
        Ts, s.
    prediction_horizon : int
        p (steps).
    control_horizon : int, optional
        c ≤ p (steps); default p.
    Q : ndarray, shape (4, 4)
        Weight on ``z_e = (x_e, y_e, ẋ_e, ẏ_e)``.
    R : ndarray, shape (2, 2)
        Weight on the linearized input ``u_e`` (m/s²).
    u_max : float, optional
        Bound ``|u_e,i| ≤ u_max`` on each component, m/s².
    discretization : {"euler", "zoh"}
        Of the double-integrator error model.
    terminal : {"none", "weight", "set"}
        No terminal ingredient (the paper's cost), the Riccati terminal weight, or
        the weight and the terminal set (needs ``u_max`` and ``c = p``).
    xi_min : float
        Guard band of the compensator's singularity, m/s.
    drive : {"free", "locked"}
        ``"free"``: the speed ξ may change sign (the linearization backs up when its
        reference is behind it); ``"locked"``: ξ keeps the reference's driving direction
        (forward, or reverse for a reversed path; followers forward), so a robot turns
        round through the guard instead of backing up.
    solver : str
        ``"auto"`` (DAQP; Clarabel with a terminal set), ``"daqp"``, ``"osqp"``, ``"clarabel"``.
    interior_shortcut : bool
        Without a terminal set, first form the unconstrained minimizer ``U = −H⁻¹ F z_e``
        (one precomputed matrix-vector product); when it satisfies the bounds it is the
        solution of the QP (the KKT conditions hold with zero multipliers) and the backend
        is skipped. Otherwise, and always when False, the backend solves.
    apf : APFSettings, optional
        Potential-field obstacle avoidance.
    """

    update_period: float
    prediction_horizon: int = 5
    control_horizon: int | None = None
    Q: Array = field(default_factory=lambda: np.diag([10.0, 10.0, 1.0, 1.0]))
    R: Array = field(default_factory=lambda: 0.1 * np.eye(2))
    u_max: float | None = None
    discretization: Literal["euler", "zoh"] = "euler"
    terminal: Literal["none", "weight", "set"] = "none"
    xi_min: float = 0.05
    drive: Literal["free", "locked"] = "free"
    solver: str = "auto"
    interior_shortcut: bool = True
    apf: APFSettings | None = None

    @property
    def c(self) -> int:
        """The control horizon (steps)."""
        return self.prediction_horizon if self.control_horizon is None else self.control_horizon


def error_model(dt: float, discretization: str) -> tuple[Array, Array]:
    """``(Ad, Bd)`` of the planar double integrator ``z̈_e = u_e`` (state ``x, y, ẋ, ẏ``)."""
    di = DoubleIntegrator(2)
    if discretization == "euler":
        return euler(di.A, di.B, dt)
    if discretization == "zoh":
        return zoh(di.A, di.B, dt)
    raise ValueError(f"unknown discretization {discretization!r}")


class FBLinMPCController(Controller):
    """One unicycle's feedback linearization + linear MPC (module docstring).

    Parameters
    ----------
    vehicle : str
    model : Unicycle
        Its kinematics and input limits.
    settings : FBLinMPCSettings
    path : Path, optional
        A leader's reference (give ``path`` or ``leader``).
    reverse : bool
        A leader drives its path in reverse.
    leader : str, optional
        The vehicle a follower follows.
    offsets : OffsetPhases, optional
        A follower's desired offset ``d`` in time.
    leader_frame : bool
        ``d`` in the leader's frame (Kamel & Zhang) or the world's.
    obstacles : sequence of flotilla.world obstacles
        For the potential field (used when ``settings.apf`` is set) and the keep-out rows.
    keepout : (float, AvoidanceSettings), optional
        The robot's radius (m) and its keep-out settings: linear rows on the predicted
        positions (module docstring, "Keep-out").
    others : mapping of str to float, optional
        The other robots to keep out of and their radii (m), with ``keepout`` and
        ``keepout[1].vehicles``; their positions are measured at every update.
    """

    def __init__(
        self,
        vehicle: str,
        model: Unicycle,
        settings: FBLinMPCSettings,
        path: Path | None = None,
        reverse: bool = False,
        leader: str | None = None,
        offsets: OffsetPhases | None = None,
        leader_frame: bool = True,
        obstacles: Sequence[Any] = (),
        keepout: tuple[float, AvoidanceSettings] | None = None,
        others: Mapping[str, float] | None = None,
    ) -> None:
        if (path is None) == (leader is None):
            raise ValueError("give a leader a path, or a follower a leader (not both)")
        if leader is not None and offsets is None:
            raise ValueError("a follower needs its offsets")
        s = settings
        p, c = s.prediction_horizon, s.c
        if not 1 <= c <= p:
            raise ValueError(
                f"need 1 <= control_horizon <= prediction_horizon, got c = {c}, p = {p}"
            )
        if s.terminal != "none" and c != p:
            raise ValueError("the terminal ingredients need control_horizon = prediction_horizon")
        if s.terminal == "set" and s.u_max is None:
            raise ValueError("the terminal set needs a bound u_max")
        self.vehicle = vehicle
        self.vehicles = (vehicle,)
        self.model = model
        self.s = s
        self.update_period = s.update_period
        self.path = path
        self.reverse = bool(reverse)
        self.leader = leader
        self.offsets = offsets
        self.leader_frame = bool(leader_frame)
        self.neighbors = () if leader is None else (leader,)
        self.compensator = DynamicCompensator(s.xi_min, model.v_max)
        self._direction = -1.0 if self.reverse else 1.0
        self._lock = self._direction if s.drive == "locked" else 0.0
        Ad, Bd = error_model(s.update_period, s.discretization)
        self.Ad, self.Bd = Ad, Bd
        Q, R = np.asarray(s.Q, float), np.asarray(s.R, float)
        self.terminal = discrete_terminal(Ad, Bd, Q, R, s.u_max)
        P = self.terminal.P if s.terminal != "none" else None
        self.problem = pr = SampledCondensedProblem(Ad, Bd, Q, R, p, c, P)
        solver = s.solver
        if solver == "auto":
            solver = "clarabel" if s.terminal == "set" else "daqp"
        self.solver_name = solver
        umax = math.inf if s.u_max is None else float(s.u_max)
        self._lb = np.full(pr.nu, -umax)
        self._ub = np.full(pr.nu, umax)
        soc: tuple[SOC, ...] = ()
        self._soc_G: Array | None = None
        if s.terminal == "set":
            L = np.linalg.cholesky(self.terminal.P)
            Phi_p, Gam_p = pr.terminal_map()
            self._soc_G = np.ascontiguousarray(L.T @ Phi_p)
            soc = (SOC(L.T @ Gam_p, np.zeros(4), math.sqrt(self.terminal.epsilon)),)
        self._solver = make_solver(solver)
        if soc and not self._solver.supports_soc:
            raise SolverError(f"solver {solver!r} cannot impose the terminal set (needs cones)")
        self._solver.setup(QP(pr.H, np.zeros(pr.nu), self._lb.copy(), self._ub.copy(), soc=soc))
        self._F = np.ascontiguousarray(pr.F)
        self._umax = umax
        self._G: Array | None = None
        if s.interior_shortcut and s.terminal != "set":
            self._G = np.ascontiguousarray(-np.linalg.solve(pr.H, pr.F))
        self._z = np.zeros(4)
        self._apf = (
            PotentialFieldCorrection(obstacles, s.apf, s.update_period)
            if s.apf is not None
            else None
        )
        # diagnostics on y = (U, z_0): J* = yᵀ Jy y, first-interval cost yᵀ H0 y with
        # z_1ᵀ W z_1 + u_0ᵀ R u_0, predicted positions Py y
        nu = pr.nu
        ny = nu + 4
        self._y = np.zeros(ny)
        Jy = np.zeros((ny, ny))
        Jy[:nu, :nu] = 0.5 * pr.H
        Jy[:nu, nu:] = 0.5 * pr.F
        Jy[nu:, :nu] = 0.5 * pr.F.T
        Jy[nu:, nu:] = pr.K
        self._Jy = Jy
        W = P if (P is not None and p == 1) else Q
        S = np.zeros((4, ny))
        S[:, :2] = Bd
        S[:, nu:] = Ad
        H0 = S.T @ W @ S
        H0[:2, :2] += R
        self._H0 = H0
        rows = np.concatenate([np.arange(j * 4, j * 4 + 2) for j in range(p)])
        self._Py = np.hstack([pr.Gamma[rows], pr.Phi[rows]])
        # obstacle keep-out rows on the predicted positions (flotilla.control.keepout):
        # p_k = r_k + Γ_k U + Φ_k z_e, the reference extrapolated with its velocity and acceleration
        self._keepout = keepout
        self._obstacles = tuple(obstacles) if keepout is None or keepout[1].obstacles else ()
        use_others = keepout is not None and keepout[1].vehicles and others
        self._others = {v: float(r) for v, r in (others or {}).items() if v != vehicle} if use_others else {}
        self._other_ids = tuple(self._others)
        self._other_radii = np.array([self._others[v] for v in self._other_ids])
        self._cells = AvoidanceSettings(planes="voronoi", between_samples=False)
        self._bend = 0.0
        if keepout is not None and self._others:
            ks = keepout[1]
            self._cells = replace(ks, planes="voronoi", between_samples=False)
            # each robot's share of the bend of its arc between samples (module docstring)
            bend = 0.0
            if ks.between_samples and math.isfinite(model.v_max) and math.isfinite(model.omega_max):
                bend = model.v_max * model.omega_max * s.update_period**2 / 8.0
            self._bend = bend
        self.neighbors_kept: tuple[str, ...] = ()
        self._Pu = np.ascontiguousarray(pr.Gamma[rows].reshape(p, 2, -1))
        self._Pz = np.ascontiguousarray(pr.Phi[rows].reshape(p, 2, 4))
        self.keepout_rows = 0
        self.reset()

    # -- contract --------------------------------------------------------------------------
    def measurements(self) -> tuple[MeasurementRequest, ...]:
        own: tuple[MeasurementRequest, ...] = (MeasurementRequest("absolute", self.vehicle),)
        if self.leader is not None:
            own += (MeasurementRequest("absolute", self.leader),)
        # the robots to keep out of (their current positions: the Voronoi cells)
        return own + tuple(
            MeasurementRequest("absolute", v) for v in self._other_ids if v != self.leader
        )

    def reset(self) -> None:
        self._xi: float | None = None
        self._k = 0
        self._U_prev: Array | None = None
        self._prev_ok = False
        self.guard_count = 0
        self._pred_prev: Array | None = None
        if self._apf is not None:
            self._apf.reset()

    @property
    def xi(self) -> float | None:
        """The compensator state (speed, m/s); None before the first update."""
        return self._xi

    def reference(self, t: float, observation: Observation, inbox: Inbox) -> tuple[float, ...]:
        """``(x_r, y_r, ẋ_r, ẏ_r, ẍ_r, ÿ_r)`` of this update (see the module docstring)."""
        if self.path is not None:
            return self.path.at(t)
        assert self.leader is not None and self.offsets is not None
        lx, ly, lth = observation.absolute[self.leader].tolist()
        msg = inbox.messages.get(self.leader)
        if isinstance(msg, UnicycleBroadcast):
            late = t - msg.t0
            vl = msg.speed + msg.acceleration * late if late > 0 else msg.speed
            al, wl = msg.acceleration, msg.turn_rate
        elif msg is not None:  # a plain AssumedControl (e.g. over a wire): its held (v, ω)
            vl, wl = (float(u) for u in msg.controls[0])
            al = 0.0
        else:  # not heard from yet: assumed at rest
            vl = al = wl = 0.0
        ox, oy = self.offsets.at(t)
        return follower_reference(lx, ly, lth, vl, wl, al, 0.0, ox, oy, self.leader_frame)

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        t_start = time.perf_counter()
        dt = self.update_period
        x, y, th = observation.absolute[self.vehicle].tolist()
        rx, ry, rvx, rvy, rax, ray = self.reference(t, observation, inbox)
        c, s = math.cos(th), math.sin(th)
        xi = self._xi
        if xi is None:  # the compensator starts at the reference speed along the heading
            xi = rvx * c + rvy * s
            if self._lock * xi < 0:
                xi = 0.0
        z = self._z
        z[0] = x - rx
        z[1] = y - ry
        z[2] = xi * c - rvx
        z[3] = xi * s - rvy
        if self._keepout is not None and (self._obstacles or self._others):
            U, status, iterations = self._solve_keepout(z, x, y, rx, ry, rvx, rvy, rax, ray, observation)
        else:
            U, status, iterations = self.solve_error(z)
        fallback = not status.ok
        if fallback:
            U = self._fallback(z)
        ux = float(U[0]) + rax
        uy = float(U[1]) + ray
        a, w, guarded = self.compensator.inputs(th, xi, ux, uy, self._direction)
        if guarded:
            self.guard_count += 1
        v, xi_next = self.compensator.hold(xi, a, dt, self._lock)
        dv = 0.0
        if self._apf is not None:
            dv, dw = self._apf.step(x, y, th, -1.0 if xi < 0 else 1.0)
            v += dv
            w += dw
        v, w = self.model.saturate(v, w)
        self._xi = xi_next
        self._U_prev = U
        self._prev_ok = not fallback
        self._k += 1
        controls = np.array([[[v, w]]])
        msg = UnicycleBroadcast(self.vehicle, t + dt, dt, controls[0], self._k, xi_next + dv, a, w)
        elapsed = time.perf_counter() - t_start
        # diagnostics for the metrics (not part of computing the control)
        yv = self._y
        nu = U.shape[0]
        yv[:nu] = U
        yv[nu:] = z
        cost = float(yv @ (self._Jy @ yv))
        stage = float(yv @ (self._H0 @ yv))
        pos = (self._Py @ yv).tolist()
        e2 = z[0] * z[0] + z[1] * z[1]
        for j in range(0, len(pos), 2):
            e2 = max(e2, pos[j] * pos[j] + pos[j + 1] * pos[j + 1])
        enorm = math.sqrt(e2)
        return Plan(
            self.vehicles,
            t,
            controls,
            cost,
            stage,
            status,
            elapsed,
            iterations,
            fallback,
            (msg,),
            enorm,
        )

    def solve_error(self, z: Array) -> tuple[Array, SolveStatus, int]:
        """The linear MPC alone: optimal ``U = (u_e,0 … u_e,c−1)`` for the error state ``z_e``.

        Parameters
        ----------
        z : ndarray, shape (4,)
            ``(x_e, y_e, ẋ_e, ẏ_e)``.

        Returns
        -------
        U : ndarray, shape (2 c,)
            Meaningful only when the status is ok.
        status : SolveStatus
        iterations : int
            Of the backend (0 for the interior shortcut).
        """
        if self._G is not None:
            Ug = self._G @ z
            Ul = Ug.tolist()
            if max(Ul) <= self._umax and min(Ul) >= -self._umax:
                return Ug, SolveStatus.OPTIMAL, 0
        soc_g = None if self._soc_G is None else (self._soc_G @ z,)
        self._solver.update(f=self._F @ z, soc_g=soc_g)
        sol = self._solver.solve()
        return sol.x, sol.status, sol.iterations

    def _solve_keepout(
        self, z: Array, x: float, y: float, rx: float, ry: float,
        rvx: float, rvy: float, rax: float, ray: float, observation: Observation | None = None,
    ) -> tuple[Array, SolveStatus, int]:
        """The linear MPC with keep-out half-planes on the predicted positions (soft or hard)."""
        assert self._keepout is not None
        radius, ks = self._keepout
        p, dt = self.s.prediction_horizon, self.update_period
        tk = dt * np.arange(1, p + 1)
        ref = np.column_stack([rx + rvx * tk + 0.5 * rax * tk**2, ry + rvy * tk + 0.5 * ray * tk**2])
        c = ref + self._Pz @ z
        prev = self._pred_prev
        own_prev = c if prev is None else np.vstack([prev[1:], prev[-1:]])
        now = np.array([x, y])
        normals, bs, steps, groups = [], [], [], []
        nv = 0
        if self._others and observation is not None:
            n, b, g = self._cell_rows(now, own_prev, observation, radius)
            normals.append(n)
            bs.append(b)
            steps.append(np.tile(np.arange(p), g))
            groups.append(np.repeat(np.arange(g), p))
            nv = int(b.shape[0])
        n, b, k = obstacle_rows(now, own_prev, self._obstacles, radius, ks, dt)
        if k.size:
            g0 = int(groups[0][-1]) + 1 if groups and groups[0].size else 0
            normals.append(n)
            bs.append(b)
            steps.append(k)
            groups.append(g0 + np.arange(k.size) // p)
        R = int(sum(x_.shape[0] for x_ in bs))
        self.keepout_rows = R
        if not R:
            U, status, it = self.solve_error(z)
        else:
            A, lower = rows_on_inputs(np.vstack(normals), np.concatenate(bs), np.concatenate(steps), self._Pu, c)
            sol = solve_with_rows(
                self.problem.H, self._F @ z, self._lb, self._ub,
                Rows(A, lower, nv, (), np.concatenate(groups)), ks,
            )
            U, status, it = sol.x, sol.status, sol.iterations
        if status.ok:
            self._pred_prev = np.einsum("kdu,u->kd", self._Pu, U) + c
        return U, status, it

    def _cell_rows(
        self, now: Array, own_prev: Array, observation: Observation, radius: float
    ) -> tuple[Array, Array, int]:
        """The buffered Voronoi cell's faces against the measured robots, on every predicted step.

        Returns the normals (R, 2), ``b`` (R,) of ``nᵀ p_k ≥ b`` (neighbour by neighbour, step
        by step) and the number of neighbours.
        """
        ks = self._cells
        p = own_prev.shape[0]
        pts = np.array([np.asarray(observation.absolute[v], float)[:2] for v in self._other_ids])
        sel = nearest_within(now, pts, ks.sensing_radius, ks.max_neighbors)
        self.neighbors_kept = tuple(self._other_ids[i] for i in sel)
        M = int(sel.size)
        if not M:
            return np.zeros((0, 2)), np.zeros(0), 0
        names = [self._other_ids[i] for i in sel]
        order = np.array([1.0 if self.vehicle > v else -1.0 for v in names])
        ang = ks.rotation * np.array([pair_factor(self.vehicle, v) for v in names])
        dist = radius + self._other_radii[sel] + ks.margin + 2.0 * self._bend
        others = np.broadcast_to(pts[sel][:, None, :], (M, p, 2))
        n, b = pair_keepout_rows(
            np.broadcast_to(now, (M, 2)), np.broadcast_to(own_prev, (M, p, 2)),
            pts[sel], others, dist, ks, self.update_period, order, ang,
        )
        return n.reshape(-1, 2), b.reshape(-1), M

    def _fallback(self, z: Array) -> Array:
        """The previous plan shifted by one interval when that plan was solved; otherwise
        (the first update, or a second failure in a row) the nominal controller ``K z_e``,
        clipped to the bounds."""
        m, nu = 2, self.problem.nu
        if self._U_prev is not None and self._prev_ok and nu > m:
            U = np.empty(nu)
            U[:-m] = self._U_prev[m:]
            U[-m:] = self._U_prev[-m:]
            return U
        u = np.clip(self.terminal.K @ z, self._lb[:2], self._ub[:2])
        return np.tile(u, nu // m)

    def __repr__(self) -> str:
        role = "leader" if self.leader is None else f"follower of {self.leader!r}"
        return f"FBLinMPCController({self.vehicle!r}, {role}, solver={self.solver_name!r})"


__all__ = [
    "FBLinMPCController",
    "FBLinMPCSettings",
    "SolveStatus",
    "UnicycleBroadcast",
    "error_model",
]
