"""Metrics of a formation as a whole: place errors along the tree, string gain, collisions.

- ``place_error_*``: each follower against its place relative to its root leader.
  The desired ``q_i − q_root`` is the sum of the desired offsets along the path to
  the root, so the place error is the sum of the link (per-pair) errors along the
  path: what a user means by "the formation holds".
- ``string_gain``: how link errors grow along the tree, measured on the error a
  follower inherits. Per follower, the peak (and ℓ2) norm of its link error up to its
  own first offset step (``meta["offset_steps"]``: a phase that changes the follower's
  own offset makes an error that is its own, not passed down the chain; what its
  followers get from that step still counts), divided by ``|e_i(0)| + median_j |e_j(0)|``
  (so that a follower's own initial error, e.g. the jitter of a generated fleet,
  does not count as amplification); the gain is ``exp(b)`` with ``b`` the
  least-squares slope of the logarithm of that ratio against the depth in the tree,
  over the depths the leader's motion can reach during the run (one link per
  update). ``> 1`` means errors grow along the chain (string instability).
  ``string_growth = string_gain ** (depth range)`` is the fitted growth from the
  first followers to the last; :mod:`flotilla.warn` warns when ``string_gain > 1`` and
  ``string_growth > GROWTH_WARN`` (a fit over jittered fleets has noise).
- ``link_spacing``: the median desired distance of a follower from its leader (m), from
  the final state and link error (``q_i − q_j − e_i``). ``flotilla run`` warns when
  ``place_error_final`` exceeds it: the formation ended off its places by more than
  its own spacing (it drifted as a whole, or did not converge), which a string gain
  of at most 1 does not reveal (a bidirectional chain can end 60 m off with gain 0.97).
- ``collisions`` / ``min_pair_distance``: pairs of vehicles closer than the sum of
  their radii (counted once per pair over the run, a KD-tree at each log time, only
  when some pair comes within twice the largest radius) and the smallest centre
  distance (:func:`flotilla.pairs.min_pair_distance`); never over all pairs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flotilla.pairs import min_pair_distance
from flotilla.sim.result import Result


def tree_order(r: Result) -> tuple[list[int], list[int], list[int]]:
    """Followers in an order in which every leader comes before its followers.

    A follower of a leader that is not a vehicle of the run (a virtual leader) is
    at depth 1 with no parent.

    Returns
    -------
    order : list of int
        Vehicle indices of followers, leaders first.
    parent : list of int
        Index of each vehicle's leader (−1 for roots and followers of a virtual leader).
    depth : list of int
        Edges to the root (0 for roots).
    """
    index = {v: k for k, v in enumerate(r.vehicles)}
    V = len(r.vehicles)
    parent = [-1] * V
    follower = [False] * V
    for f, j in r.meta.get("pairs", []):
        if f in index:
            follower[index[f]] = True
            parent[index[f]] = index.get(j, -1)
    depth = [-1] * V
    order: list[int] = []
    for v in range(V):
        path = []
        j = v
        while j >= 0 and depth[j] < 0:
            path.append(j)
            j = parent[j]
        d = -1 if j < 0 else depth[j]
        for u in reversed(path):
            d = d + 1 if (d >= 0 or not follower[u]) else 1
            depth[u] = d
            if follower[u]:
                order.append(u)
    return order, parent, depth


def place_errors(r: Result) -> np.ndarray:
    """Per log time and follower, ‖q_i − q_root − D_i‖ (m), in the order of ``meta["pairs"]``.

    Returns
    -------
    ndarray, shape (T, n_pairs)
    """
    order, parent, _ = tree_order(r)
    pos = list(r.position_indices)
    T = len(r.times)
    link = r.errors[:, :, pos]
    place = np.zeros_like(link)
    for u in order:  # leaders first: compose along the tree
        p = parent[u]
        place[:, u] = link[:, u] + place[:, p] if p >= 0 else link[:, u]
    index = {v: k for k, v in enumerate(r.vehicles)}
    followers = [index[f] for f, _ in r.meta.get("pairs", []) if f in index]
    if not followers:
        return np.zeros((T, 0))
    e = place[:, followers]
    return np.sqrt((e * e).sum(axis=2))


def string_gain(r: Result) -> dict[str, Any]:
    """``string_gain`` (peak), ``string_gain_l2`` and ``string_growth`` (see the module docstring)."""
    order, _, depth = tree_order(r)
    none = {"string_gain": None, "string_gain_l2": None, "string_growth": None}
    if len(order) < 2:
        return none
    pos = list(r.position_indices)
    e = r.errors[:, order][:, :, pos]
    norm = np.sqrt((e * e).sum(axis=2))
    t = np.asarray(r.times, float)
    # each follower up to its own first offset step: what comes after is its own error
    steps = r.meta.get("offset_steps") or {}
    first = [min(steps.get(r.vehicles[u]) or [np.inf]) for u in order]
    inside = t[:, None] < np.asarray(first, float)[None, :]  # (T, followers)
    kept = inside.sum(axis=0) >= 2
    if not kept.any():
        return none
    masked = np.where(inside, norm, 0.0)
    peak = masked.max(axis=0)
    dt = np.diff(t)
    if dt.size:
        l2 = np.sqrt((dt[:, None] * masked[:-1] ** 2 * inside[1:]).sum(axis=0))
        last = np.asarray([t[inside[:, k]].max() if inside[:, k].any() else t[0] for k in range(len(order))])
        span = np.sqrt(np.maximum(last - t[0], 1e-12))
    else:
        l2, span = peak, np.ones(len(order))
    d = np.asarray([depth[u] for u in order], float)
    e0 = norm[0]
    m0 = float(np.median(e0))
    scale = e0 + (m0 if m0 > 0 else 1.0)
    reach = max(2, len(r.update_times))
    keep = (d <= reach) & kept
    if not keep.any():
        return none
    out: dict[str, Any] = {}
    for name, values in (("string_gain", peak / scale), ("string_gain_l2", l2 / (scale * span))):
        out[name] = _fit_gain(d[keep], values[keep])
    g = out["string_gain"]
    dmax = float(np.ptp(d[keep]))
    out["string_growth"] = None if g is None else float(g**dmax)
    return out


def _fit_gain(depth: np.ndarray, values: np.ndarray) -> float | None:
    """``exp`` of the least-squares slope of ``log(values)`` against depth."""
    if np.ptp(depth) == 0:
        return None
    floor = max(float(values.max()) * 1e-12, 1e-300)
    y = np.log(np.maximum(values, floor))
    x = depth - depth.mean()
    b = float((x * (y - y.mean())).sum() / (x * x).sum())
    return float(np.exp(b))


def pair_distances(r: Result, radii: list[float] | None = None) -> dict[str, Any]:
    """``min_pair_distance`` (m, centres) and ``collisions`` (pairs closer than r_i + r_j)."""

    pos = list(r.position_indices)
    P = r.states[:, :, pos]
    V = P.shape[1]
    if V < 2:
        return {"min_pair_distance": None, "collisions": 0}
    rad = np.asarray(radii if radii is not None else r.meta.get("radii", [0.0] * V), float)
    if rad.shape != (V,):
        rad = np.full(V, float(rad.ravel()[0]) if rad.size else 0.0)
    finite = np.all(np.isfinite(P), axis=(1, 2))
    dmin = min_pair_distance(P[finite]) if finite.any() else None
    reach = 2.0 * float(rad.max())
    hit: set[tuple[int, int]] = set()
    if reach > 0 and dmin is not None and dmin < reach:  # else no pair can touch
        from scipy.spatial import cKDTree  # not at import: agents and the plant import metrics

        for k in np.flatnonzero(finite):
            pts = P[k]
            pairs = cKDTree(pts).query_pairs(reach, output_type="ndarray")
            if pairs.size:
                dd = np.sqrt(((pts[pairs[:, 0]] - pts[pairs[:, 1]]) ** 2).sum(axis=1))
                close = pairs[dd < rad[pairs[:, 0]] + rad[pairs[:, 1]]]
                hit.update(map(tuple, close.tolist()))
    return {"min_pair_distance": dmin, "collisions": len(hit)}


def link_spacing(r: Result) -> float | None:
    """Median desired distance of a follower from its leader at the end of the run (m).

    The desired relative position is ``q_i − q_j − e_i`` (the link error ``e_i`` of
    ``Result.errors``); followers of a virtual leader are left out. None without such links.
    """
    _, parent, _ = tree_order(r)
    index = {v: k for k, v in enumerate(r.vehicles)}
    rows = [(index[f], parent[index[f]]) for f, _ in r.meta.get("pairs", []) if f in index]
    rows = [(i, j) for i, j in rows if j >= 0]
    if not rows or len(r.times) == 0:
        return None
    pos = list(r.position_indices)
    i, j = np.array(rows).T
    q = r.states[-1][:, pos]
    d = q[i] - q[j] - r.errors[-1][i][:, pos]
    dist = np.sqrt((d * d).sum(axis=1))
    dist = dist[np.isfinite(dist)]
    return float(np.median(dist)) if dist.size else None


def formation_metrics(r: Result) -> dict[str, Any]:
    """Place errors and string gain of a run with a leader-follower formation."""
    out: dict[str, Any] = {}
    if r.meta.get("pairs"):
        pe = place_errors(r)
        out["place_error_final"] = float(pe[-1].max()) if pe.size else 0.0
        out["place_error_rms"] = float(np.sqrt(np.mean(pe**2))) if pe.size else 0.0
        out["place_error_max"] = float(pe.max()) if pe.size else 0.0
        out["link_spacing"] = link_spacing(r)
        out.update(string_gain(r))
    return out  # collisions and min_pair_distance: flotilla.collisions, flotilla.pairs


def head_tail_peaks(r: Result, k: int = 10) -> tuple[float, float]:
    """Largest peak place error (m) among the first ``k`` and among the last ``k`` followers.

    Followers are taken in the order of ``meta["pairs"]`` (breadth first in a generated fleet).
    """
    pe = place_errors(r)
    if pe.shape[1] == 0:
        return 0.0, 0.0
    peak = pe.max(axis=0)
    return float(peak[:k].max()), float(peak[-k:].max())
