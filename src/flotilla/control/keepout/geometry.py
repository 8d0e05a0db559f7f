"""Keep-out geometry: separating planes of predictions, obstacle half-planes, neighbours in range.

Pure functions on arrays (no vehicle state): the per-vehicle :class:`~flotilla.control.keepout.avoider.Avoider`,
the fleet's arrays (:mod:`flotilla.control.keepout.fleet_rows`) and the centralized planes
(:mod:`flotilla.control.keepout.centralized`) all build their rows from them, so their arithmetic is one.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from flotilla.control.keepout.settings import AvoidanceSettings
from flotilla.models.base import Array
from flotilla.world import Circle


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


def unit_vectors(v: Array, fallback: Array) -> tuple[Array, Array]:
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
    n, _ = unit_vectors(diff, fb)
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
        n, _ = unit_vectors(v, fb)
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


__all__ = [
    "chord_steps",
    "dot_last",
    "keepout_rows",
    "nearest_within",
    "obstacle_rows",
    "pair_factor",
    "pair_keepout_rows",
    "polygon_faces",
    "rotate_normals",
    "sample_distance",
]
