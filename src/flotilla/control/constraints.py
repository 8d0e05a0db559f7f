"""Inter-vehicle and obstacle keep-out for the QP families, as linear rows of the local problem.

Every vehicle sends, with its assumed control, the positions it predicts for itself
(:class:`PredictedControl`). At an update a vehicle ``i``:

1. finds the neighbours whose current predicted position lies within the sensing
   radius (a :class:`scipy.spatial.cKDTree` query, nearest ``max_neighbors`` only), so
   the size of its problem stays bounded as the fleet grows;
2. for each such neighbour ``j`` and predicted step ``k = 1..N`` writes the separating
   plane of the two predictions: with ``n = (p̄_i,k − p̂_j,k)/g`` (``p̄_i`` its own
   previous prediction, ``p̂_j`` the neighbour's, ``g`` their distance) the half-plane
   ``nᵀ p_i,k ≥ nᵀ p̂_j,k + (g + D)/2`` (Luis & Schoellig's linearization about the
   communicated predictions). Vehicle ``j`` writes the same plane with ``−n``: if both
   hold, ``‖p_i,k − p_j,k‖ ≥ nᵀ(p_i,k − p_j,k) ≥ D``. ``D = r_i + r_j + margin``;
3. for each obstacle (circle or axis-aligned box) within the sensing radius writes the
   half-plane tangent at the point of the obstacle closest to ``p̄_i,k``;
4. solves its QP with the rows *soft* (one slack per row with the exact ℓ1 penalty
   ``ρ Σ s``, so the local problem always has a solution, and for ``ρ`` above the
   largest multiplier it is the hard solution whenever the hard problem is feasible),
   *hard* (an infeasible problem falls back to the assumed control), or *exact* (the
   keep-out of the nearest neighbours on the first steps as the ∞-norm disjunction of
   the Fukushima family, with binaries on the same backends).

Buffered Voronoi cells
----------------------
With ``planes = "voronoi"`` step 2 writes instead, for every step, the face of the buffered
Voronoi cell of the *current* positions (Zhou, Wang, Bandyopadhyay & Schwager, RA-L 2017):
``nᵀ p_i,k ≥ nᵀ (p_i + p̂_j)/2 + D/2`` with ``n = (p_i − p̂_j)/‖p_i − p̂_j‖`` (``p̂_j`` the
neighbour's communicated position at the update, its prediction's row 0). The buffer
``r_s = D/2`` is half the keep-out; ``j`` writes the same plane with ``−n``, so the two cells
are disjoint and ``D`` apart. The predictions only decide which rows the plan can reach (and
which neighbours are nearest to a conflict). With ``between_samples`` the buffer is
``(D + ⅛ a_max δ²)/2``: the plane is the same on every step and a half-plane is convex, so
the chord between two samples needs no margin, only the bend of the path.

Safe between samples
--------------------
The rows hold at the samples ``t + k δ``. Between two samples the relative position
``r(τ)`` of two double integrators is the chord between ``r_k`` and ``r_{k+1}`` plus
``½ a τ(τ − δ)``: a chord between two points at least ``D_s`` from the origin stays
``√(D_s² − Δ²/4)`` away (``Δ = ‖r_{k+1} − r_k‖``), and the curvature term is at most
``⅛ ‖a‖ δ²``. With ``between_samples`` the rows use
``D_s = √((D + ⅛ a_max δ²)² + Δ²/4)``, ``a_max = 2 √d u_max`` (relative) and ``Δ`` from
the predictions, so the keep-out holds at every time, not only at the samples, as
long as the executed plan stays near the predictions (the compatibility constraint).
Obstacles use the same bound with the inflated circle radius, or the corner radius
``r_i + margin`` of an inflated box.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from flotilla.control.base import AssumedControl, Inbox
from flotilla.control.fukushima import solver_defaults
from flotilla.control.keepout.corridors import (
    bend_margin,
    live_corridor_rows,
    obstacle_corridor_rows,
    stop_gain,
    terminal_rows,
)
from flotilla.control.keepout.subgoals import REACH, goal_of, priority_yields, right_of
from flotilla.models.base import Array
from flotilla.solvers.base import QP, SolveStatus, make_solver
from flotilla.world import Circle

Mode = Literal["soft", "hard", "exact", "corridor"]
Deadlock = Literal["priority", "right_hand", "none"]
Planes = Literal["predicted", "voronoi"]


@dataclass(frozen=True)
class AvoidanceSettings:
    """How a vehicle keeps out of its neighbours and the obstacles.

    Parameters
    ----------
    mode : {"soft", "hard", "exact", "corridor"}
        ℓ1-softened half-planes, hard half-planes, mixed-integer keep-out (see the module), or
        linear safe corridors: hard rows on the segments of plans that end at rest, feasible
        by construction (:mod:`flotilla.control.keepout.corridors`).
    vehicles : bool
        Keep out of the other vehicles (their communicated predictions).
    obstacles : bool
        Keep out of the obstacles.
    margin : float
        Added to the sum of the radii (and to the obstacle clearance), m.
    sensing_radius : float
        Neighbours and obstacles farther than this (from the current predicted position) are ignored, m.
    max_neighbors : int
        At most this many nearest neighbours get rows.
    penalty : float
        ρ of the exact ℓ1 penalty on the slacks (soft mode), per metre of violation.
    between_samples : bool
        Enlarge the keep-out so that it also holds between samples (see the module).
    rotation : float
        Turn every separating plane's normal by about this angle (rad, about the z axis;
        each pair by ``rotation`` times its :func:`pair_factor`): breaks the symmetry of
        head-on encounters (everybody passes on the same side) and keeps the two vehicles'
        planes identical, so the guarantee stands.
    exact_steps : int
        Exact mode: predicted steps with binaries (later steps are convexified).
    exact_neighbors : int
        Exact mode: nearest neighbours with binaries.
    big_m : float
        Exact mode: the big-M of the disjunction, m.
    u_max : float, optional
        Bound on every input component (for the between-sample margin of double integrators).
    double_integrator : bool
        Positions are integrated twice (the curvature term of the between-sample margin).
    obstacle_rotation : float
        Turn each obstacle half-plane's normal by this angle (rad, about z) from the
        direction to the closest point, so a vehicle heading straight at an obstacle
        slides around it instead of stopping in front; the offset is the obstacle's
        support function in that direction, so the keep-out stands.
    stuck_time, stuck_speed, goal_tolerance : float
        A vehicle tracking its own goal, slower than ``stuck_speed`` (m/s), farther than
        ``goal_tolerance`` (m) from its goal and with neighbours, for ``stuck_time`` s is
        in a deadlock (``stuck_time = 0``: never; see :meth:`LocalAvoidance.steer`).
    yield_distance, yield_time : float
        A yielding vehicle's goal moves this far back (m) for this long (s).
    yield_angle : float
        The yielding goal is turned by this angle (rad, about z) from straight back.
    yield_share : float
        The probability (over vehicles and attempts) that a vehicle in a deadlock yields.
    tangential_bias : float
        The right-hand rule of a vehicle tracking its own goal: it aims this fraction of its
        distance to the goal to the right of it (see :meth:`LocalAvoidance.steer`).
    priority_share : float
        Priority by id: of the free gap between two predictions the vehicle with the larger
        id may use ``½ + priority_share``, the other the rest (0: halves).
    planes : {"predicted", "voronoi"}
        The inter-vehicle half-planes: the separating planes of the communicated
        predictions, one per neighbour and step, or the buffered Voronoi cell of the
        current positions (Zhou et al. 2017), the same plane on every step (see the module).
    deadlock : {"priority", "right_hand", "none"}
        The deadlock rule of a vehicle tracking its own goal: priority-based subgoals (a
        vehicle near a higher-priority one that is, or that itself is, stuck steps aside to
        its right; Park & Kim's LSC), the right-hand perturbation (a stuck vehicle aims to
        the right of its goal for a while; Zhou et al. 2017), or none
        (:mod:`flotilla.control.keepout.subgoals`).
    batch_solve : bool
        A fleet run in one process (:class:`~flotilla.control.avoid_fleet.AvoidingFleet`)
        solves its vehicles' local problems with rows in one batch
        (:mod:`flotilla.control.avoid_batch`), else one by one.
    """

    mode: Mode = "soft"
    vehicles: bool = True
    obstacles: bool = True
    margin: float = 0.05
    sensing_radius: float = 5.0
    max_neighbors: int = 8
    penalty: float = 1e4
    between_samples: bool = True
    rotation: float = 0.0
    exact_steps: int = 2
    exact_neighbors: int = 2
    big_m: float = 100.0
    u_max: float | None = None
    double_integrator: bool = True
    obstacle_rotation: float = 0.3
    stuck_time: float = 0.6
    stuck_speed: float = 0.05
    goal_tolerance: float = 0.1
    yield_distance: float = 1.0
    yield_time: float = 2.0
    yield_angle: float = -math.pi / 2
    yield_share: float = 1.0
    batch_solve: bool = True
    tangential_bias: float = 0.0
    priority_share: float = 0.0
    planes: Planes = "predicted"
    deadlock: Deadlock = "right_hand"

    def curvature_margin(self, dt: float, dimension: int, relative: bool) -> float:
        """``⅛ a_max δ²``: how far a path bends away from its chord over one interval, m."""
        if not (self.between_samples and self.double_integrator) or self.u_max is None:
            return 0.0
        a = self.u_max * math.sqrt(dimension) * (2.0 if relative else 1.0)
        return a * dt * dt / 8.0


# -- messages ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class PredictedControl(AssumedControl):
    """An assumed control with the sender's predicted positions.

    ``positions`` holds, flattened, the predicted positions at ``t0 + k dt``,
    ``k = 0..N`` (shape ``(N + 1, dim)``): row 0 is where the sender expects to be at
    the next update. Flattened so that the message travels over the multi-process
    runtime as one of its plain extra fields.
    """

    positions: Array = field(default_factory=lambda: np.zeros(0))
    dim: int = 0
    #: the sender's distance to its own final goal when it sent this, m (negative: no goal)
    to_goal: float = -1.0
    #: how long the sender had been stuck short of its goal, s (the deadlock rules)
    waiting: float = 0.0

    def path(self) -> Array:
        """The predicted positions, shape (N + 1, dim)."""
        return np.asarray(self.positions, float).reshape(-1, self.dim)


def predicted_path(msg: AssumedControl | None, t: float, n: int) -> Array | None:
    """The sender's predicted positions at ``t + k dt``, ``k = 0..n``, shape (n + 1, dim).

    Shifted by whole intervals; beyond its last row the last position is held. ``None``
    for a sender never heard from or a message without positions.
    """
    if msg is None or not isinstance(msg, PredictedControl) or msg.dim == 0:
        return None
    P = msg.path()
    shift = max(int(round((t - msg.t0) / msg.dt)), 0)
    if shift + n < P.shape[0]:
        return P[shift : shift + n + 1]
    idx = np.minimum(shift + np.arange(n + 1), P.shape[0] - 1)
    return P[idx]


# -- geometry ---------------------------------------------------------------------------------
def pair_factor(a: str, b: str) -> float:
    """A number in [0.5, 1.5) that only the unordered pair ``{a, b}`` decides.

    Scales the pair's plane rotation: both vehicles turn their common plane alike (the
    guarantee stands), while pairs differ, so a ring of identical vehicles is not a
    symmetric deadlock.
    """
    lo, hi = (a, b) if a < b else (b, a)
    return 0.5 + zlib.crc32(f"{lo}\x00{hi}".encode()) / 2**32


def rotate_normals(n: Array, angle: float | Array) -> Array:
    """Turn normals ``n`` (..., d) by ``angle`` rad (scalar, or one per leading index) about z."""
    a = np.asarray(angle, float)
    if n.shape[-1] < 2 or not np.any(a):
        return n
    a = a.reshape(a.shape + (1,) * (n.ndim - 1 - a.ndim)) if a.ndim else a
    c, s = np.cos(a), np.sin(a)
    out = n.copy()
    out[..., 0] = c * n[..., 0] - s * n[..., 1]
    out[..., 1] = s * n[..., 0] + c * n[..., 1]
    return out


def dot_last(a: Array, b: Array) -> Array:
    """``(a * b).sum(axis=-1)`` over a short last axis (positions: 2 or 3), component by component.

    The same sums in the same order (so the same bits), without the cost of a NumPy reduction
    over two or three numbers, which at a fleet's hundred thousand rows is most of the work.
    """
    out = a[..., 0] * b[..., 0]
    for i in range(1, a.shape[-1]):
        out = out + a[..., i] * b[..., i]
    return out


def _unit(v: Array, fallback: Array) -> tuple[Array, Array]:
    """Unit vectors of ``v`` (..., d) and their norms; ``fallback`` where a norm is ~0."""
    g = np.sqrt(dot_last(v, v))
    small = g < 1e-9
    safe = np.where(small, 1.0, g)
    u = v / safe[..., None]
    if np.any(small):
        u = np.where(small[..., None], fallback, u)
    return u, g


def chord_steps(now: Array, path: Array) -> Array:
    """Length of each predicted step, the larger of the two around each sample.

    Parameters
    ----------
    now : ndarray, shape (..., d)
        Position (or relative position) at the update.
    path : ndarray, shape (..., N, d)
        Predicted positions at steps 1..N.

    Returns
    -------
    ndarray, shape (..., N)
        ``max(‖p_k − p_{k−1}‖, ‖p_{k+1} − p_k‖)`` (the last step counts once).
    """
    full = np.concatenate([now[..., None, :], path], axis=-2)
    dd = np.diff(full, axis=-2)
    step = np.sqrt(dot_last(dd, dd))
    out = step.copy()
    out[..., :-1] = np.maximum(step[..., :-1], step[..., 1:])
    return out


def sample_distance(D: Array | float, curvature: float, chord: Array) -> Array:
    """``D_s = √((D + curvature)² + chord²/4)``: keep-out at the samples that holds in between."""
    return np.sqrt((np.asarray(D, float) + curvature) ** 2 + 0.25 * np.asarray(chord, float) ** 2)


def keepout_rows(
    own_now: Array,
    own: Array,
    others_now: Array,
    others: Array,
    distance: Array,
    settings: AvoidanceSettings,
    dt: float,
    order: Array | None = None,
    angles: Array | None = None,
) -> tuple[Array, Array]:
    """Separating half-planes ``nᵀ p_i,k ≥ b`` against neighbours' predictions.

    Parameters
    ----------
    own_now : ndarray, shape (d,)
        The vehicle's position at the update.
    own : ndarray, shape (N, d)
        Its previous prediction at steps 1..N.
    others_now : ndarray, shape (M, d)
    others : ndarray, shape (M, N, d)
        The neighbours' predictions at steps 1..N.
    distance : ndarray, shape (M,)
        Keep-out ``r_i + r_j + margin``, m.
    settings : AvoidanceSettings
    dt : float
        δ, s.
    order : ndarray, shape (M,), optional
        ``+1`` or ``−1`` per neighbour (the sign of the id order): the normal when the two
        predictions coincide, so both vehicles still pick opposite sides.
    angles : ndarray, shape (M,), optional
        Each pair's plane rotation, rad (default ``settings.rotation`` for all).

    Returns
    -------
    normals : ndarray, shape (M, N, d)
    b : ndarray, shape (M, N)
    """
    return pair_keepout_rows(own_now[None], own[None], others_now, others, distance, settings, dt, order, angles)


def pair_keepout_rows(
    own_now: Array,
    own: Array,
    others_now: Array,
    others: Array,
    distance: Array,
    settings: AvoidanceSettings,
    dt: float,
    order: Array | None = None,
    angles: Array | None = None,
) -> tuple[Array, Array]:
    """:func:`keepout_rows` of ``M`` pairs at once: ``own_now`` (M, d) and ``own`` (M, N, d) per pair.

    With ``settings.planes == "voronoi"`` the plane of every step is the buffered Voronoi
    cell's face of the current positions (``own_now``, ``others_now``) instead of the
    separating plane of the two predictions at that step.
    """
    M, N, d = others.shape
    voronoi = settings.planes == "voronoi"
    if voronoi:
        # the cell {p : nᵀ(p − (p_i + p_j)/2) ≥ r_s}, n = (p_i − p_j)/‖p_i − p_j‖: the same plane
        # on every step (the predictions only decide which rows the plan can reach)
        own = np.broadcast_to(own_now[:, None, :], (M, N, d))
        others = np.broadcast_to(others_now[:, None, :], (M, N, d))
    diff = own - others
    fb = np.zeros((M, 1, d))
    fb[:, 0, 0] = 1.0 if order is None else order
    n, _ = _unit(diff, fb)
    n = rotate_normals(n, settings.rotation if angles is None else angles)
    D = np.broadcast_to(np.asarray(distance, float)[:, None], (M, N))
    if settings.between_samples and voronoi:
        # one plane for all steps: the chord between two samples in the cell stays in it (a
        # half-plane is convex), so only the bend of the path away from its chord is added
        D = D + settings.curvature_margin(dt, d, True)
    elif settings.between_samples:
        rel_now = own_now - others_now
        chord = chord_steps(rel_now, diff)
        D = sample_distance(D, settings.curvature_margin(dt, d, True), chord)
    s = dot_last(n, diff)  # separation along the (turned) normal
    if settings.priority_share and order is not None:
        # vehicle i may use the share w_i of the free gap s − D, j the rest (w_i + w_j = 1,
        # so both planes still keep them D apart); the larger id gets more: it goes first
        w = np.clip(0.5 + settings.priority_share * np.asarray(order, float), 0.0, 1.0)[:, None]
        b = dot_last(n, others) + D + (1.0 - w) * (s - D)
    else:
        b = dot_last(n, others) + 0.5 * (s + D)
    return n, b


def obstacle_rows(
    own_now: Array,
    own: Array,
    obstacles: Sequence[Any],
    radius: float,
    settings: AvoidanceSettings,
    dt: float,
) -> tuple[Array, Array, NDArray[Any]]:
    """Half-planes tangent to each obstacle at the point closest to the own prediction.

    Parameters
    ----------
    own_now : ndarray, shape (2,)
    own : ndarray, shape (N, 2)
        Previous prediction at steps 1..N.
    obstacles : sequence of flotilla.world.Circle or flotilla.world.Box
    radius : float
        The vehicle's radius, m.
    settings : AvoidanceSettings
    dt : float

    Returns
    -------
    normals : ndarray, shape (R, 2)
    b : ndarray, shape (R,)
    steps : ndarray of int, shape (R,)
        Step ``k − 1`` of each row.
    """
    N = own.shape[0]
    chord = chord_steps(own_now, own) if settings.between_samples else np.zeros(N)
    curv = settings.curvature_margin(dt, own.shape[1], False)
    normals, bs, steps = [], [], []
    for ob in obstacles:
        if float(ob.distance(own_now[:2])) > settings.sensing_radius:
            continue
        q = ob.closest_point(own[:, :2])
        dist = ob.distance(own[:, :2])
        v = np.where((dist >= 0)[:, None], own[:, :2] - q, q - own[:, :2])
        if isinstance(ob, Circle):
            fb = own[:, :2] - ob.center
            fb = fb / np.maximum(np.sqrt((fb * fb).sum(axis=1)), 1e-12)[:, None]
            inner, rho = float(ob.radius), float(ob.radius) + radius + settings.margin
        else:
            fb = np.tile(np.array([1.0, 0.0]), (N, 1))
            inner, rho = 0.0, radius + settings.margin
        n, _ = _unit(v, fb)
        off = sample_distance(rho, curv, chord) - inner if settings.between_samples else rho - inner
        # turned normals slide a vehicle heading straight at an obstacle around it; any unit
        # normal is safe with the support function: nᵀp ≥ h(n) + off keeps p off away
        n = rotate_normals(n, settings.obstacle_rotation)
        if isinstance(ob, Circle):
            support = n @ ob.center + float(ob.radius)
        else:
            support = n @ ob.center + 0.5 * np.abs(n) @ np.asarray(ob.size, float)
        full = np.zeros((N, own.shape[1]))
        full[:, :2] = n
        normals.append(full)
        bs.append(support + off)
        steps.append(np.arange(N))
    if not normals:
        d = own.shape[1]
        return np.zeros((0, d)), np.zeros(0), np.zeros(0, dtype=int)
    return np.vstack(normals), np.concatenate(bs), np.concatenate(steps)


def polygon_faces(dimension: int) -> Array:
    """Unit normals of the faces of a polytope circumscribing the unit disc (ball): 8 in 2-D, 6 in 3-D.

    Outside a face at distance ``D`` from a neighbour's prediction means at least ``D`` away:
    the exact (mixed-integer) keep-out is "outside one face" (the octagon is at most 8 %
    farther than the disc in its corners, the ∞-norm square of the Fukushima family 41 %).
    """
    if dimension == 2:
        a = 2 * np.pi * np.arange(8) / 8
        return np.column_stack([np.cos(a), np.sin(a)])
    return np.vstack([np.eye(dimension), -np.eye(dimension)])


def nearest_within(
    center: Array, points: Array, radius: float, k: int
) -> NDArray[np.intp]:
    """Indices of at most ``k`` of ``points`` (M, d) within ``radius`` of ``center``, nearest first."""
    if points.shape[0] == 0:
        return np.zeros(0, dtype=int)
    if points.shape[0] <= 32:  # a few candidates (e.g. pre-selected by the fleet's tree): directly
        d = np.sqrt(((points - center) ** 2).sum(axis=1))
        order = np.argsort(d, kind="stable")[:k]
        return np.asarray(order[d[order] <= radius], dtype=int)
    tree = cKDTree(points)
    dist, idx = tree.query(center, k=min(k, points.shape[0]), distance_upper_bound=radius)
    dist, idx = np.atleast_1d(dist), np.atleast_1d(idx)
    return np.asarray(idx[np.isfinite(dist)], dtype=int)


# -- the local problem with rows ------------------------------------------------------------------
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
    groups : ndarray of int, shape (R,), optional
        Rows of a group share one slack (one per neighbour or obstacle: the penalty is on
        the largest violation of each); default one slack per row.
    """

    A: Array
    lower: Array
    vehicle_rows: int = 0
    binary: tuple[tuple[Array, Array], ...] = ()
    groups: NDArray[Any] | None = None

    @property
    def count(self) -> int:
        return int(self.A.shape[0])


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
    soft = settings.mode in ("soft", "exact")
    grp = np.arange(R) if rows.groups is None or rows.groups.shape[0] != R else rows.groups
    ns = (int(grp.max()) + 1 if R else 0) if soft else 0
    groups = rows.binary
    nb = sum(g[0].shape[0] for g in groups)
    ne = len(groups) if soft else 0  # one slack per disjunction (soft exact)
    n = nu + ns + ne + nb
    Hx = np.zeros((n, n))
    Hx[:nu, :nu] = H
    fx = np.zeros(n)
    fx[:nu] = f
    lbx = np.concatenate([lb, np.zeros(ns + ne + nb)])
    ubx = np.concatenate([ub, np.full(ns + ne, np.inf), np.ones(nb)])
    if ns + ne:
        Hx[nu : nu + ns + ne, nu : nu + ns + ne] = SLACK_WEIGHT * np.eye(ns + ne)
        fx[nu : nu + ns + ne] = settings.penalty
    if nb:
        Hx[nu + ns + ne :, nu + ns + ne :] = BINARY_WEIGHT * np.eye(nb)
    n_g = len(groups)
    A = np.zeros((R + nb + n_g, n))
    lower = np.full(R + nb + n_g, -np.inf)
    upper = np.full(R + nb + n_g, np.inf)
    A[:R, :nu] = rows.A
    if ns:
        A[np.arange(R), nu + grp] = 1.0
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
        binary_vars[nu + ns + ne :] = True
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


