"""Keep-out metrics of a run: collisions, clearances, success, time to finish, deadlocks.

Everything is counted on the plant's log step (``Result.times``), not only at the
updates, so a collision between two samples counts. Vehicle ``i`` is a disc (a ball in
3-D) of radius ``meta["radii"][i]``; two vehicles collide when their centres are closer
than the sum of their radii, a vehicle hits an obstacle when its centre is closer to it
than its radius. Pairs are found with a :class:`scipy.spatial.cKDTree` per log step, so
a fleet of thousands costs ``O(T N log N)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from flotilla.models.base import Array
from flotilla.sim.result import Result
from flotilla.world import Box, Circle

#: a vehicle within this of its goal has arrived, m
GOAL_TOLERANCE = 0.1
#: slower than this, a vehicle is stopped, m/s
STOP_SPEED = 0.05
#: stopped short of its goal for longer than this is a deadlock, s
DEADLOCK_TIME = 5.0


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


def avoidance_metrics(r: Result) -> dict[str, Any]:
    """The keep-out metrics of a run (``meta["radii"]``, and ``meta["goals"]`` / ``meta["obstacles"]`` if any)."""
    radii = r.meta.get("radii")
    if radii is None:
        return {}
    rad = np.asarray(radii, float)
    P = r.states[:, :, list(r.position_indices)]
    vel = list(r.velocity_indices)
    Vel = r.states[:, :, vel] if vel else np.zeros((P.shape[0], P.shape[1], 0))
    pairs, psteps, vclear, _ = pair_contacts(P, rad)
    out: dict[str, Any] = {
        "vehicle_collisions": pairs,
        "vehicle_collision_steps": psteps,
        "min_vehicle_clearance": vclear if np.isfinite(vclear) else None,
    }
    obs = r.meta.get("obstacles") or []
    if obs:
        shapes = [
            Circle(np.asarray(o["center"], float), float(o["radius"]))
            if o["shape"] == "circle"
            else Box(np.asarray(o["center"], float), np.asarray(o["size"], float))
            for o in obs
        ]
        opairs, osteps, oclear = obstacle_contacts(P, rad, shapes)
        out.update(
            obstacle_collisions=opairs, obstacle_collision_steps=osteps, min_obstacle_clearance=oclear
        )
    goals = r.meta.get("goals")
    if goals is not None:
        G = np.asarray(goals, float)
        at_end, t_arr = arrival(P, G, r.times)
        stops = longest_stops(P, Vel, G, r.times)
        out.update(
            success=bool(at_end.all()),
            success_rate=float(at_end.mean()),
            time_to_finish=float(np.nanmax(t_arr)) if at_end.all() else None,
            deadlocks=int((stops > DEADLOCK_TIME + 1e-9).sum()),
            longest_stop=float(stops.max()) if stops.size else 0.0,
        )
    return out


__all__ = ["arrival", "avoidance_metrics", "deadlocks", "longest_stops", "obstacle_contacts", "pair_contacts"]
