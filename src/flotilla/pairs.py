"""Closest pairs of a fleet in O(N log N) per log step (a KD-tree, or a sort in 1-D).

A small fleet (at most :data:`ALL_PAIRS_MAX` vehicles) is measured over every pair at once,
for blocks of log steps: a KD-tree per step costs a Python call per step, which dominates
long runs of a few vehicles (16,000 log steps of three robots).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray

#: fleets up to this size are measured pair by pair, in arrays over blocks of log steps
ALL_PAIRS_MAX = 48
#: elements of one block of pair differences, (steps × pairs × d)
BLOCK_ELEMENTS = 1 << 20


def pair_indices(V: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The pairs ``i < j`` of ``V`` vehicles, in ``np.triu_indices`` order."""
    i, j = np.triu_indices(V, 1)
    return i.astype(np.intp), j.astype(np.intp)


def pair_distance_blocks(
    P: NDArray[np.float64], i: NDArray[np.intp], j: NDArray[np.intp]
) -> Iterator[tuple[int, NDArray[np.float64]]]:
    """``‖P[t, i] − P[t, j]‖`` for blocks of log steps: ``(first step, (steps, pairs))``.

    The same arithmetic as a KD-tree's Euclidean distance (the squared differences summed
    over the axes in order, then the square root), so the two paths give the same numbers.
    """
    T, _, d = P.shape
    step = max(1, BLOCK_ELEMENTS // max(1, i.size * d))
    for t0 in range(0, T, step):
        diff = P[t0 : t0 + step, i] - P[t0 : t0 + step, j]
        yield t0, np.sqrt((diff * diff).sum(axis=2))


def nearest_distances(P: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance of each vehicle to its nearest other vehicle at one time.

    Parameters
    ----------
    P : ndarray, shape (V, d)
        Positions, m.

    Returns
    -------
    ndarray, shape (V,)
        ``inf`` for a fleet of one.
    """
    V, d = P.shape
    if V < 2:
        return np.full(V, np.inf)
    if d == 1:
        order = np.argsort(P[:, 0], kind="stable")
        gaps = np.diff(P[order, 0])
        near = np.empty(V)
        near[order] = np.minimum(np.r_[np.inf, gaps], np.r_[gaps, np.inf])
        return near
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(P).query(P, k=2)
    return np.asarray(dist[:, 1], float)


def min_pair_distance(P: NDArray[np.float64]) -> float | None:
    """Smallest distance between two vehicles over a trajectory.

    Parameters
    ----------
    P : ndarray, shape (T, V, d)
        Positions at each log time, m.

    Returns
    -------
    float or None
        None for a fleet of one.
    """
    T, V, d = P.shape
    if V < 2 or T == 0:
        return None
    if d == 1:  # every log step at once: the smallest gap between sorted positions
        return float(np.diff(np.sort(P[:, :, 0], axis=1), axis=1).min())
    if V <= ALL_PAIRS_MAX:
        i, j = pair_indices(V)
        return float(min(D.min() for _, D in pair_distance_blocks(P, i, j)))
    return float(min(nearest_distances(P[k]).min() for k in range(T)))


__all__ = ["ALL_PAIRS_MAX", "min_pair_distance", "nearest_distances", "pair_distance_blocks", "pair_indices"]
