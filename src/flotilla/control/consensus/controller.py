"""Consensus formation with target capturing and obstacle avoidance (El Kamel, Beji & Abichou 2009).

Single integrators ``q̇_i = u_i`` in the plane; a directed graph over the agents plus a
target node with a spanning tree rooted at the target (:mod:`flotilla.formation.digraph`);
a desired configuration ``k_i`` around the target ``c(t)``. With the error
``e_i = q_i − c(t) − k_i`` each agent applies (PAPERS.md §6, the convergent reading)::

    u_i = sat( ċ  −  Σ_j a_ij (e_i − e_j)  −  b_i e_i  +  h_i(q_i) J e_i )
              feed-     attractive Laplacian law           regulation term
              forward

where ``b_i = a_i,target``, ``J`` is the +90° rotation and
``h_i = g Σ_o s_io w(d_io)``: for every circular obstacle ``o`` (centre ``O``, radius
``r``), ``d_io = ‖q_i − O_q‖ = |‖q_i − O‖ − r|`` is the distance to the circle,
``w(d) = 1/d`` (the paper's magnitude) or, with an influence radius ``ρ``,
``w(d) = max(1/d − 1/ρ, 0)`` (continuous, zero beyond ``ρ``), and
``s_io = sign((O − c(0)) × (q_i(0) − c(0)))`` (+1 on the line) is the side of the
target–obstacle line ``D`` on which agent ``i`` started. That is the paper's eq. (7),
``h_i = sign([y_i0 − D(x_i0)][O_x − c_x]) / ‖q_i − O_qi‖`` (the two products are
equal), with the paper's ``⊥`` read as the *clockwise* rotation: ``−h_i e_i^⊥ = h_i J e_i``.
With that reading the term turns an agent that heads for the obstacle away from ``D``,
to its own side; with ``⊥`` counter-clockwise (the printed sign) it would turn it
towards ``D``, across it behind the obstacle, to pass on the other side (tested).

Why it converges (Theorem 3.1): ``J e_i ⊥ e_i ∝ ∂V/∂q_i`` for
``V = ½ Σ p_i ‖e_i‖²`` with diagonal weights (:func:`~flotilla.formation.digraph.lyapunov_weights`),
so the regulation term leaves ``V̇ = −eᵀ(P L̃ ⊗ I)e`` unchanged: ``V`` decays at least
like ``exp(−μ t)`` (:func:`~flotilla.formation.digraph.decay_rate`) whatever ``h``
does. What it does *not* guarantee is that an agent never touches an obstacle: the
term rotates ``e_i`` about the agent's own goal ``c + k_i``, and it repels from the
circle only when that rotation points away from it; an agent whose fixed side sign
disagrees with the geometry at the moment it arrives is swept into the circle (the
tests show one). ``side_line = "goal"`` (ours, not the paper's) takes the sign from the
line through the agent's goal instead; in our sweeps that removes the touches of agents
whose goal lies across ``D`` but not those of agents pulled across ``D`` by neighbours. Several obstacles: every obstacle counts (a sum, each with its own
fixed side, no switching), optionally only those within ``ρ``. Saturation scales the
whole velocity (its direction is kept, the regulation part stays orthogonal to
``∂V/∂q_i``), but different agents are scaled differently, so ``V̇ ≤ 0`` is no longer
guaranteed. A moving target (constant velocity, not in the paper) is handled by the
feed-forward ``ċ``, which leaves the error dynamics exactly as for a fixed target.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from flotilla.control.base import Controller, Inbox, MeasurementRequest, Observation, Plan
from flotilla.formation.digraph import TARGET, TargetDigraph
from flotilla.models.base import Array, VehicleModel
from flotilla.solvers.base import SolveStatus

#: Smallest distance to a circle used in ``1 / d`` (m), so the law stays finite on the circle.
MIN_DISTANCE = 1e-9


# -- the target ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class TargetMotion:
    """The target's position ``c(t) = c₀ + v t``, known to every agent.

    Parameters
    ----------
    position : ndarray, shape (2,)
        ``c₀``, m.
    velocity : ndarray, shape (2,)
        ``v``, m/s (zero: the paper's fixed target).
    """

    position: Array
    velocity: Array = field(default_factory=lambda: np.zeros(2))

    def at(self, t: float | Array) -> Array:
        """Position at time(s) ``t`` (s): shape (2,) or (len(t), 2)."""
        tt = np.asarray(t, float)
        return np.asarray(self.position, float) + tt[..., None] * np.asarray(self.velocity, float)


# -- the pieces of the law, vectorised over leading axes ------------------------------------------
def start_sides(q0: Array, reference: Array, centers: Array) -> Array:
    """Side of each reference–obstacle line on which each agent starts.

    ``s_io = sign((O_o − c) × (q_i0 − c))``: +1 left of the directed line from the
    reference point ``c`` through obstacle ``o``, −1 right of it; an agent exactly on the
    line gets +1. With ``c`` the target's position at t = 0 this is the paper's
    ``sign([y_i0 − D(x_i0)][O_x − c_x])`` (where that is defined); with ``c`` each agent's
    own goal ``c + k_i`` it is the ``side_line = "goal"`` variant.

    Parameters
    ----------
    q0 : ndarray, shape (..., n, 2)
        Initial positions, m.
    reference : ndarray, shape (2,) or (n, 2)
        The target at t = 0, or one point per agent, m.
    centers : ndarray, shape (n_obstacles, 2)

    Returns
    -------
    ndarray, shape (..., n, n_obstacles)
        Entries ±1.

    Examples
    --------
    >>> start_sides(np.array([[-10.0, 1.0], [-10.0, -1.0]]), np.zeros(2), np.array([[-5.0, 0.0]]))
    array([[-1.],
           [ 1.]])
    """
    q0 = np.asarray(q0, float)
    ref = np.asarray(reference, float)
    ref = ref[None] if ref.ndim == 1 else ref
    a = np.asarray(centers, float).reshape(-1, 2)[None, :, :] - ref[:, None, :]
    b = q0[..., :, None, :] - ref[:, None, :]
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return np.where(cross < 0, -1.0, 1.0)


def obstacle_weight(d: Array, influence: float | None) -> Array:
    """``w(d)``: ``1/d`` (the paper), or ``max(1/d − 1/ρ, 0)`` with influence radius ``ρ`` (1/m)."""
    d = np.maximum(np.asarray(d, float), MIN_DISTANCE)
    w = 1.0 / d
    if influence is not None:
        w = np.maximum(w - 1.0 / influence, 0.0)
    return w


def rotate(e: Array) -> Array:
    """``J e``: every 2-vector of ``e`` (..., 2) turned by +90°."""
    return np.stack([-e[..., 1], e[..., 0]], axis=-1)


def regulation(
    q: Array,
    e: Array,
    centers: Array,
    radii: Array,
    sides: Array,
    gain: float,
    influence: float | None,
) -> Array:
    """The regulation term ``h_i(q_i) J e_i`` of every agent, m/s.

    Parameters
    ----------
    q, e : ndarray, shape (..., 2)
        Positions and errors ``q − c − k``, m.
    centers : ndarray, shape (n_obstacles, 2)
    radii : ndarray, shape (n_obstacles,)
    sides : ndarray, shape (..., n_obstacles)
        From :func:`start_sides`.
    gain : float
        ``g``, m/s.
    influence : float or None
        ``ρ``, m.

    Returns
    -------
    ndarray, shape (..., 2)
        Orthogonal to ``e`` (exactly, up to rounding).
    """
    centers = np.asarray(centers, float).reshape(-1, 2)
    if centers.shape[0] == 0 or gain == 0.0:
        return np.zeros_like(e)
    diff = q[..., None, :] - centers
    dist = np.abs(np.sqrt((diff * diff).sum(axis=-1)) - radii)
    h = gain * (sides * obstacle_weight(dist, influence)).sum(axis=-1)
    return h[..., None] * rotate(e)


def saturate(u: Array, speed_max: float | None) -> Array:
    """Scale each velocity (..., 2) down to ``‖u‖ ≤ speed_max`` (direction kept)."""
    if speed_max is None:
        return u
    speed = np.sqrt((u * u).sum(axis=-1, keepdims=True))
    return u * np.minimum(1.0, speed_max / np.maximum(speed, 1e-300))


# -- settings and the whole fleet's law (for analysis, tests and sweeps) ------------------------------
@dataclass(frozen=True)
class ConsensusSettings:
    """Tuning of the consensus family (``[controller.consensus]``).

    Parameters
    ----------
    gain : float
        ``g`` in ``h_i = g Σ_o s_io w(d_io)``, m/s (the paper: 1).
    influence : float or None
        ``ρ``: obstacles farther than this (m) are ignored; ``None``: every obstacle counts at ``1/d``.
    speed_max : float or None
        Speed bound ``‖u_i‖ ≤ speed_max``, m/s (the velocity is scaled, its direction kept).
    side_line : {"target", "goal"}
        Line that fixes each agent's side sign ``s_io`` at t = 0: through the target and the
        obstacle centre (the paper's ``D``), or through the agent's own goal ``c + k_i`` and
        the obstacle centre (ours: the term rotates ``e_i`` about the goal, so this is the
        sign that turns an agent heading straight for the obstacle away from it).
    """

    gain: float = 1.0
    influence: float | None = None
    speed_max: float | None = None
    side_line: str = "target"


@dataclass(frozen=True)
class ConsensusLaw:
    """The closed-loop law of the whole fleet, vectorised over layouts.

    The distributed :class:`ConsensusController` computes the same velocity per agent
    from measurements; this object computes all agents at once (for the linear-case
    comparison, the orthogonality property and random-layout sweeps).

    Parameters
    ----------
    graph : TargetDigraph
    offsets : ndarray, shape (n, 2)
        ``k_i``, m.
    target : TargetMotion
    centers : ndarray, shape (n_obstacles, 2)
    radii : ndarray, shape (n_obstacles,)
    settings : ConsensusSettings
    """

    graph: TargetDigraph
    offsets: Array
    target: TargetMotion
    centers: Array
    radii: Array
    settings: ConsensusSettings = field(default_factory=ConsensusSettings)

    @property
    def M(self) -> Array:
        """The grounded Laplacian ``L̃`` (n, n)."""
        return self.graph.grounded_laplacian()

    def errors(self, t: float, q: Array) -> Array:
        """``e = q − c(t) − k`` for positions ``q`` (..., n, 2)."""
        return np.asarray(q, float) - self.target.at(t) - self.offsets

    def attractive(self, t: float, q: Array) -> Array:
        """``u_a = −(L̃ ⊗ I) e``, shape (..., n, 2) (without the feed-forward)."""
        return -np.einsum("ij,...jd->...id", self.M, self.errors(t, q))

    def regulation(self, t: float, q: Array, sides: Array) -> Array:
        """The regulation terms, shape (..., n, 2); ``sides`` (..., n, n_obstacles)."""
        s = self.settings
        return regulation(
            q, self.errors(t, q), self.centers, self.radii, sides, s.gain, s.influence
        )

    def velocity(self, t: float, q: Array, sides: Array) -> Array:
        """Every agent's input ``u`` (..., n, 2), m/s."""
        u = self.target.velocity + self.attractive(t, q) + self.regulation(t, q, sides)
        return saturate(u, self.settings.speed_max)

    def sides(self, q0: Array) -> Array:
        """:func:`start_sides` of initial positions ``q0`` (..., n, 2), per ``settings.side_line``."""
        c0 = self.target.at(0.0)
        ref = c0 + self.offsets if self.settings.side_line == "goal" else c0
        return start_sides(q0, ref, self.centers)

    def rollout(self, q0: Array, duration: float, dt: float) -> Array:
        """Sample-and-hold closed loop from ``q0`` (..., n, 2): ``q ← q + dt u(t, q)``.

        The same discrete closed loop the :class:`~flotilla.sim.simulator.Simulator` runs
        (input held over ``dt``, the single integrator integrated exactly).

        Returns
        -------
        ndarray, shape (K + 1, ..., n, 2)
            Positions at ``t = 0, dt, …, K dt`` with ``K = round(duration / dt)``.
        """
        K = int(round(duration / dt))
        q = np.array(q0, float)
        sides = self.sides(q)
        out = np.empty((K + 1, *q.shape))
        out[0] = q
        for k in range(K):
            q = q + dt * self.velocity(k * dt, q, sides)
            out[k + 1] = q
        return out


# -- the distributed controller and the error model ------------------------------------------------
class ConsensusController(Controller):
    """One agent's consensus law: a static feedback of measured positions.

    Measures its own absolute position and those of the agents it listens to
    (``a_ij = 1``); knows the target's motion, the obstacles, its own and its
    neighbours' desired offsets and its own starting sides. It reads no messages.

    Parameters
    ----------
    vehicle : str
    sensed : tuple of str
        Agents ``j`` with ``a_ij = 1``.
    listens_to_target : bool
        ``b_i = a_i,target``.
    offsets : mapping of str to ndarray, shape (2,)
        ``k`` of this agent and of every agent in ``sensed``, m.
    target : TargetMotion
    centers : ndarray, shape (n_obstacles, 2)
    radii : ndarray, shape (n_obstacles,)
    sides : ndarray, shape (n_obstacles,)
        This agent's :func:`start_sides`.
    settings : ConsensusSettings
    update_period : float
        s (the law is sampled and held; use a small period, e.g. 0.01 s).
    weight : float
        ``p_i`` of this agent in ``V``; the plan's cost is its share ``½ p_i ‖e_i‖²``.
    """

    def __init__(
        self,
        vehicle: str,
        sensed: tuple[str, ...],
        listens_to_target: bool,
        offsets: Mapping[str, Array],
        target: TargetMotion,
        centers: Array,
        radii: Array,
        sides: Array,
        settings: ConsensusSettings,
        update_period: float,
        weight: float = 1.0,
    ) -> None:
        self.vehicles = (vehicle,)
        self.neighbors = ()
        self.update_period = update_period
        self.vehicle = vehicle
        self.sensed = tuple(sensed)
        self.b = 1.0 if listens_to_target else 0.0
        self.offsets = {v: np.asarray(offsets[v], float) for v in (vehicle, *self.sensed)}
        self.target = target
        self.centers = np.asarray(centers, float).reshape(-1, 2)
        self.radii = np.asarray(radii, float)
        self.sides = np.asarray(sides, float)
        self.settings = settings
        self.weight = weight
        self._requests = tuple(MeasurementRequest("absolute", v) for v in (vehicle, *self.sensed))

    def measurements(self) -> tuple[MeasurementRequest, ...]:
        """Absolute positions of this agent and of the agents it listens to."""
        return self._requests

    def velocity(self, t: float, positions: Mapping[str, Array]) -> Array:
        """This agent's input (2,) from positions of itself and its neighbours (m/s)."""
        c = self.target.at(t)
        q = np.asarray(positions[self.vehicle], float)[:2]
        e = q - c - self.offsets[self.vehicle]
        ua = -self.b * e
        for j in self.sensed:
            ej = np.asarray(positions[j], float)[:2] - c - self.offsets[j]
            ua = ua - (e - ej)
        s = self.settings
        ur = regulation(q, e, self.centers, self.radii, self.sides, s.gain, s.influence)
        return saturate(self.target.velocity + ua + ur, s.speed_max)

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        """Evaluate the law at ``t``; the plan holds one interval."""
        start = time.perf_counter()
        u = self.velocity(t, observation.absolute)
        e = observation.absolute[self.vehicle][:2] - self.target.at(t) - self.offsets[self.vehicle]
        return Plan(
            vehicles=self.vehicles,
            t=t,
            controls=u.reshape(1, 1, 2),
            cost=float(0.5 * self.weight * e @ e),
            stage_cost=0.0,
            status=SolveStatus.OPTIMAL,
            solve_time=time.perf_counter() - start,
            error_norm=float(np.sqrt(e @ e)),
        )


@dataclass(frozen=True)
class ConsensusErrors:
    """The :class:`~flotilla.sim.simulator.ErrorModel` of the family: ``e_i = q_i − c(t) − k_i``.

    Parameters
    ----------
    offsets : ndarray, shape (n, 2)
        ``k_i`` in vehicle order, m.
    target : TargetMotion
    """

    offsets: Array
    target: TargetMotion

    def errors(self, t: float, x: Array, model: VehicleModel) -> Array:
        """Errors (n, 2) for positions ``x`` (n, 2) at time ``t``."""
        return np.asarray(x, float) - self.target.at(t) - self.offsets


# -- metrics, from arrays (so sweeps and saved Results share them) ----------------------------------
def lyapunov(errors: Array, weights: Array) -> Array:
    """``V = ½ Σ_i p_i ‖e_i‖²`` for errors (..., n, 2), shape (...)."""
    return 0.5 * np.einsum("...id,...id,i->...", errors, errors, np.asarray(weights, float))


def lyapunov_first_order(errors: Array, weights: Array) -> tuple[Array, Array]:
    """First-order part of each rise of ``V`` between held-input samples, and its rounding scale.

    Between two samples of a held input ``e`` moves on a straight line, so exactly
    ``V_{k+1} − V_k = Σ p e_k·Δe + ½ Σ p ‖Δe‖²``; the first term is ``δ ∇V·ė``, which the
    theory says is ≤ 0, the second the zero-order-hold term (always ≥ 0).

    Parameters
    ----------
    errors : ndarray, shape (K + 1, ..., n, 2)
        Errors at update times.
    weights : ndarray, shape (n,)

    Returns
    -------
    first, scale : ndarray, shape (K, ...)
        ``Σ p e_k·Δe`` and ``Σ p ‖e_k‖ ‖Δe‖`` (for a relative rounding tolerance).
    """
    p = np.asarray(weights, float)
    e0, de = errors[:-1], np.diff(errors, axis=0)
    first = np.einsum("...id,...id,i->...", e0, de, p)
    scale = np.einsum(
        "...i,...i,i->...", np.sqrt((e0 * e0).sum(axis=-1)), np.sqrt((de * de).sum(axis=-1)), p
    )
    return first, scale


#: Relative rounding tolerance on ``Σ p e·Δe`` (the integration is exact otherwise).
LYAPUNOV_RTOL = 1e-9


def lyapunov_increase_count(errors: Array, weights: Array) -> Array:
    """Samples where ``V`` rose beyond the zero-order-hold term and rounding, per leading index."""
    first, scale = lyapunov_first_order(errors, weights)
    return (first > LYAPUNOV_RTOL * scale + 1e-15).sum(axis=0)


def segment_clearance(positions: Array, centers: Array, radii: Array) -> Array:
    """Smallest distance to each circle along the straight path between samples, m.

    Parameters
    ----------
    positions : ndarray, shape (K + 1, ..., 2)
    centers : ndarray, shape (n_obstacles, 2)
    radii : ndarray, shape (n_obstacles,)

    Returns
    -------
    ndarray, shape (K, ..., n_obstacles)
        ``min_τ ‖q_k + τ Δq − O‖ − r`` over each step (negative: inside).
    """
    centers = np.asarray(centers, float).reshape(-1, 2)
    a = positions[:-1, ..., None, :]
    d = np.diff(positions, axis=0)[..., None, :]
    w = a - centers
    dd = (d * d).sum(axis=-1)
    tau = np.clip(-(w * d).sum(axis=-1) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    p = w + tau[..., None] * d
    return np.sqrt((p * p).sum(axis=-1)) - radii


def side_switches(positions: Array, target_positions: Array, centers: Array, radii: Array) -> Array:
    """Which agents crossed a target–obstacle line on the obstacle's side.

    A crossing counts when it happens on the ray of ``D`` that starts at the obstacle's
    near edge and goes away from the target (through and beyond the obstacle): that is
    where an agent must cross to pass an obstacle on the other side. Crossings between
    the target and the obstacle (to reach a place across ``D`` near the target) do not.
    A point on the line is on its left (as in :func:`start_sides`).

    Parameters
    ----------
    positions : ndarray, shape (K + 1, ..., n, 2)
    target_positions : ndarray, shape (K + 1, 2)
    centers : ndarray, shape (n_obstacles, 2)
    radii : ndarray, shape (n_obstacles,)

    Returns
    -------
    ndarray of bool, shape (..., n)
    """
    centers = np.asarray(centers, float).reshape(-1, 2)
    if centers.shape[0] == 0:
        return np.zeros(positions.shape[1:-1], dtype=bool)
    extra = positions.ndim - 2
    shape = (positions.shape[0],) + (1,) * extra + (1, 2)
    c = np.asarray(target_positions, float).reshape(shape)
    a = centers - c  # (K+1, ..., 1, O, 2)
    b = positions[..., None, :] - c  # (K+1, ..., n, 1, 2)
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]  # (K+1, ..., n, O)
    sgn = np.where(cross < 0, -1, 1)
    crossed = sgn[:-1] != sgn[1:]
    f0, f1 = cross[:-1], cross[1:]
    lam = np.where(crossed, f0 / np.where(f0 != f1, f0 - f1, 1.0), 0.0)
    pt = b[:-1] + lam[..., None] * (b[1:] - b[:-1])
    norm = np.sqrt((a[:-1] * a[:-1]).sum(axis=-1))
    along = (pt * a[:-1]).sum(axis=-1) / np.maximum(norm, 1e-300)
    counted = crossed & (along >= norm - radii)
    return np.asarray(counted.any(axis=0).any(axis=-1))


def capture_time(times: Array, errors: Array, radius: float) -> Array:
    """First time every agent is within ``radius`` of its place (s), NaN if never.

    Parameters
    ----------
    times : ndarray, shape (T,)
    errors : ndarray, shape (T, ..., n, 2)
    radius : float
        m.

    Returns
    -------
    ndarray, shape (...)
    """
    worst = np.sqrt((errors * errors).sum(axis=-1)).max(axis=-1)
    inside = worst <= radius
    first = np.argmax(inside, axis=0)
    return np.where(inside.any(axis=0), np.asarray(times)[first], np.nan)


__all__ = [
    "TARGET",
    "ConsensusController",
    "ConsensusErrors",
    "ConsensusLaw",
    "ConsensusSettings",
    "TargetMotion",
    "regulation",
    "start_sides",
]
