"""One vehicle's keep-out rows, built from what it knows at an update: :class:`Avoider`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flotilla.control.base import Inbox
from flotilla.control.keepout.corridors import (
    bend_margin,
    live_corridor_rows,
    obstacle_corridor_rows,
)
from flotilla.control.keepout.geometry import (
    dot_last,
    keepout_rows,
    nearest_within,
    obstacle_rows,
    pair_factor,
    polygon_faces,
)
from flotilla.control.keepout.messages import predicted_path
from flotilla.control.keepout.settings import AvoidanceSettings
from flotilla.models.base import Array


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
        #: computed for the whole fleet at once (:mod:`flotilla.control.keepout.fleet_rows`), used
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
                    # a row the own plan cannot reach within its deviation bound is inactive: drop it;
                    # keep the neighbours closest to a conflict (least slack), at most max_neighbors
                    slack = (n * own_prev[None]).sum(axis=-1) - b
                    live = slack <= (np.inf if deviation is None else deviation[None, :])
                    rank = np.where(live, slack, np.inf).min(axis=1)
                    keep = np.argsort(rank, kind="stable")[: s.max_neighbors]
                    keep = keep[np.isfinite(rank[keep])]
                    self.last_neighbors = tuple(names[sel[i]] for i in keep)
                    n, b, others, dist, live = n[keep], b[keep], others[keep], dist[keep], live[keep]
                    M = n.shape[0]
                    k_idx = np.tile(np.arange(N), M)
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
                    groups.append(np.repeat(np.arange(M), N)[use])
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
        out: tuple[Array, Array, NDArray[Any]]
        if not normals:
            out = np.zeros((0, self.d)), np.zeros(0), np.zeros(0, dtype=int)
        else:
            out = np.vstack(normals), np.concatenate(bs), np.concatenate(steps)
        #: the half-planes of the last update, ``(normals, b, steps)`` (for checks: tests/test_corridors.py)
        self.last_half_planes = out
        return (*out, nv, exact)


__all__ = [
    "Avoider",
]