# -- a vehicle's avoidance: rows from its inbox -------------------------------------------------
class Avoider:
    """One vehicle's keep-out rows, built from what it knows at an update.

    Parameters
    ----------
    vehicle : str
    radius : float
        m.
    radii : mapping of str to float
        Every other vehicle's radius, m (its keys are the vehicles to keep out of).
    obstacles : sequence of flotilla.world.Circle or Box
    settings : AvoidanceSettings
    dimension : int
    dt : float
        δ, s.
    """

    def __init__(
        self,
        vehicle: str,
        radius: float,
        radii: Mapping[str, float],
        obstacles: Sequence[Any],
        settings: AvoidanceSettings,
        dimension: int,
        dt: float,
    ) -> None:
        self.vehicle = vehicle
        self.radius = float(radius)
        self.others = tuple(v for v in radii if v != vehicle) if settings.vehicles else ()
        self.radii = {v: float(r) for v, r in radii.items()}
        self.obstacles = tuple(obstacles) if settings.obstacles else ()
        self.s = settings
        self.d = int(dimension)
        self.dt = float(dt)
        #: corridor mode: the bend of a relative path from its chord within one interval, m
        self.bend = (
            bend_margin(settings.u_max, self.dt, self.d, settings.double_integrator)
            if settings.mode == "corridor" else 0.0
        )
        self.last_rows = 0
        self.last_vehicle_rows = 0
        self.last_neighbors: tuple[str, ...] = ()
        #: slack group of each row of the last update (one per neighbour, one per obstacle)
        self.last_groups = np.zeros(0, dtype=int)
        #: ``(t, normals, b, steps, groups, neighbours)``: the vehicle rows of update ``t``,
        #: computed for the whole fleet at once (:mod:`flotilla.control.avoid_rows`), used
        #: (once) instead of building them from the inbox
        self.pending: tuple[float, Array, Array, NDArray[Any], NDArray[Any], tuple[str, ...]] | None = None

    def half_planes(
        self, t: float, own_now: Array, own_prev: Array, inbox: Inbox, N: int,
        deviation: Array | None = None, own_start: Array | None = None,
    ) -> tuple[Array, Array, NDArray[Any], int, list[tuple[Array, Array, NDArray[Any]]]]:
        """All half-planes ``nᵀ p_k ≥ b`` of this update.

        Parameters
        ----------
        t : float
        own_now : ndarray, shape (d,)
        own_prev : ndarray, shape (N, d)
            The own previous prediction at steps 1..N.
        inbox : Inbox
        N : int
            Predicted steps with rows (the controller's horizon + 1: the assumed tail's step).
        deviation : ndarray, shape (N,), optional
            How far the new plan can move from the previous prediction at each step, m (from
            the compatibility bound): rows with more slack than that cannot be active and
            are dropped.
        own_start : ndarray, shape (d,), optional
            Corridor mode: where the own previous plan put the vehicle at ``t`` (its sample 0,
            the start of the first segment; default ``own_now``).

        Returns
        -------
        normals : ndarray, shape (R, d)
        b : ndarray, shape (R,)
        steps : ndarray of int, shape (R,)
            ``k − 1`` of each row.
        vehicle_rows : int
            The first rows that keep out of vehicles.
        exact : list of (normals (F, d), b (F,), steps (F,))
            Exact mode: the disjunctions (one face must hold).
        """
        s = self.s
        normals: list[Array] = []
        bs: list[Array] = []
        steps: list[NDArray[Any]] = []
        exact: list[tuple[Array, Array, NDArray[Any]]] = []
        groups: list[NDArray[Any]] = []
        n_groups = 0
        nv = 0
        names, nows, paths = [], [], []
        pre, self.pending = self.pending, None
        if pre is not None and pre[0] == t:  # the fleet computed this update's vehicle rows
            _, n, b, k, g, self.last_neighbors = pre
            normals.append(n)
            bs.append(b)
            steps.append(k)
            groups.append(g)
            n_groups, nv = len(self.last_neighbors), int(n.shape[0])
        elif self.others:
            for v, msg in inbox.messages.items():
                if v == self.vehicle or v not in self.radii:
                    continue
                path = predicted_path(msg, t, N)
                if path is not None:
                    names.append(v)
                    nows.append(path[0])
                    paths.append(path[1:])
        if pre is None or pre[0] != t:
            self.last_neighbors = ()
        if names:
            pts = np.asarray(nows)
            sel = nearest_within(own_now, pts, s.sensing_radius, len(names))
            if sel.size:
                others = np.asarray([paths[i] for i in sel])
                dist = np.array([self.radius + self.radii[names[i]] + s.margin for i in sel])
                order = np.array([1.0 if self.vehicle > names[i] else -1.0 for i in sel])
                corridor = s.mode == "corridor"
                if corridor:
                    start = own_now if own_start is None else own_start
                    own_full = np.concatenate([start[None], own_prev])[None]
                    full = np.concatenate([pts[sel][:, None], others], axis=1)
                    M0 = full.shape[0]
                    dev_p = None if deviation is None else np.broadcast_to(deviation, (M0, N))
                    pm, n_r, b_r, k_r, rank = live_corridor_rows(
                        np.broadcast_to(own_full, full.shape), full, dist, self.bend, dev_p, order, s.priority_share
                    )
                    near = np.sqrt(dot_last(pts[sel] - own_now, pts[sel] - own_now))
                    keep = np.lexsort((near, rank))
                    keep = keep[np.isfinite(rank[keep])]
                    self.last_neighbors = tuple(names[sel[i]] for i in keep)
                    kpos = np.full(M0, -1, dtype=np.intp)
                    kpos[keep] = np.arange(keep.shape[0])
                    ro = np.lexsort((np.arange(pm.shape[0]), kpos[pm]))
                    ro = ro[kpos[pm[ro]] >= 0]
                    normals.append(n_r[ro])
                    bs.append(b_r[ro])
                    steps.append(k_r[ro])
                    groups.append(kpos[pm[ro]])
                    n_groups = int(keep.shape[0])
                    nv = int(ro.shape[0])
                else:
                    ang = s.rotation * np.array([pair_factor(self.vehicle, names[i]) for i in sel])
                    n, b = keepout_rows(own_now, own_prev, pts[sel], others, dist, s, self.dt, order, ang)
                    k_row = np.arange(N)
                    slack = (n * own_prev[None]).sum(axis=-1) - b
                    # a row the own plan cannot reach within its deviation bound is inactive: drop it;
                    # keep the neighbours closest to a conflict (least slack), at most max_neighbors
                    live = slack <= (np.inf if deviation is None else deviation[None, :])
                    rank = np.where(live, slack, np.inf).min(axis=1)
                    keep = np.argsort(rank, kind="stable")[: s.max_neighbors]
                    keep = keep[np.isfinite(rank[keep])]
                    self.last_neighbors = tuple(names[sel[i]] for i in keep)
                    n, b, others, dist, live = n[keep], b[keep], others[keep], dist[keep], live[keep]
                    M = n.shape[0]
                    k_idx = np.tile(k_row, M)
                    n, b = n.copy(), b.copy()
                    b[~live] = -np.inf  # dropped below (inactive)
                    if s.mode == "exact":
                        ex = np.zeros((M, N), dtype=bool)
                        ex[: s.exact_neighbors, : s.exact_steps] = True
                        fn = polygon_faces(self.d)
                        for m_, k in zip(*np.nonzero(ex), strict=True):
                            fb = fn @ others[m_, k] + dist[m_]
                            exact.append((fn, fb, np.full(fn.shape[0], k)))
                        use = ~ex.reshape(-1) & live.reshape(-1)
                    else:
                        use = live.reshape(-1)
                    normals.append(n.reshape(-1, self.d)[use])
                    bs.append(b.reshape(-1)[use])
                    steps.append(k_idx[use])
                    groups.append(np.repeat(np.arange(M), k_row.shape[0])[use])
                    n_groups = M
                    nv = int(sum(x.shape[0] for x in normals))
        if self.obstacles and s.mode == "corridor":
            start = own_now if own_start is None else own_start
            n, b, k = obstacle_corridor_rows(
                np.concatenate([start[None], own_prev]), self.obstacles,
                self.radius + s.margin + 0.5 * self.bend, s.obstacle_rotation, s.sensing_radius,
            )
            normals.append(n)
            bs.append(b)
            steps.append(k)
            groups.append(n_groups + np.arange(k.shape[0]) // N)
        elif self.obstacles:
            n, b, k = obstacle_rows(own_now, own_prev, self.obstacles, self.radius, s, self.dt)
            normals.append(n)
            bs.append(b)
            steps.append(k)
            groups.append(n_groups + np.arange(k.shape[0]) // N)
        self.last_groups = np.concatenate(groups) if groups else np.zeros(0, dtype=int)
        if not normals:
            out = np.zeros((0, self.d)), np.zeros(0), np.zeros(0, dtype=int)
        else:
            out = np.vstack(normals), np.concatenate(bs), np.concatenate(steps)
        #: the half-planes of the last update, ``(normals, b, steps)`` (for checks: tests/test_corridors.py)
        self.last_half_planes = out
        return (*out, nv, exact)


class LocalAvoidance:
    """The avoidance rows of one :class:`~flotilla.control.drhc.DRHCController`.

    Maps the controller's condensed prediction onto its own absolute positions
    ``p_k = PU[k] U + Pq[k] q (+ p̂_leader,k for the relative model)``, builds the rows of
    each update from its :class:`Avoider`, solves with them, and writes the
    :class:`PredictedControl` the controller sends.

    Parameters
    ----------
    ctrl : DRHCController
        Built (its condensed problem and reduction map exist).
    avoider : Avoider
    """

    def __init__(self, ctrl: Any, avoider: Avoider) -> None:
        pr = ctrl.problem
        N, nz, nu = ctrl._N, ctrl.pm.nz, pr.nu
        pos = list(ctrl.base.position_indices)
        self.ctrl = ctrl
        self.avoider = avoider
        self.N = N
        self.pos = pos
        Zs = pr.Z.reshape(N + 1, nz, -1)
        T = ctrl.structure.T
        self.Az = pr.interval.Az
        self.Bu = pr.interval.Bu
        #: corridor mode: the stop input ``K z_N`` pads every plan (it ends at rest one interval
        #: after the horizon), kept within the input bound by the terminal rows
        self.stop: Array | None = None
        if avoider.s.mode == "corridor":
            vel = [i for i in ctrl.base.velocity_indices]
            self.stop = stop_gain(self.Az, self.Bu, vel)
        # steps 1..N of the plan and N + 1 (the assumed tail's: zero input, or the stop)
        tail = self.Az if self.stop is None else self.Az + self.Bu @ self.stop
        Zx = np.concatenate([Zs[1:], (tail @ Zs[N])[None]], axis=0)
        Zp = Zx[:, pos, :]
        self.PU = np.ascontiguousarray(Zp[:, :, :nu])
        self.Pq = np.ascontiguousarray(Zp[:, :, nu:] @ T)
        self.ZN_U = Zs[N, :, :nu]
        self.ZN_q = Zs[N, :, nu:] @ T
        if self.stop is not None:
            self.stop_U = self.stop @ self.ZN_U
            self.stop_q = self.stop @ self.ZN_q
        self.relative = ctrl.leader is not None and ctrl.s.model == "relative"
        # ‖p_k − p̄_k‖ ≤ deviation[k]: |u − û| ≤ b per component moves a double integrator at
        # most √d b (kδ)²/2 (a single integrator √d b kδ) from the previous prediction
        bound = ctrl.compatibility_bound
        if ctrl.s.u_max is not None:
            bound = min(bound, 2 * ctrl.s.u_max)
        kdt = ctrl.update_period * np.arange(1, N + 2)
        twice = len(ctrl.base.velocity_indices) > 0
        dev = math.sqrt(len(pos)) * bound * (0.5 * kdt**2 if twice else kdt)
        self.deviation = dev * (1 + 1e-6) + 1e-9
        self.last: PredictedControl | None = None
        self.rows_last = 0
        #: the final goal of a leader's reference that comes to rest (the priority rule's)
        self.goal = goal_of(ctrl.reference) if ctrl.leader is None else None
        self.reset()

    def reset(self) -> None:
        self.last = None
        self.stuck = 0.0
        self.attempt = 0
        self.yield_until = -np.inf
        self.yield_goal = np.zeros(len(self.pos))
        self.yields = 0
        self.waited = 0.0

    def steer(self, t: float, observation: Any, q: Array, inbox: Inbox | None = None) -> None:
        """Deadlock resolution of a vehicle tracking its own goal (a leader): edit ``q``.

        A vehicle stopped short of its goal with neighbours for ``stuck_time`` s is in a
        deadlock (e.g. a ring of identical vehicles, each blocked by the separating planes of
        the others). Each time it is, a number that only (vehicle, attempt) decides makes it
        *yield* with probability ``yield_share``: for ``yield_time`` s its goal is
        ``yield_distance`` away, turned ``yield_angle`` from straight back (default: to its
        right). Yielding to the right turns a jam into a roundabout (everybody circulates
        the same way) and the vehicles pass.
        """
        ctrl = self.ctrl
        s = self.avoider.s
        if ctrl.leader is not None or not ctrl.structure.reduced or s.stuck_time <= 0:
            return
        nz, d = ctrl.pm.nz, len(self.pos)
        x = np.asarray(observation.absolute[ctrl.vehicle], float)
        p = x[self.pos]
        if t < self.yield_until:
            q[nz : nz + d] = self.yield_goal
            q[nz + d : nz + 2 * d] = 0.0
            return
        goal = q[nz : nz + d]
        vel = list(ctrl.base.velocity_indices)
        speed = float(np.linalg.norm(x[vel])) if vel else 0.0
        far = float(np.linalg.norm(goal - p)) > s.goal_tolerance
        if far and speed < s.stuck_speed and self.avoider.last_neighbors:
            self.stuck += ctrl.update_period
        else:
            self.stuck = 0.0
        self.waited = self.stuck  # what the messages tell (before a yield resets it)
        if s.deadlock == "priority":
            j = self._priority_yield(p, inbox)
            if j is not None:  # step out of the higher-priority neighbour's way, to the right
                self.stuck = 0.0
                self.yield_goal = p + s.yield_distance * right_of((j - p)[None])[0]
                self.yield_until = t + s.yield_time
                self.yields += 1
                q[nz : nz + d] = self.yield_goal
                q[nz + d : nz + 2 * d] = 0.0
                return
        if s.deadlock in ("priority", "right_hand") and self.stuck >= s.stuck_time - 1e-9:
            self.stuck = 0.0
            self.attempt += 1
            if pair_factor(ctrl.vehicle, f"yield{self.attempt}") - 0.5 < s.yield_share:
                away = p - goal
                away /= max(float(np.linalg.norm(away)), 1e-9)
                away = rotate_normals(away[None], s.yield_angle)[0]  # back, turned (to the right)
                self.yield_goal = p + s.yield_distance * away
                self.yield_until = t + s.yield_time
                self.yields += 1
                q[nz : nz + d] = self.yield_goal
                q[nz + d : nz + 2 * d] = 0.0
                return
        if s.tangential_bias and far:
            # the right-hand rule: aim beside the goal, to the right of the straight line by
            # tangential_bias × the distance (vanishing at the goal), so that vehicles crossing a
            # common centre all pass it on the same side and circulate instead of meeting head-on
            side = rotate_normals((goal - p)[None], -math.pi / 2)[0]
            q[nz : nz + d] = goal + s.tangential_bias * side

    def _priority_yield(self, p: Array, inbox: Inbox | None) -> Array | None:
        """The priority rule (:mod:`flotilla.control.keepout.subgoals`): the position to yield to, or None."""
        s = self.avoider.s
        if inbox is None or self.goal is None:
            return None
        names, pos, tg, wt = [], [], [], []
        for v, msg in inbox.messages.items():
            if v == self.ctrl.vehicle or not isinstance(msg, PredictedControl) or msg.dim == 0:
                continue
            names.append(v)
            pos.append(msg.path()[0])
            tg.append(msg.to_goal)
            wt.append(msg.waiting)
        if not names:
            return None
        P = np.asarray(pos)
        gap = np.sqrt(dot_last(P - p, P - p))
        own_tg = self.last.to_goal if self.last is not None else -1.0
        sj = np.arange(len(names), dtype=np.intp)
        reach = REACH * (2 * self.avoider.radius + s.margin)
        k = priority_yields(
            np.zeros(len(names), dtype=np.intp), sj, gap, np.array([own_tg]),
            np.array([self.ctrl.vehicle], dtype=object),
            np.asarray(tg, float), np.asarray(names, dtype=object), np.asarray(wt, float) >= s.stuck_time - 1e-9,
            reach, s.goal_tolerance, 1,
        )[0]
        return None if k < 0 else P[k]

    def initial_plan(self) -> RowSolution:
        """Update 0 with neighbours to avoid: zero input, no solve.

        Nobody has heard from anybody yet, so the first predictions must be safe on their
        own: vehicles at rest and apart stay apart with zero input, and from then on each
        vehicle's shifted previous plan satisfies the next update's rows (the separating
        planes of two predictions that are apart), so the hard problem stays feasible.
        """
        nu = self.PU.shape[2]
        return RowSolution(np.zeros(nu), SolveStatus.OPTIMAL, 0.0, 0, 0.0)

    def _leader_path(self, t: float, inbox: Inbox) -> Array | None:
        return predicted_path(inbox.messages.get(self.ctrl.leader), t, self.N + 1)

    def offsets(self, t: float, observation: Any, inbox: Inbox, q: Array) -> tuple[Array, Array] | None:
        """Current own position (d,) and ``c`` (N, d) of ``p_k = PU[k] U + c[k]``; None if unknown."""
        c = self.Pq @ q
        ctrl = self.ctrl
        if self.relative:
            lp = self._leader_path(t, inbox)
            if lp is None:
                return None
            now = observation.relative[(ctrl.vehicle, ctrl.leader)][self.pos] + lp[0]
            return now, c + lp[1 : self.N + 2]
        return np.asarray(observation.absolute[ctrl.vehicle], float)[self.pos], c

    def rows(self, t: float, observation: Any, inbox: Inbox, q: Array, assumed: Array) -> Rows | None:
        """The rows of this update (None when the own position is not known yet)."""
        oc = self.offsets(t, observation, inbox, q)
        if oc is None:
            return None
        now, c = oc
        prev = predicted_path(self.last, t, self.N + 1)
        own_prev = prev[1:] if prev is not None else (self.PU @ assumed + c)
        dev = self.deviation if self.ctrl._k else None
        start = prev[0] if prev is not None else None
        n, b, steps, nv, exact = self.avoider.half_planes(t, now, own_prev, inbox, self.N + 1, dev, start)
        A, lower = rows_on_inputs(n, b, steps, self.PU, c)
        groups = tuple(rows_on_inputs(fn, fb, fk, self.PU, c) for fn, fb, fk in exact)
        grp = self.avoider.last_groups
        if self.stop is not None:
            # the stop input stays within the input bound (the plan can end at rest), always:
            # a plan that could not stop would not be a feasible shifted plan at the next update
            At, lt = terminal_rows(self.stop_U, self.stop_q, q, self.ctrl.s.u_max)
            A, lower = np.vstack([A, At]), np.concatenate([lower, lt])
            grp = np.concatenate([grp, np.zeros(lt.shape[0], dtype=int)])
        self.rows_last = A.shape[0] + len(groups)
        return Rows(A, lower, nv, groups, grp)

    def stop_input(self, U: Array, q: Array) -> Array:
        """Corridor mode: the input after the horizon that brings the plan to rest, ``K z_N``."""
        assert self.stop is not None
        out: Array = self.stop_U @ U + self.stop_q @ q
        return out

    def message(
        self, t: float, U: Array, q: Array, pad: Array, assumed: Array, seq: int, inbox: Inbox
    ) -> PredictedControl:
        """The assumed control with the positions predicted at ``t + δ … t + (N + 1) δ``."""
        ctrl = self.ctrl
        N, dt = self.N, ctrl.update_period
        P = np.empty((N + 1, len(self.pos)))
        P[:N] = np.einsum("kdu,u->kd", self.PU[:N], U) + self.Pq[:N] @ q
        zN = self.ZN_U @ U + self.ZN_q @ q
        P[N] = (self.Az @ zN + self.Bu @ pad)[self.pos]
        dim = len(self.pos)
        if self.relative:
            lp = self._leader_path(t, inbox)
            if lp is None:
                dim, P = 0, np.zeros((0, 1))  # own absolute positions unknown: send none
            else:
                P += lp[1 : N + 2]
        to_goal = -1.0
        if self.goal is not None and not self.relative:
            gap = q[self.pos] - self.goal
            to_goal = float(np.sqrt(dot_last(gap, gap)))
        msg = PredictedControl(
            ctrl.vehicle, t + dt, dt, assumed, seq, P.reshape(-1).copy(), dim, to_goal, float(self.waited)
        )
        self.last = msg
        return msg


@dataclass(frozen=True)
class JointPlanes:
    """Half-planes on the positions of a joint plan: ``nᵀ (p_first,k − p_second,k) ≥ lower``.

    Attributes
    ----------
    first, second : ndarray of int, shape (R,)
        The vehicles of each row (``second = −1``: a row on ``first`` alone, ``nᵀ p ≥ lower``).
    steps : ndarray of int, shape (R,)
        Step ``k − 1`` of each row (``k = 1 … N + 1``).
    normals : ndarray, shape (R, d)
    lower : ndarray, shape (R,)
    groups : ndarray of int, shape (R,)
        Rows of a group share one slack (one group per pair and per vehicle and obstacle).
    pairs : ndarray of int, shape (P, 2)
        The pairs with rows (a change of the pair set changes the rows' pattern).
    """

    first: NDArray[Any]
    second: NDArray[Any]
    steps: NDArray[Any]
    normals: Array
    lower: Array
    groups: NDArray[Any]
    pairs: NDArray[Any]

    @property
    def count(self) -> int:
        return int(self.first.shape[0])


def joint_half_planes(
    x0: Array, prev: Array, radii: Array, obstacles: Sequence[Any], settings: AvoidanceSettings, dt: float
) -> JointPlanes:
    """The keep-out half-planes of a centralized (joint) plan, linearized about the previous one.

    Parameters
    ----------
    x0 : ndarray, shape (V, d)
        The current positions: pairs within the sensing radius (a :class:`scipy.spatial.cKDTree`).
    prev : ndarray, shape (N + 1, V, d)
        The previous joint plan's positions at steps 1..N+1 (the linearization point).
    radii : ndarray, shape (V,)
    obstacles : sequence of flotilla.world.Circle or Box
    settings : AvoidanceSettings
    dt : float

    Returns
    -------
    JointPlanes
        Per pair within the sensing radius one row per step, ``nᵀ(p_i,k − p_j,k) ≥ D_s`` with
        ``n`` the direction between the two previous predictions (``planes = "predicted"``),
        or the two faces of the buffered Voronoi cells of ``x0`` (``"voronoi"``), one on each
        vehicle; per vehicle and obstacle in range the rows of :func:`obstacle_rows`.
    """
    s = settings
    N, V, d = prev.shape
    first, second, steps, normals, lower, groups = [], [], [], [], [], []
    g = 0
    pairs = np.zeros((0, 2), dtype=int)
    ks = np.arange(N)
    if s.vehicles and V > 1:
        pairs = cKDTree(x0).query_pairs(s.sensing_radius, output_type="ndarray").reshape(-1, 2)
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
        for i, j in pairs:
            D = radii[i] + radii[j] + s.margin
            if s.planes == "voronoi":
                fb = np.zeros(d)
                fb[0] = 1.0
                nrm, _ = _unit(x0[i] - x0[j], fb)
                Ds = D + s.curvature_margin(dt, d, True) if s.between_samples else D
                mid = float(nrm @ (x0[i] + x0[j])) / 2
                # the two cells' faces, one on each vehicle (the same plane, opposite normals)
                first += [np.full(N, i), np.full(N, j)]
                second += [np.full(N, -1), np.full(N, -1)]
                steps += [ks, ks]
                normals += [np.tile(nrm, (N, 1)), np.tile(-nrm, (N, 1))]
                lower += [np.full(N, mid + Ds / 2), np.full(N, -mid + Ds / 2)]
                groups.append(np.full(2 * N, g))
            else:
                diff = prev[:, i] - prev[:, j]  # (N, d)
                fb = np.zeros(d)
                fb[0] = 1.0
                nrm, _ = _unit(diff, fb)
                Dk = np.full(N, D)
                if s.between_samples:
                    chord = chord_steps(x0[i] - x0[j], diff)
                    Dk = sample_distance(D, s.curvature_margin(dt, d, True), chord)
                first.append(np.full(N, i))
                second.append(np.full(N, j))
                steps.append(ks)
                normals.append(nrm)
                lower.append(np.broadcast_to(Dk, (N,)))
                groups.append(np.full(N, g))
            g += 1
    for v in range(V) if obstacles else ():
        nrm, b, k = obstacle_rows(x0[v], prev[:, v], obstacles, float(radii[v]), s, dt)
        if k.size:
            first.append(np.full(k.size, v))
            second.append(np.full(k.size, -1))
            steps.append(k)
            normals.append(nrm)
            lower.append(b)
            groups.append(g + np.arange(k.size) // N)
            g += int(k.size // N)
    if not first:
        z = np.zeros(0, dtype=int)
        return JointPlanes(z, z, z, np.zeros((0, d)), np.zeros(0), z, pairs)
    return JointPlanes(
        np.concatenate(first).astype(int), np.concatenate(second).astype(int),
        np.concatenate(steps).astype(int), np.vstack(normals), np.concatenate(lower).astype(float),
        np.concatenate(groups).astype(int), pairs,
    )


class JointAvoidance:
    """Keep-out rows of the centralized MPC: every pair and obstacle, on the joint inputs.

    The centralized problem predicts every vehicle, so a pair ``(i, j)`` gets one row per
    predicted step, ``nᵀ(p_i,k − p_j,k) ≥ D_s`` with ``n`` the direction between the two
    predictions of the previous joint plan (its linearization point), and each vehicle its
    obstacle half-planes. Pairs come from a :class:`scipy.spatial.cKDTree` over the current
    positions within the sensing radius. At update 0 the previous plan is "everybody holds
    still" (zero input), so vehicles at rest and apart start feasible, and a joint plan
    that satisfied its rows satisfies the next update's (the shifted plan is ``D`` apart).

    Parameters
    ----------
    ctrl : CentralizedMPC
        Built (its condensed problem exists).
    vehicles : sequence of str
        In the controller's state order.
    radii : mapping of str to float
    obstacles : sequence of flotilla.world.Circle or Box
    settings : AvoidanceSettings
    """

    def __init__(
        self, ctrl: Any, vehicles: Sequence[str], radii: Mapping[str, float],
        obstacles: Sequence[Any], settings: AvoidanceSettings,
    ) -> None:
        pr = ctrl.problem
        V, n, N = len(vehicles), ctrl._n, ctrl._N
        self.ctrl, self.s, self.V, self.N = ctrl, settings, V, N
        self.radii = np.array([float(radii[v]) for v in vehicles])
        self.obstacles = tuple(obstacles) if settings.obstacles else ()
        pos = np.asarray(ctrl._pos, dtype=int)
        self.d = int(pos.shape[0])
        Zs = pr.Z.reshape(N + 1, V * n, -1)
        Az = pr.interval.Az
        Zx = np.concatenate([Zs[1:], (Az @ Zs[N])[None]], axis=0)  # steps 1..N and the tail
        idx = (np.arange(V)[:, None] * n + pos[None, :]).reshape(-1)
        Zp = Zx[:, idx, :].reshape(N + 1, V, self.d, -1)
        self.PU = np.ascontiguousarray(Zp[..., : pr.nu])  # (N+1, V, d, nu)
        self.Pp = np.ascontiguousarray(Zp[..., pr.nu :])  # (N+1, V, d, np)
        self.prev: Array | None = None
        self.rows_last = 0
        self.last: JointPlanes | None = None

    def reset(self) -> None:
        self.prev = None

    def rows(self, x0: Array, p: Array) -> Rows:
        """The rows of this update; ``x0`` (V, d) the current positions, ``p`` the parameters."""
        c = self.Pp @ p  # (N+1, V, d): the positions with zero input
        prev = c if self.prev is None else self.prev
        jp = joint_half_planes(x0, prev, self.radii, self.obstacles, self.s, self.ctrl.update_period)
        nu = self.PU.shape[-1]
        self.last = jp
        if not jp.count:
            self.rows_last = 0
            return Rows(np.zeros((0, nu)), np.zeros(0))
        a = np.einsum("rd,rdu->ru", jp.normals, self.PU[jp.steps, jp.first])
        lo = jp.lower - (jp.normals * c[jp.steps, jp.first]).sum(axis=1)
        two = jp.second >= 0
        if np.any(two):
            sec = jp.second[two]
            a[two] -= np.einsum("rd,rdu->ru", jp.normals[two], self.PU[jp.steps[two], sec])
            lo[two] += (jp.normals[two] * c[jp.steps[two], sec]).sum(axis=1)
        self.rows_last = int(a.shape[0])
        return Rows(a, lo, 0, (), jp.groups)

    def remember(self, U: Array, p: Array) -> None:
        """The plan just made: the next update's linearization point (shifted by one step)."""
        P = np.einsum("kvdu,u->kvd", self.PU, U) + self.Pp @ p  # steps 1..N+1
        self.prev = np.concatenate([P[1:], P[-1:]], axis=0)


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
    "AvoidanceSettings",
    "Avoider",
    "JointAvoidance",
    "JointPlanes",
    "LocalAvoidance",
    "PredictedControl",
    "RowRequest",
    "RowSolution",
    "Rows",
    "chord_steps",
    "joint_half_planes",
    "keepout_rows",
    "nearest_within",
    "obstacle_rows",
    "pair_keepout_rows",
    "predicted_path",
    "rows_on_inputs",
    "sample_distance",
    "solve_with_rows",
]
