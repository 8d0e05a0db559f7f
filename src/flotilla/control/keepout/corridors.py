"""Linear safe corridors: keep-out rows that are feasible by construction (``mode = "corridor"``).

Park & Kim's linear safe corridors (LSC; "Online distributed trajectory planning for quadrotor
swarm with feasibility guarantee using linear safe corridor", IEEE RA-L 2022), written for the
piecewise-constant inputs of the DRHC local problem. Every vehicle keeps the plan it sent last
(its :class:`~flotilla.control.keepout.messages.PredictedControl`: positions at the samples
``t + k δ``, ``k = 0 … N + 1``), and its plans **end at rest**: the assumed input beyond the
horizon is the *stop input* (:func:`stop_gain`), which brings the velocity to zero within one
interval, and the local problem keeps that input within the input bound
(:func:`terminal_rows`). So the previous plan, shifted by one update and held at its end, is a
plan of the new problem.

For each neighbour ``j`` and each *segment* ``k = 0 … N`` (the interval between samples ``k``
and ``k + 1``; the last one is the stop) vehicle ``i`` takes the two previous plans' relative
chord ``r̄(s) = r̄_k + s (r̄_{k+1} − r̄_k)``, ``r̄ = p̄_i − p̂_j``, ``s ∈ [0, 1]``, and its point
``r*`` closest to the origin; ``n = r*/‖r*‖`` (:func:`segment_normals`). On both ends ``e`` of
the segment that its new plan can move (sample 0 is the measured position), it writes::

    nᵀ p_i,e ≥ nᵀ p̂_j,e + D' + (1 − w_i) (s_e − D'),     s_e = nᵀ (p̄_i,e − p̂_j,e),

with ``D' = r_i + r_j + margin + b`` (``b`` the bend of a path from its chord within one
interval, :func:`bend_margin`) and ``w_i + w_j = 1`` (equal halves, or ``½ ± priority_share``
by id). Vehicle ``j`` writes the same plane with ``−n``; the rows of both sum to
``nᵀ (p_i,e − p_j,e) ≥ D'`` on both ends of the segment, hence along its chord (a half-plane
is convex), hence ``‖r(τ)‖ ≥ D' − b ≥ r_i + r_j + margin`` at every time of the interval.

Why the shifted plan satisfies the new rows: the previous update's rows held, so the previous
relative chord of every segment lies in a half-plane ``mᵀ r ≥ D'`` and is at least ``D'`` from
the origin; then every point of it, and both ends, satisfy ``nᵀ r̄ ≥ ‖r*‖ ≥ D'`` for the normal
of its closest point; the row of the shifted plan has ``nᵀ p̄_i,e − b_e = w_i (s_e − D') ≥ 0``.
The proof, with its assumptions, is in docs/avoidance.md ("Linear safe corridors").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flotilla.models.base import Array


def bend_margin(u_max: float | None, dt: float, dimension: int, double_integrator: bool) -> float:
    """How far the relative path of two vehicles bends away from its chord within one interval, m.

    Two double integrators with inputs held over ``δ`` move relative to each other on a
    parabola, ``r(τ) = chord(τ) + ½ a τ (τ − δ)`` with ``a = u_i − u_j``, at most
    ``‖a‖ δ²/8`` from the chord; ``‖a‖ ≤ 2 √d u_max`` when every input component is bounded
    by ``u_max`` (the stop input too: :func:`terminal_rows`). Single integrators move on the
    chord (0).

    Raises
    ------
    ValueError
        A double integrator without an input bound (the bend is unbounded).
    """
    if not double_integrator:
        return 0.0
    if u_max is None:
        raise ValueError("corridor keep-out of double integrators needs an input bound (controller.u_max)")
    return 2.0 * math.sqrt(dimension) * float(u_max) * dt * dt / 8.0


def segment_normals(rel: Array, fallback: Array) -> tuple[Array, Array]:
    """The unit normal of each segment's relative chord at its point closest to the origin.

    Parameters
    ----------
    rel : ndarray, shape (..., S + 1, d)
        Relative positions ``p̄_i − p̂_j`` of two previous plans at the samples.
    fallback : ndarray, shape (..., 1, d)
        The normal where a chord passes through the origin (two plans that touch; the id
        order's direction, so the two vehicles still pick opposite sides).

    Returns
    -------
    normals : ndarray, shape (..., S, d)
    distance : ndarray, shape (..., S)
        ``‖r*‖``: how far each chord passes from the origin.
    """
    a = rel[..., :-1, :]
    step = rel[..., 1:, :] - a
    ss = _dot(step, step)
    t = np.clip(-_dot(a, step) / np.where(ss > 1e-18, ss, 1.0), 0.0, 1.0)
    t = np.where(ss > 1e-18, t, 0.0)
    closest = a + t[..., None] * step
    g = np.sqrt(_dot(closest, closest))
    small = g < 1e-9
    n = closest / np.where(small, 1.0, g)[..., None]
    if np.any(small):
        n = np.where(small[..., None], np.broadcast_to(fallback, n.shape), n)
    return n, g


#: the samples each row sits on, per segment: (segment k, its end), ends 0 and 1; segment 0's
#: start is the measured position (no decision variable), so it has one row
def row_layout(N: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Segment and sample of every row of one pair, for a plan of ``N + 1`` segments.

    Returns
    -------
    segment : ndarray of int, shape (2 N + 1,)
        ``0, 1, 1, 2, 2, …, N, N``.
    sample : ndarray of int, shape (2 N + 1,)
        ``1, 1, 2, 2, 3, …, N, N + 1``: the sample ``k`` (``p_k``) of each row.
    """
    seg = np.concatenate([[0], np.repeat(np.arange(1, N + 1), 2)]).astype(np.intp)
    smp = np.concatenate([[1], (np.arange(1, N + 1)[:, None] + np.array([0, 1])[None, :]).reshape(-1)]).astype(np.intp)
    return seg, smp


def corridor_rows(
    own: Array,
    others: Array,
    distance: Array,
    bend: float,
    order: Array | None = None,
    share: float = 0.0,
) -> tuple[Array, Array, NDArray[np.intp]]:
    """The corridor half-planes ``nᵀ p_i,k ≥ b`` of ``M`` pairs (see the module).

    Parameters
    ----------
    own : ndarray, shape (M, N + 2, d)
        The vehicle's previous plan at samples ``0 … N + 1`` (once per pair).
    others : ndarray, shape (M, N + 2, d)
        Each neighbour's previous plan at the same samples.
    distance : ndarray, shape (M,)
        ``r_i + r_j + margin``, m.
    bend : float
        :func:`bend_margin`, m.
    order : ndarray, shape (M,), optional
        ``+1`` where the vehicle's id is the larger, else ``−1``: the side of a chord through
        the origin, and who gets the larger share.
    share : float
        ``priority_share``: the larger id may use ``½ + share`` of each gap (0: halves).

    Returns
    -------
    normals : ndarray, shape (M, 2 N + 1, d)
    b : ndarray, shape (M, 2 N + 1)
    steps : ndarray of int, shape (2 N + 1,)
        ``k − 1`` of each row's sample ``p_k`` (``k = 1 … N + 1``), as the other keep-out rows.
    """
    M, S2, d = others.shape
    N = S2 - 2
    rel = own - others
    fb = np.zeros((M, 1, d))
    fb[:, 0, 0] = 1.0 if order is None else order
    n_seg, _ = segment_normals(rel, fb)  # (M, N + 1, d)
    seg, smp = row_layout(N)
    n = n_seg[:, seg]
    s = _dot(n, rel[:, smp])
    Dp = (np.asarray(distance, float) + bend)[:, None]
    if share and order is not None:
        w = np.clip(0.5 + share * np.asarray(order, float), 0.0, 1.0)[:, None]
    else:
        w = np.full((M, 1), 0.5)
    b = _dot(n, others[:, smp]) + Dp + (1.0 - w) * (s - Dp)
    return n, b, smp - 1


def _closest_on_chords(a: Array, step: Array, dist: Any) -> Array:
    """The parameter ``s ∈ [0, 1]`` of the point of each chord ``a + s step`` closest to a convex set.

    ``dist`` maps points (..., 2) to their distance from the set (convex in ``s``): golden-section
    search, to ~1e-12 of the chord.
    """
    lo = np.zeros(a.shape[:-1])
    hi = np.ones(a.shape[:-1])
    g = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = hi - g * (hi - lo), lo + g * (hi - lo)
    fc, fd = dist(a + c[..., None] * step), dist(a + d[..., None] * step)
    for _ in range(60):
        left = fc < fd
        hi = np.where(left, d, hi)
        lo = np.where(left, lo, c)
        c2, d2 = hi - g * (hi - lo), lo + g * (hi - lo)
        fc, fd = dist(a + c2[..., None] * step), dist(a + d2[..., None] * step)
        c, d = c2, d2
    s = 0.5 * (lo + hi)
    # the ends themselves, where the minimum sits on one (the search only approaches it)
    f0, f1, fs = dist(a), dist(a + step), dist(a + s[..., None] * step)
    s = np.where(f0 <= np.minimum(fs, f1), 0.0, np.where(f1 <= fs, 1.0, s))
    return s


def obstacle_corridor_rows(
    own: Array, obstacles: Sequence[Any], clearance: float, rotation: float, sensing_radius: float
) -> tuple[Array, Array, NDArray[np.intp]]:
    """Corridor half-planes ``nᵀ p_k ≥ b`` of one vehicle against static convex obstacles.

    For each obstacle within ``sensing_radius`` of the plan's sample 0 and each segment of the
    vehicle's previous plan ``own`` (samples ``0 … N + 1``), the plane through the chord's point
    closest to the obstacle, normal to the direction from the obstacle's closest point ``o``
    (``n = (x − o)/‖x − o‖``), at the obstacle's support ``h(n)`` plus ``clearance`` (the
    vehicle's radius, the margin and its own bend from the chord). Every point ``y`` of a
    chord at least ``c`` from the obstacle has ``nᵀ y − h(n) ≥ ‖x − o‖ ≥ c``, so the shifted
    previous plan satisfies the new rows. The normal is turned by ``rotation`` (so a vehicle
    heading straight at an obstacle slides around it), or by a half, a quarter of it or not
    at all: the largest turn with which both ends of the previous chord still satisfy the row.

    Parameters
    ----------
    own : ndarray, shape (N + 2, d)
    obstacles : sequence of flotilla.world.Circle or Box
    clearance : float
        ``r_i + margin + bend``, m.
    rotation : float
        rad, about z.
    sensing_radius : float
        m.

    Returns
    -------
    normals : ndarray, shape (R, d)
    b : ndarray, shape (R,)
    steps : ndarray of int, shape (R,)
        ``k − 1`` of each row's sample.
    """
    N = own.shape[0] - 2
    d = own.shape[1]
    seg, smp = row_layout(N)
    normals, bs, steps = [], [], []
    a, step = own[:-1, :2], own[1:, :2] - own[:-1, :2]
    for ob in obstacles:
        if float(ob.distance(own[0, :2])) > sensing_radius:
            continue
        s = _closest_on_chords(a, step, lambda x, ob=ob: np.maximum(ob.distance(x), 0.0))
        x = a + s[:, None] * step
        o = ob.closest_point(x)
        n0, _ = _unit_rows(x - o, x - np.asarray(ob.center, float))
        best_n, best_b = np.zeros_like(n0), np.zeros(n0.shape[0])
        ok_all = np.zeros(n0.shape[0], dtype=bool)
        for frac in (1.0, 0.5, 0.25, 0.0):
            n = _turn(n0, frac * rotation)
            b = _support(ob, n) + clearance
            ends_ok = np.minimum(_dot(n, own[:-1, :2]), _dot(n, own[1:, :2])) - b >= -1e-9
            take = ~ok_all & (ends_ok | (frac == 0.0))
            best_n[take], best_b[take] = n[take], b[take]
            ok_all |= take
        full = np.zeros((seg.shape[0], d))
        full[:, :2] = best_n[seg]
        normals.append(full)
        bs.append(best_b[seg])
        steps.append(smp - 1)
    if not normals:
        return np.zeros((0, d)), np.zeros(0), np.zeros(0, dtype=np.intp)
    return np.vstack(normals), np.concatenate(bs), np.concatenate(steps).astype(np.intp)


def _unit_rows(v: Array, fallback: Array) -> tuple[Array, Array]:
    g = np.sqrt(_dot(v, v))
    fb_g = np.sqrt(_dot(fallback, fallback))
    small = g < 1e-9
    u = np.where(small[:, None], fallback / np.maximum(fb_g, 1e-12)[:, None], v / np.where(small, 1.0, g)[:, None])
    return u, g


def _turn(n: Array, angle: float) -> Array:
    if not angle:
        return n
    c, s = math.cos(angle), math.sin(angle)
    return np.column_stack([c * n[:, 0] - s * n[:, 1], s * n[:, 0] + c * n[:, 1]])


def _support(ob: Any, n: Array) -> Array:
    """``h(n) = max over the obstacle of nᵀ o``."""
    centre = np.asarray(ob.center, float)
    if hasattr(ob, "radius"):
        return n @ centre + float(ob.radius)
    return n @ centre + 0.5 * np.abs(n) @ np.asarray(ob.size, float)


def live_corridor_rows(
    own: Array,
    others: Array,
    distance: Array,
    bend: float,
    deviation: Array | None,
    order: Array | None = None,
    share: float = 0.0,
) -> tuple[NDArray[np.intp], Array, Array, NDArray[np.intp], Array]:
    """:func:`corridor_rows` of ``M`` pairs, only the rows the new plan can reach.

    A row's margin on the vehicle's previous plan is ``w_i (s_e − D')``; a plan that moves at
    most ``deviation[k − 1]`` from its previous one at sample ``k`` cannot violate a row whose
    margin is larger, so the row is left out (exactly: it cannot be active). The per-vehicle
    path and the fleet's arrays both call this (the same rows, the same bits).

    Parameters
    ----------
    own, others, distance, bend, order, share
        As :func:`corridor_rows`.
    deviation : ndarray, shape (M, N + 1), or None
        How far each pair's vehicle can move from its previous plan at samples ``1 … N + 1``
        (None: any distance, every row).

    Returns
    -------
    pair : ndarray of int, shape (R,)
        The pair of each row (non-decreasing; within a pair, in the order of :func:`row_layout`).
    normals : ndarray, shape (R, d)
    b : ndarray, shape (R,)
    steps : ndarray of int, shape (R,)
    rank : ndarray, shape (M,)
        Each pair's least margin over its rows (``inf``: no row).
    """
    M, S2, d = others.shape
    N = S2 - 2
    rel = own - others
    fb = np.zeros((M, 1, d))
    fb[:, 0, 0] = 1.0 if order is None else order
    n_seg, _ = segment_normals(rel, fb)  # (M, N + 1, d)
    seg, smp = row_layout(N)
    # per segment its two ends, then laid out as the rows (segment 0: its far end only)
    s_lo = _dot(n_seg, rel[:, :-1])  # end k of segment k
    s_hi = _dot(n_seg, rel[:, 1:])  # end k + 1
    s = np.empty((M, seg.shape[0]))
    s[:, 0] = s_hi[:, 0]
    s[:, 1::2] = s_lo[:, 1:]
    s[:, 2::2] = s_hi[:, 1:]
    Dp = (np.asarray(distance, float) + bend)[:, None]
    if share and order is not None:
        w = np.clip(0.5 + share * np.asarray(order, float), 0.0, 1.0)[:, None]
    else:
        w = np.full((M, 1), 0.5)
    margin = w * (s - Dp)
    live = np.ones(margin.shape, dtype=bool) if deviation is None else margin <= deviation[:, smp - 1]
    rank = np.where(live, margin, np.inf).min(axis=1) if seg.size else np.full(M, np.inf)
    flat = np.flatnonzero(live)  # row-major: pair by pair, each pair's rows in order
    R = seg.shape[0]
    pm = flat // R
    rr = flat - pm * R
    sg, sp = seg[rr], smp[rr]
    n = n_seg.reshape(-1, d)[pm * (N + 1) + sg]
    sv = s.reshape(-1)[flat]
    Dr = Dp[:, 0][pm]
    b = _dot(n, others.reshape(-1, d)[pm * (N + 2) + sp]) + Dr + (1.0 - w[:, 0][pm]) * (sv - Dr)
    return pm.astype(np.intp), n, b, (sp - 1).astype(np.intp), rank


def corridor_margin(normals: Array, b: Array, steps: NDArray[np.intp], plan: Array) -> Array:
    """``nᵀ p_k − b`` of rows on a plan ``p`` (samples ``1 … N + 1``): ≥ 0 where the plan satisfies them.

    Parameters
    ----------
    normals : ndarray, shape (..., R, d)
    b : ndarray, shape (..., R)
    steps : ndarray of int, shape (R,)
    plan : ndarray, shape (..., N + 1, d)
    """
    return _dot(normals, plan[..., steps, :]) - b


def stop_gain(Az: Array, Bu: Array, velocity: NDArray[np.intp] | list[int]) -> Array:
    """``K`` with ``u = K z`` bringing the velocities to zero over one interval: ``[Az z + Bu K z]_v = 0``.

    For a double integrator ``K z = −v/δ``; a model without velocity states (a single
    integrator) stops with zero input (``K = 0``).

    Raises
    ------
    ValueError
        The velocities cannot all be stopped in one interval.
    """
    vel = np.asarray(velocity, dtype=np.intp)
    if vel.size == 0:
        return np.zeros((Bu.shape[1], Az.shape[0]))
    Bv, Av = Bu[vel], Az[vel]
    K = -np.linalg.pinv(Bv) @ Av
    if not np.allclose(Bv @ K, -Av, atol=1e-9):
        raise ValueError("corridor keep-out needs a model that can stop within one update period")
    return np.asarray(K, float)


def terminal_rows(KU: Array, Kq: Array, q: Array, u_max: float | None) -> tuple[Array, Array]:
    """Rows ``A U ≥ lower`` that keep the stop input ``K z_N = KU U + Kq q`` within ``±u_max``.

    Parameters
    ----------
    KU : ndarray, shape (m, n_u N)
    Kq : ndarray, shape (m, n_q)
    q : ndarray, shape (n_q,) or (V, n_q)
    u_max : float, optional
        No rows without a bound (any velocity stops in one interval).

    Returns
    -------
    A : ndarray, shape (2 m, n_u N)
    lower : ndarray, shape (2 m,) or (V, 2 m)
    """
    if u_max is None:
        return np.zeros((0, KU.shape[1])), np.zeros((*q.shape[:-1], 0))
    c = q @ Kq.T
    A = np.vstack([KU, -KU])
    lower = np.concatenate([-u_max - c, -u_max + c], axis=-1)
    return A, lower


def rest_box_rows(box: Array, step: int) -> tuple[Array, Array, NDArray[np.intp]]:
    """Half-planes ``nᵀ p ≥ b`` that keep the rest point (the sample after the stop input) in a box.

    The state limits (:mod:`flotilla.control.mpc.state_limits`) keep samples ``1 … N`` in the
    workspace shrunk by the bend, ``box``; the shifted plan's sample ``N`` is the old rest point,
    so that one is kept in the same box too (the corridors' recursive feasibility with a workspace).

    Parameters
    ----------
    box : ndarray, shape (d, 2)
        ``[lo, hi]`` per axis.
    step : int
        The rest point's index among the rows' samples.

    Returns
    -------
    normals : ndarray, shape (2 d, d)
    b : ndarray, shape (2 d,)
    steps : ndarray of int, shape (2 d,)
    """
    d = box.shape[0]
    eye = np.eye(d)
    return np.vstack([eye, -eye]), np.concatenate([box[:, 0], -box[:, 1]]), np.full(2 * d, step, dtype=np.intp)


def _dot(a: Array, b: Array) -> Array:
    out = a[..., 0] * b[..., 0]
    for i in range(1, a.shape[-1]):
        out = out + a[..., i] * b[..., i]
    return out


__all__ = [
    "bend_margin",
    "corridor_margin",
    "corridor_rows",
    "live_corridor_rows",
    "obstacle_corridor_rows",
    "rest_box_rows",
    "row_layout",
    "segment_normals",
    "stop_gain",
    "terminal_rows",
]
