"""Keep-out metrics of a run: collisions, clearances, success, time to finish, deadlocks, livelocks.

Everything is counted on the plant's log step (``Result.times``), not only at the
updates, so a collision between two samples counts. Vehicle ``i`` is a disc (a ball in
3-D) of radius ``meta["radii"][i]``; two vehicles collide when their centres are closer
than the sum of their radii, a vehicle hits an obstacle when its centre is closer to it
than its radius. Pairs are found with a :class:`scipy.spatial.cKDTree` per log step, so
a fleet of thousands costs ``O(T N log N)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import maximum_filter1d, minimum_filter1d
from scipy.spatial import cKDTree

from flotilla.models.base import Array
from flotilla.pairs import ALL_PAIRS_MAX, pair_distance_blocks, pair_indices
from flotilla.sim.result import Result
from flotilla.world import Box, Circle

#: a vehicle within this of its goal has arrived, m
GOAL_TOLERANCE = 0.1
#: slower than this, a vehicle is stopped, m/s
STOP_SPEED = 0.05
#: stopped short of its goal for longer than this is a deadlock, s
DEADLOCK_TIME = 5.0
#: a vehicle away from its goal that gets no closer to it than this within ``LIVELOCK_TIME`` s
#: is in a livelock, m (whatever its speed)
LIVELOCK_PROGRESS = 0.1
#: the window of the livelock test, s
LIVELOCK_TIME = 5.0


def pair_contacts(P: Array, radii: Array) -> tuple[int, int, float, Array]:
    """Vehicle-vehicle contacts over a trajectory.

    Parameters
    ----------
    P : ndarray, shape (T, V, d)
        Positions at the log steps, m.
    radii : ndarray, shape (V,)

    Returns
    -------
    pairs : int
        Distinct pairs that ever touch (distance < r_i + r_j).
    steps : int
        (pair, log step) contacts.
    min_clearance : float
        Smallest ``‖p_i − p_j‖ − r_i − r_j`` over the run (inf with one vehicle).
    closest : ndarray, shape (V,)
        Each vehicle's closest approach to any other (centre distance, inf if alone).
    """
    T, V, _ = P.shape
    reach = 2.0 * float(radii.max()) if V else 0.0
    touched: set[tuple[int, int]] = set()
    steps = 0
    clear = np.inf
    closest = np.full(V, np.inf)
    if V < 2:
        return 0, 0, float("inf"), closest
    if V <= ALL_PAIRS_MAX:
        return _pair_contacts_all_pairs(P, radii, reach)
    for k in range(T):
        tree = cKDTree(P[k])
        d, _ = tree.query(P[k], k=2)
        np.minimum(closest, d[:, 1], out=closest)
        ij = tree.query_pairs(reach, output_type="ndarray")
        if ij.size == 0:
            continue
        dist = np.sqrt(((P[k, ij[:, 0]] - P[k, ij[:, 1]]) ** 2).sum(axis=1))
        gap = dist - radii[ij[:, 0]] - radii[ij[:, 1]]
        clear = min(clear, float(gap.min()))
        hit = gap < 0
        if hit.any():
            steps += int(hit.sum())
            touched.update(map(tuple, ij[hit].tolist()))
    if not np.isfinite(clear):
        # nobody came within 2 r_max: the clearance is at least that minus the radii
        i = int(np.argmin(closest))
        clear = float(closest[i] - 2 * radii.max())
    return len(touched), steps, clear, closest


def _pair_contacts_all_pairs(P: Array, radii: Array, reach: float) -> tuple[int, int, float, Array]:
    """:func:`pair_contacts` of a small fleet: every pair at once over blocks of log steps.

    The same numbers as the KD-tree path: the clearance over the pairs within ``reach``
    (those ``query_pairs`` gives), each vehicle's closest approach over all the others.
    """
    V = P.shape[1]
    i, j = pair_indices(V)
    ri, rj = radii[i], radii[j]
    touched = np.zeros(i.size, bool)
    steps = 0
    clear = np.inf
    near = np.full(i.size, np.inf)  # each pair's closest approach
    for _, D in pair_distance_blocks(P, i, j):
        np.minimum(near, D.min(axis=0), out=near)
        gap = D - ri - rj  # in the KD-tree path's order, to the last bit
        within = D <= reach
        if within.any():
            clear = min(clear, float(gap[within].min()))
        hit = gap < 0
        steps += int(hit.sum())
        touched |= hit.any(axis=0)
    closest = np.full(V, np.inf)
    np.minimum.at(closest, i, near)
    np.minimum.at(closest, j, near)
    if not np.isfinite(clear):
        k = int(np.argmin(closest))
        clear = float(closest[k] - 2 * radii.max())
    return int(touched.sum()), steps, clear, closest


@dataclass(frozen=True)
class Approach:
    """Two vehicles at one log step: ``clearance = ‖p_i − p_j‖ − r_i − r_j`` (m, < 0 is a contact)."""

    step: int
    i: int
    j: int
    clearance: float


def approaches(P: Array, radii: Array, stride: int = 1) -> tuple[Approach | None, list[Approach]]:
    """Where the fleet came closest, and each touching pair's first contact.

    Parameters
    ----------
    P : ndarray, shape (T, V, d)
        Positions at the log steps, m.
    radii : ndarray, shape (V,)
    stride : int
        Look at every ``stride``-th log step only (the figures of a large fleet do; the
        metrics of :func:`pair_contacts` look at every step).

    Returns
    -------
    closest : Approach or None
        The pair and step of the smallest clearance (None with fewer than two vehicles).
    contacts : list of Approach
        Per pair that ever touches (clearance < 0), its first contact, in order of time.
    """
    T, V, _ = P.shape
    if V < 2 or T == 0:
        return None, []
    steps = np.arange(0, T, max(1, int(stride)))
    Q = P[steps]
    best = Approach(-1, -1, -1, math.inf)
    first: dict[tuple[int, int], Approach] = {}
    if V <= ALL_PAIRS_MAX:
        i, j = pair_indices(V)
        rr = radii[i] + radii[j]
        for t0, D in pair_distance_blocks(Q, i, j):
            gap = D - rr
            k0, p0 = divmod(int(np.argmin(gap)), gap.shape[1])
            if gap[k0, p0] < best.clearance:
                best = Approach(int(steps[t0 + k0]), int(i[p0]), int(j[p0]), float(gap[k0, p0]))
            for q in np.flatnonzero((gap < 0).any(axis=0)).tolist():
                if (int(i[q]), int(j[q])) not in first:
                    kq = int(np.argmax(gap[:, q] < 0))
                    first[int(i[q]), int(j[q])] = Approach(int(steps[t0 + kq]), int(i[q]), int(j[q]), float(gap[kq, q]))
    else:
        reach = 2.0 * float(radii.max())
        for k, step in enumerate(steps.tolist()):
            tree = cKDTree(Q[k])
            ij = tree.query_pairs(reach, output_type="ndarray")
            if ij.size == 0:
                d, nb = tree.query(Q[k], k=2)
                v = int(np.argmin(d[:, 1]))
                a, b = sorted((v, int(nb[v, 1])))
                gap0 = float(d[v, 1] - radii[a] - radii[b])
                if gap0 < best.clearance:
                    best = Approach(step, a, b, gap0)
                continue
            gap = np.sqrt(((Q[k, ij[:, 0]] - Q[k, ij[:, 1]]) ** 2).sum(axis=1)) - radii[ij[:, 0]] - radii[ij[:, 1]]
            p = int(np.argmin(gap))
            if gap[p] < best.clearance:
                best = Approach(step, int(ij[p, 0]), int(ij[p, 1]), float(gap[p]))
            for p in np.flatnonzero(gap < 0).tolist():
                key = (int(ij[p, 0]), int(ij[p, 1]))
                if key not in first:
                    first[key] = Approach(step, *key, float(gap[p]))
    return best, sorted(first.values(), key=lambda a: (a.step, a.i, a.j))


def obstacle_contacts(P: Array, radii: Array, obstacles: list[Any]) -> tuple[int, int, float]:
    """Vehicle-obstacle contacts: (vehicle, obstacle) pairs, contact steps, smallest clearance (m)."""
    if not obstacles:
        return 0, 0, float("inf")
    pairs = 0
    steps = 0
    clear = np.inf
    for ob in obstacles:
        g = ob.distance(P[:, :, :2]) - radii[None, :]
        clear = min(clear, float(g.min()))
        hit = g < 0
        steps += int(hit.sum())
        pairs += int(hit.any(axis=0).sum())
    return pairs, steps, clear


def arrival(P: Array, goals: Array, times: Array, tol: float = GOAL_TOLERANCE) -> tuple[Array, Array]:
    """Per vehicle: at the goal at the end, and the time from which it stays within ``tol`` (nan if never)."""
    err = np.sqrt(((P - goals[None]) ** 2).sum(axis=2))  # (T, V)
    inside = err <= tol
    at_end = inside[-1]
    # last time outside; arrival is the next log time
    out_rev = (~inside)[::-1]
    last_out = np.where(out_rev.any(axis=0), inside.shape[0] - 1 - out_rev.argmax(axis=0), -1)
    t_arr = np.full(P.shape[1], np.nan)
    ok = at_end
    idx = np.minimum(last_out + 1, len(times) - 1)
    t_arr[ok] = times[idx[ok]]
    return at_end, t_arr


def longest_stops(
    P: Array, V: Array, goals: Array, times: Array, tol: float = GOAL_TOLERANCE, speed: float = STOP_SPEED
) -> Array:
    """Per vehicle, the longest time it stayed stopped (speed < ``speed``) farther than ``tol`` from its goal, s.

    A stop lasts from its first log time to its last (a single stopped sample lasts 0 s), so a
    vehicle that keeps moving, however slowly above ``speed``, or that waits at its goal, has
    none. Returns shape (V,).
    """
    err = np.sqrt(((P - goals[None]) ** 2).sum(axis=2))
    spd = np.sqrt((V * V).sum(axis=2)) if V.size else np.zeros(err.shape)
    stuck = (err > tol) & (spd < speed)
    longest = np.zeros(P.shape[1])
    since = np.full(P.shape[1], np.nan)  # the start of the current stop
    for k in range(len(times)):
        since = np.where(stuck[k], np.where(np.isnan(since), times[k], since), np.nan)
        np.fmax(longest, times[k] - since, out=longest)
    return longest


def deadlocks(
    P: Array, V: Array, goals: Array, times: Array,
    tol: float = GOAL_TOLERANCE, speed: float = STOP_SPEED, duration: float = DEADLOCK_TIME,
) -> NDArray[np.bool_]:
    """Vehicles stopped (speed < ``speed``) farther than ``tol`` from their goal for more than ``duration`` s.

    Returns a boolean per vehicle (:func:`longest_stops` above ``duration``).
    """
    return longest_stops(P, V, goals, times, tol, speed) > duration + 1e-9


def livelocks(
    P: Array, goals: Array, times: Array, tol: float = GOAL_TOLERANCE,
    progress: float = LIVELOCK_PROGRESS, window: float = LIVELOCK_TIME,
) -> NDArray[np.bool_]:
    """Vehicles that once got no ``progress`` m closer to their goal within ``window`` s while away from it.

    Vehicle ``v`` is in a livelock when for some log time ``t`` the window ``[t, t + window]``
    lies in the run, the vehicle is farther than ``tol`` from its goal at every log time of
    it, and its smallest distance to the goal in it is more than ``dist(t) − progress``.
    Its speed does not matter: a vehicle that jitters or circles in place counts as one
    that stands (a deadlock is the special case of a stop, :func:`deadlocks`). The window's
    minimum is a running minimum filter (``scipy.ndimage``), so the cost is ``O(T V)``.

    Parameters
    ----------
    P : ndarray, shape (T, V, d)
        Positions at the log steps (evenly spaced in time), m.
    goals : ndarray, shape (V, d)
    times : ndarray, shape (T,)
    tol, progress, window : float
        m, m, s.

    Returns
    -------
    ndarray of bool, shape (V,)
    """
    T = P.shape[0]
    if T < 2:
        return np.zeros(P.shape[1], bool)
    dt = float(times[-1] - times[0]) / (T - 1)
    w = int(math.ceil(window / dt - 1e-9))  # the window spans w log steps (w + 1 log times)
    if w >= T:
        return np.zeros(P.shape[1], bool)
    err = np.sqrt(((P - goals[None]) ** 2).sum(axis=2))  # (T, V)
    # forward windows [k, k + w]: a centred filter of size w + 1 shifted by origin
    origin = -((w + 1) // 2)
    ahead_min = minimum_filter1d(err, w + 1, axis=0, origin=origin, mode="nearest")
    near = maximum_filter1d((err <= tol).astype(np.uint8), w + 1, axis=0, origin=origin, mode="nearest")
    start = slice(0, T - w)  # windows that end inside the run
    stuck = (near[start] == 0) & (ahead_min[start] > err[start] - progress)
    return np.asarray(stuck.any(axis=0))


def avoidance_metrics(r: Result) -> dict[str, Any]:
    """The keep-out metrics of a run (``meta["radii"]``, and ``meta["goals"]`` / ``meta["obstacles"]`` if any)."""
    radii = r.meta.get("radii")
    if radii is None:
        return {}
    P = r.states[:, :, list(r.position_indices)]
    vel = list(r.velocity_indices)
    Vel = r.states[:, :, vel] if vel else np.zeros((P.shape[0], P.shape[1], 0))
    obs = r.meta.get("obstacles") or []
    shapes = [
        Circle(np.asarray(o["center"], float), float(o["radius"]))
        if o["shape"] == "circle"
        else Box(np.asarray(o["center"], float), np.asarray(o["size"], float))
        for o in obs
    ]
    goals = r.meta.get("goals")
    return trajectory_metrics(r.times, P, Vel, np.asarray(radii, float), goals, shapes)


def trajectory_metrics(
    times: Array, P: Array, Vel: Array, radii: Array, goals: Any = None, obstacles: list[Any] | None = None
) -> dict[str, Any]:
    """The keep-out metrics of a trajectory (any source: a flotilla run, a peer such as ORCA).

    Parameters
    ----------
    times : ndarray, shape (T,)
        Log times (evenly spaced), s.
    P, Vel : ndarray, shape (T, V, d)
        Positions and velocities (``Vel`` may have 0 columns: every vehicle counts as stopped).
    radii : ndarray, shape (V,)
    goals : array-like, shape (V, d), optional
        With goals: ``success``, ``success_rate``, ``unfinished``, ``time_to_finish``,
        ``deadlocks``, ``longest_stop``, ``livelocks``.
    obstacles : list of Circle or Box, optional
    """
    rad = np.asarray(radii, float)
    pairs, psteps, vclear, _ = pair_contacts(P, rad)
    out: dict[str, Any] = {
        "vehicle_collisions": pairs,
        "vehicle_collision_steps": psteps,
        "min_vehicle_clearance": vclear if np.isfinite(vclear) else None,
    }
    if obstacles:
        opairs, osteps, oclear = obstacle_contacts(P, rad, obstacles)
        out.update(
            obstacle_collisions=opairs, obstacle_collision_steps=osteps, min_obstacle_clearance=oclear
        )
    if goals is not None:
        G = np.asarray(goals, float)
        at_end, t_arr = arrival(P, G, times)
        stops = longest_stops(P, Vel, G, times)
        out.update(
            success=bool(at_end.all()),
            success_rate=float(at_end.mean()),
            unfinished=int(at_end.size - np.count_nonzero(at_end)),
            time_to_finish=float(np.nanmax(t_arr)) if at_end.all() else None,
            deadlocks=int((stops > DEADLOCK_TIME + 1e-9).sum()),
            longest_stop=float(stops.max()) if stops.size else 0.0,
            livelocks=int(livelocks(P, G, times).sum()),
        )
    return out


__all__ = [
    "arrival",
    "avoidance_metrics",
    "deadlocks",
    "livelocks",
    "longest_stops",
    "obstacle_contacts",
    "pair_contacts",
    "trajectory_metrics",
]
