"""The separating-plane rows of a whole fleet at once.

:meth:`flotilla.control.keepout.avoider.Avoider.half_planes` builds one vehicle's rows from its
inbox: its neighbours within the sensing radius, one separating plane per neighbour and
predicted step, the rows its plan cannot reach within the compatibility bound dropped, at
most ``max_neighbors`` neighbours (those closest to a conflict). :func:`fleet_rows`
does the same for every vehicle of a fleet in a few array operations over all candidate
pairs (found with one KD-tree), the same arithmetic as the per-vehicle path
(:func:`~flotilla.control.keepout.geometry.pair_keepout_rows`), so the rows are the same; the
:class:`~flotilla.control.drhc.fleet.AvoidingFleet` hands each vehicle its part (:meth:`FleetRows.parts`)
(:attr:`~flotilla.control.keepout.avoider.Avoider.pending`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flotilla.control.keepout.corridors import bend_margin, row_layout
from flotilla.control.keepout.geometry import dot_last, pair_factor, pair_keepout_rows
from flotilla.control.keepout.settings import AvoidanceSettings
from flotilla.models.base import Array

Part = tuple[Array, Array, NDArray[Any], NDArray[Any], tuple[str, ...]]


@dataclass(frozen=True)
class FleetRows:
    """The separating-plane rows of a whole fleet, flat, ordered by vehicle.

    Attributes
    ----------
    normals : ndarray, shape (R, d)
    b : ndarray, shape (R,)
    steps : ndarray of int, shape (R,)
        Step ``k − 1`` of each row.
    groups : ndarray of int, shape (R,)
        The row's neighbour among its vehicle's kept neighbours (its slack group).
    owner : ndarray of int, shape (R,)
        The vehicle of each row (non-decreasing; but the caller's ``tail`` rows, if any, after
        ``row_cut[-1]``: see :func:`fleet_rows`).
    row_cut : ndarray of int, shape (V + 1,)
        Vehicle ``v``'s rows are ``row_cut[v] : row_cut[v + 1]``.
    neighbors : ndarray of int, shape (K,)
        The kept neighbours (sender indices), vehicle by vehicle.
    neighbor_cut : ndarray of int, shape (V + 1,)
        Vehicle ``v``'s kept neighbours are ``neighbors[neighbor_cut[v] : neighbor_cut[v + 1]]``.
    """

    normals: Array
    b: Array
    steps: NDArray[np.intp]
    groups: NDArray[np.intp]
    owner: NDArray[np.intp]
    row_cut: NDArray[np.intp]
    neighbors: NDArray[np.intp]
    neighbor_cut: NDArray[np.intp]

    @property
    def neighbor_counts(self) -> NDArray[np.intp]:
        """How many neighbours each vehicle keeps rows against, shape (V,)."""
        return np.diff(self.neighbor_cut)

    def parts(self, senders: Sequence[str]) -> list[Part]:
        """The rows cut into one part per vehicle.

        Parameters
        ----------
        senders : sequence of str
            The senders the neighbour indices refer to.

        Returns
        -------
        list of (normals (R, d), b (R,), steps (R,), groups (R,), neighbours)
            Per vehicle, as :meth:`~flotilla.control.keepout.avoider.Avoider.half_planes` builds
            them (before its obstacle rows).
        """
        neigh = np.asarray(senders, dtype=object)[self.neighbors]
        cut, ncut = self.row_cut, self.neighbor_cut
        out: list[Part] = []
        for v in range(len(cut) - 1):
            a, e = cut[v], cut[v + 1]
            out.append(
                (self.normals[a:e], self.b[a:e], self.steps[a:e], self.groups[a:e], tuple(neigh[ncut[v] : ncut[v + 1]]))
            )
        return out


def fleet_rows(
    names: Sequence[str],
    radii: Array,
    own_now: Array,
    own_prev: Array,
    own_index: NDArray[Any],
    deviation: Array,
    senders: Sequence[str],
    sender_radii: Array,
    paths: Array,
    pairs: NDArray[Any],
    settings: AvoidanceSettings,
    dt: float,
    own_start: Array | None = None,
    near: Array | None = None,
    tail: int = 0,
    work: dict[str, Array] | None = None,
) -> FleetRows:
    """Every vehicle's rows against its neighbours' predictions, as flat arrays.

    Parameters
    ----------
    names : sequence of str, length V
        The vehicles.
    radii : ndarray, shape (V,)
    own_now : ndarray, shape (V, d)
        Each vehicle's position at the update.
    own_prev : ndarray, shape (V, N, d)
        Its previous prediction at steps 1..N.
    own_index : ndarray of int, shape (V,)
        Its own message among the senders (excluded from its neighbours; −1: none).
    deviation : ndarray, shape (V, N)
        How far its plan can move from the previous prediction (``inf``: any).
    senders : sequence of str, length S
    sender_radii : ndarray, shape (S,)
    paths : ndarray, shape (S, N + 1, d)
        Each sender's predicted positions at the update and steps 1..N.
    pairs : ndarray of int, shape (K, 2)
        Candidate (vehicle, sender) pairs (those within the sensing radius and more; the
        radius is checked here from the vehicle's position, as one vehicle does).
    settings : AvoidanceSettings
    dt : float
    own_start : ndarray, shape (V, d), optional
        Corridor mode: each vehicle's previous plan at ``t`` (its sample 0; default ``own_now``).
    near : ndarray, shape (K,), optional
        Each pair's distance ``‖own_now[i] − paths[j, 0]‖`` if the caller has it (the same
        arithmetic as here: :meth:`~flotilla.control.drhc.leaders.LeaderArrays.plan` measures it
        once for its deadlock rule and these rows).
    tail : int
        Rows to leave after the vehicles' rows in ``normals``, ``b``, ``steps``, ``groups`` and
        ``owner`` (uninitialized), for the caller's own rows: no copy of the others to append them.
    work : dict, optional
        Corridor mode: arrays to write the rows into, kept by the caller from update to update
        (grown here when short). A fleet's rows are megabytes, and a fresh array of them is
        page-faulted in at every update; the rows returned are views into these, valid until
        the next call with the same ``work``.

    Returns
    -------
    FleetRows
        Per vehicle the rows :meth:`~flotilla.control.keepout.avoider.Avoider.half_planes`
        builds (before its obstacle rows), in its order (then ``tail`` rows for the caller).
    """
    s = settings
    V = len(names)
    N, d = own_prev.shape[1], own_prev.shape[2]
    vi, sj = pairs[:, 0], pairs[:, 1]
    if near is None or near.shape[0] != vi.shape[0]:
        gap = own_now[vi] - paths[sj, 0]
        near = np.sqrt(dot_last(gap, gap))
    ok = (sj != own_index[vi]) & (near <= s.sensing_radius) & np.isfinite(sender_radii[sj])
    vi, sj, near = vi[ok], sj[ok], near[ok]
    vnames = np.asarray(names, dtype=object)
    snames = np.asarray(senders, dtype=object)
    order = np.where(vnames[vi] > snames[sj], 1.0, -1.0)
    if s.rotation:
        ang = s.rotation * np.array([pair_factor(a, b) for a, b in zip(vnames[vi], snames[sj], strict=True)])
    else:
        ang = np.zeros(vi.shape[0])
    dist = radii[vi] + sender_radii[sj] + s.margin
    if s.mode == "corridor":
        start = own_now if own_start is None else own_start
        own_full = np.concatenate([start[:, None], own_prev], axis=1)
        return _corridor_rows(V, d, vi, sj, near, own_full, paths, dist, deviation, order, s, dt, tail, work)
    prev = own_prev[vi]
    n, b = pair_keepout_rows(own_now[vi], prev, paths[sj, 0], paths[sj, 1:], dist, s, dt, order, ang)
    k_row = np.arange(N)
    slack = dot_last(n, prev) - b
    live = slack <= deviation[vi]
    R = k_row.shape[0]
    rank = np.where(live, slack, np.inf).min(axis=1) if N else np.full(vi.shape[0], np.inf)
    srt = np.lexsort((near, rank, vi))  # per vehicle: least slack first, then nearest
    vs = vi[srt]
    pos = np.arange(srt.shape[0]) - np.searchsorted(vs, vs, side="left")
    take = (pos < s.max_neighbors) & np.isfinite(rank[srt])
    keep, kpos = srt[take], pos[take]
    kv = vi[keep]
    nK = n[keep]
    bK = b[keep].copy()
    liveK = live[keep]
    bK[~liveK] = -np.inf
    use = liveK.reshape(-1)
    rows_of = np.repeat(kv, R)[use]
    cut = np.searchsorted(rows_of, np.arange(V + 1))
    normals, bs = nK.reshape(-1, d)[use], bK.reshape(-1)[use]
    steps, groups, owner = np.tile(k_row, keep.shape[0])[use], np.repeat(kpos, R)[use], rows_of
    if tail:  # (not the fleet's path: a copy)
        z = np.zeros(tail, dtype=np.intp)
        normals, bs = np.concatenate([normals, np.zeros((tail, d))]), np.concatenate([bs, np.zeros(tail)])
        steps, groups, owner = np.concatenate([steps, z]), np.concatenate([groups, z]), np.concatenate([owner, z])
    return FleetRows(normals, bs, steps, groups, owner, cut, sj[keep], np.searchsorted(kv, np.arange(V + 1)))


#: candidate pairs per chunk of :func:`_corridor_rows` (whole vehicles each): its temporaries
#: stay small (in cache, and reused by the allocator rather than page-faulted in afresh)
CHUNK = 2048


def _corridor_rows(
    V: int, d: int, vi: NDArray[np.intp], sj: NDArray[np.intp], near: Array, own_full: Array, paths: Array,
    dist: Array, deviation: Array, order: Array, s: AvoidanceSettings, dt: float, tail: int = 0,
    work: dict[str, Array] | None = None,
) -> FleetRows:
    """The corridor rows of the candidate pairs (every neighbour with a row it can reach is kept).

    The arithmetic of :func:`~flotilla.control.keepout.corridors.live_corridor_rows` (and its
    :func:`~flotilla.control.keepout.corridors.segment_normals`), element by element the same
    operations in the same order, so the same bits; laid out component by component (each a
    contiguous ``(pairs, samples)`` array), in chunks of :data:`CHUNK` pairs (whole vehicles:
    each vehicle's rows depend only on its own pairs), with the rows taken once, in their final
    order: vehicle by vehicle, neighbour by neighbour (least margin first, then nearest), each
    pair's rows in the order of :func:`~flotilla.control.keepout.corridors.row_layout`.
    """
    bend = bend_margin(s.u_max, dt, d, s.double_integrator)
    N = paths.shape[1] - 2
    seg, smp = row_layout(N)
    geo = _Geometry(
        [np.ascontiguousarray(own_full[:, :, c]) for c in range(d)],
        [np.ascontiguousarray(paths[:, :, c]) for c in range(d)],
        seg, smp, bend, s.priority_share,
    )
    dev = np.asarray(deviation)
    uniform = dev.shape[0] > 0 and (dev.strides[0] == 0 or bool((dev == dev[0]).all()))
    by = np.argsort(vi, kind="stable")  # vehicle by vehicle, each vehicle's pairs in their order
    vs = vi[by]
    M = vi.shape[0]
    bounds = np.unique(np.concatenate([np.searchsorted(vs, vs[np.arange(0, M, CHUNK)]), [M]])) if M else np.zeros(1, np.intp)
    # the outputs, written chunk by chunk (at most every row of every pair: only the pages written
    # are ever touched)
    R = seg.shape[0]
    work = {} if work is None else work
    size = M * R + tail
    normals = _scratch(work, "normals", size, np.float64, d)
    b = _scratch(work, "b", size, np.float64)
    steps = _scratch(work, "steps", size, np.intp)
    groups = _scratch(work, "groups", size, np.intp)
    owner = _scratch(work, "owner", size, np.intp)
    neighbors = _scratch(work, "neighbors", M, np.intp)
    kv = _scratch(work, "kv", M, np.intp)
    at = kept = 0
    for c0, c1 in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
        p = by[c0:c1]
        reach = dev[0, smp - 1][None, :] if uniform else dev[vi[p]][:, smp - 1]
        part = geo.rows(vi[p], sj[p], near[p], dist[p], order[p], reach)
        e = at + part[1].shape[0]
        normals[at:e], b[at:e], steps[at:e], groups[at:e], owner[at:e] = part[:5]
        ke = kept + part[5].shape[0]
        neighbors[kept:ke], kv[kept:ke] = part[5:]
        at, kept = e, ke
    kv = kv[:kept]
    e = at + tail
    return FleetRows(
        normals[:e], b[:e], steps[:e], groups[:e], owner[:e],
        np.searchsorted(owner[:at], np.arange(V + 1)),
        neighbors[:kept],
        np.searchsorted(kv, np.arange(V + 1)),
    )


@dataclass(frozen=True)
class _Geometry:
    """The previous plans by component, and what every chunk of :func:`_corridor_rows` shares."""

    own: list[Array]  # (V, N + 2) per component
    others: list[Array]  # (S, N + 2) per component
    seg: NDArray[np.intp]
    smp: NDArray[np.intp]
    bend: float
    share: float

    def rows(
        self, vi: NDArray[np.intp], sj: NDArray[np.intp], near: Array, dist: Array, order: Array, reach: Array,
    ) -> tuple[Array, Array, NDArray[np.intp], NDArray[np.intp], NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
        """One chunk's rows (normals, b, steps, groups, owner), its kept neighbours and their vehicles."""
        d = len(self.own)
        seg, smp = self.seg, self.smp
        M, S2 = vi.shape[0], self.own[0].shape[1]
        N = S2 - 2
        R = seg.shape[0]
        rel = [self.own[c][vi] - self.others[c][sj] for c in range(d)]  # p̄_i − p̂_j, (M, N + 2) each
        # segment_normals: each segment's chord, its point closest to the origin, the unit normal there
        a = [r[:, :-1] for r in rel]
        step = [r[:, 1:] - ac for r, ac in zip(rel, a, strict=True)]
        ss = _dot_c(step, step)
        pos = ss > 1e-18
        t = np.clip(-_dot_c(a, step) / np.where(pos, ss, 1.0), 0.0, 1.0)
        t = np.where(pos, t, 0.0)
        closest = [ac + t * sc for ac, sc in zip(a, step, strict=True)]
        g = np.sqrt(_dot_c(closest, closest))
        small = g < 1e-9
        gd = np.where(small, 1.0, g)
        n = [cc / gd for cc in closest]  # (M, N + 1) each
        if np.any(small):  # a chord through the origin: the id order's direction
            n = [np.where(small, order[:, None] if c == 0 else 0.0, n[c]) for c in range(d)]
        # live_corridor_rows: the margins on the previous plans, per row; the rows the plan can reach
        s_lo = _dot_c(n, a)
        s_hi = _dot_c(n, [r[:, 1:] for r in rel])
        sv = np.empty((M, R))
        sv[:, 0] = s_hi[:, 0]
        sv[:, 1::2] = s_lo[:, 1:]
        sv[:, 2::2] = s_hi[:, 1:]
        Dp = (np.asarray(dist, float) + self.bend)[:, None]
        if self.share:
            w = np.clip(0.5 + self.share * np.asarray(order, float), 0.0, 1.0)[:, None]
        else:
            w = np.full((M, 1), 0.5)
        margin = w * (sv - Dp)
        live = margin <= reach
        rank = np.where(live, margin, np.inf).min(axis=1) if R else np.full(M, np.inf)
        srt = _by_vehicle_rank_near(vi, rank, near)  # per vehicle: least margin first, then nearest
        kv = vi[srt]
        kpos = _rank_in_group(kv)
        # the live rows of the kept pairs, in the kept order (row-major: pair by pair, in its order)
        flat = np.flatnonzero(live[srt])
        ps = flat // R
        rr = flat - ps * R
        pm = srt[ps]
        sp = smp[rr]
        at = pm * (N + 1) + seg[rr]
        nr = [nc.reshape(-1).take(at) for nc in n]
        svr = sv.reshape(-1).take(pm * R + rr)
        Dr = Dp[:, 0].take(pm)
        other = sj.take(pm) * S2 + sp
        # (1 − w) of each row: ½ for all without a priority share (the same number, no gather)
        rest = (1.0 - w[:, 0].take(pm)) if self.share else 1.0 - 0.5
        b = _dot_c(nr, [oc.reshape(-1).take(other) for oc in self.others]) + Dr + rest * (svr - Dr)
        normals = np.stack(nr, axis=1) if nr[0].shape[0] else np.zeros((0, d))
        return normals, b, (sp - 1).astype(np.intp), kpos.take(ps), kv.take(ps), sj[srt], kv


def _scratch(work: dict[str, Array], name: str, n: int, dtype: Any, width: int = 0) -> NDArray[Any]:
    """``work[name]``'s first ``n`` rows (``width`` columns, 0: a vector), made or grown (with room) when short."""
    got = work.get(name)
    if got is None or got.shape[0] < n or got.dtype != dtype or (got.shape[1:] != ((width,) if width else ())):
        rows = int(1.25 * n) + 1024
        got = np.empty((rows, width) if width else rows, dtype=dtype)
        work[name] = got
    return got[:n]


def _by_vehicle_rank_near(vi: NDArray[np.intp], rank: Array, near: Array) -> NDArray[np.intp]:
    """``lexsort((near, rank, vi))`` without the pairs of infinite rank (no row): the same order.

    ``lexsort`` is a stable sort by each key in turn; here the same stable sorts, the last (by
    vehicle) of a narrow integer type, which NumPy sorts by radix.
    """
    keep = np.flatnonzero(np.isfinite(rank))
    o = keep[np.argsort(near[keep], kind="stable")]
    o = o[np.argsort(rank[o], kind="stable")]
    v = vi[o]
    if v.shape[0] and 0 <= int(v.min()) and int(v.max()) < 2**15:
        v = v.astype(np.int16)
    return o[np.argsort(v, kind="stable")]


def _rank_in_group(kv: NDArray[np.intp]) -> NDArray[np.intp]:
    """Each element's place among the equal ones before it in a sorted array (``i − searchsorted(kv, kv[i])``)."""
    n = kv.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.intp)
    starts = np.flatnonzero(np.concatenate([[True], kv[1:] != kv[:-1]])).astype(np.intp)
    sizes = np.diff(np.concatenate([starts, np.array([n], dtype=np.intp)]))
    out: NDArray[np.intp] = np.arange(n, dtype=np.intp) - np.repeat(starts, sizes)
    return out


def _dot_c(a: Sequence[Array], b: Sequence[Array]) -> Array:
    """``Σ_c a_c b_c`` over components given as separate arrays (the order of ``corridors._dot``)."""
    out = a[0] * b[0]
    for i in range(1, len(a)):
        out = out + a[i] * b[i]
    return out


__all__ = ["FleetRows", "fleet_rows"]
