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

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from flotilla.control.base import (
    AssumedControl,
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
)
from flotilla.control.fukushima.miqp import LocalMIQP, MIQPSolution
from flotilla.control.fukushima.settings import FukushimaSettings
from flotilla.formation.leader_frame import follower_reference
from flotilla.formation.paths import Path, feedforward
from flotilla.models.base import Array, VehicleModel
from flotilla.models.offset_point import OffsetPoint, error_model
from flotilla.models.unicycle import wrap_angle
from flotilla.solvers.base import SolveStatus

#: Tolerance on the collision constraint when counting violations, m.
COLLISION_TOL = 1e-6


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
