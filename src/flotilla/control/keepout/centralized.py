"""Keep-out planes of a centralized (joint) plan: :class:`JointPlanes`, :func:`joint_half_planes`, :class:`JointAvoidance`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from flotilla.control.keepout.geometry import (
    chord_steps,
    obstacle_rows,
    sample_distance,
    unit_vectors,
)
from flotilla.control.keepout.rows import Rows
from flotilla.control.keepout.settings import AvoidanceSettings
from flotilla.models.base import Array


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
                nrm, _ = unit_vectors(x0[i] - x0[j], fb)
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
                nrm, _ = unit_vectors(diff, fb)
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


__all__ = [
    "JointAvoidance",
    "JointPlanes",
    "joint_half_planes",
]
