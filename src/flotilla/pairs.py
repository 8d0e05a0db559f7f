"""Closest pairs of a fleet in O(N log N) per log step (a KD-tree, or a sort in 1-D)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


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
    return float(min(nearest_distances(P[k]).min() for k in range(T)))


__all__ = ["min_pair_distance", "nearest_distances"]
