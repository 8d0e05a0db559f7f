"""Deadlock rules for vehicles that track their own goals: priority-based subgoals.

Corridors (:mod:`flotilla.control.keepout.corridors`) keep every vehicle safe whatever it aims
at, so a deadlock rule only has to change *where a vehicle aims*, never its rows. Two rules
are selectable with ``[controller.avoidance] deadlock``:

``"priority"`` (the default; after Park & Kim's priority-based goal planning in LSC, RA-L 2022)
    Every vehicle sends, with its plan, its distance to its own final goal and how long it had
    been stuck (slower than ``stuck_speed``, farther than ``goal_tolerance`` from its goal, with
    neighbours) when it sent it. As in LSC, a vehicle at its goal ranks below every vehicle that
    is not (:func:`higher_priority` orders them all: parked last, then by distance to the goal,
    ties by id; the same numbers for both, read from the messages). A vehicle parked at its goal
    with a *stuck* higher-priority neighbour within ``yield_reach`` makes way: for
    ``yield_time`` its goal is ``yield_distance`` to its right of the direction to that
    neighbour (LSC's right-hand direction, ``(p_j − p_i) × z``), then it returns. This is what
    the transition that never finished lacked (a vehicle jittering beside parked ones). A
    vehicle that is stuck itself yields by the right-hand rule below (a symmetric jam, a swap,
    turns into a roundabout). A vehicle that moves but gets no closer to its goal for
    ``IDLE_TIME`` counts as stuck for its neighbours (:func:`progress`). Moving vehicles keep
    right when held back, and at once when a conflict ahead is predicted (:func:`keep_right`,
    :func:`closing_ahead`). Making way among moving vehicles by distance to the goal, or
    stepping right of a higher-priority neighbour when stuck, jammed the straight swap (N = 40:
    5 and 16 vehicles stopped for more than 5 s, against 0 with the right-hand rule; measured in
    docs/avoidance.md) and is not used.
``"right_hand"`` (Zhou, Wang, Bandyopadhyay & Schwager, RA-L 2017; LSC's right-hand rule)
    A vehicle stuck for ``stuck_time`` yields with probability ``yield_share``: for
    ``yield_time`` its goal is ``yield_distance`` away, turned ``yield_angle`` from straight
    back (default to the right), as :meth:`~flotilla.control.keepout.deadlock.DeadlockRule.steer`
    always did. It needs no messages; everybody turning right makes jams circulate.

:func:`priority_yields` decides the first rule for many vehicles at once, from candidate
pairs: the per-vehicle path calls it with one vehicle's neighbours, the fleet's array path
with all pairs, the same arithmetic (so the same decisions).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flotilla.control.keepout.geometry import dot_last
from flotilla.models.base import Array


def goal_of(reference: Any) -> Array | None:
    """The final goal of a reference that comes to rest (its last waypoint), else None."""
    pos = getattr(reference, "positions", None)
    vel = getattr(reference, "final_velocity", None)
    if pos is None or vel is None or np.any(np.asarray(vel) != 0):
        return None
    return np.asarray(pos, float)[-1].copy()


def higher_priority(
    to_goal_a: Array, name_a: NDArray[Any], to_goal_b: Array, name_b: NDArray[Any], tolerance: float
) -> NDArray[np.bool_]:
    """Whether ``a`` has priority over ``b``, element by element (see the module).

    ``to_goal`` is the distance to the own goal (negative: no goal, never a priority).
    """
    at_a, at_b = to_goal_a <= tolerance, to_goal_b <= tolerance
    closer = (to_goal_a < to_goal_b) | ((to_goal_a == to_goal_b) & (name_a < name_b))
    return (to_goal_a >= 0) & (to_goal_b >= 0) & ((~at_a & at_b) | ((at_a == at_b) & closer))


def priority_yields(
    first: NDArray[np.intp],
    second: NDArray[np.intp],
    gap: Array,
    own_to_goal: Array,
    own_names: NDArray[Any],
    other_to_goal: Array,
    other_names: NDArray[Any],
    other_stuck: NDArray[np.bool_],
    reach: float | Array,
    tolerance: float,
    V: int,
) -> NDArray[np.intp]:
    """Which candidate pair makes each parked vehicle make way (the closest stuck one that outranks it), or −1.

    Parameters
    ----------
    first, second : ndarray of int, shape (K,)
        Candidate pairs: vehicle ``first[k]`` and neighbour ``second[k]``.
    gap : ndarray, shape (K,)
        Their distance, m.
    own_to_goal, own_names : ndarray, shape (V,)
        Each vehicle's distance to its goal (from its last message) and id.
    other_to_goal, other_names, other_stuck : ndarray, shape (S,)
        The neighbours' (from their messages).
    reach : float or ndarray, shape (K,)
        Neighbours farther than this do not count, m.
    tolerance : float
        At the goal within this, m.
    V : int

    Returns
    -------
    ndarray of int, shape (V,)
        Per vehicle the index ``k`` of the pair it yields to, −1 for none.
    """
    out = np.full(V, -1, dtype=np.intp)
    if first.size == 0:
        return out
    ok = (gap <= reach) & higher_priority(
        other_to_goal[second], other_names[second], own_to_goal[first], own_names[first], tolerance
    )
    ok &= other_stuck[second] & (own_to_goal[first] >= 0) & (own_to_goal[first] <= tolerance)
    k = np.flatnonzero(ok)
    if k.size == 0:
        return out
    kk = nearest_per_vehicle(k, first, second, gap)  # per vehicle: the closest
    out[first[kk]] = kk
    return out


def detour_aims(
    first: NDArray[np.intp],
    second: NDArray[np.intp],
    own: Array,
    goal: Array,
    other: Array,
    parked: NDArray[np.bool_],
    keepout: float | Array,
    V: int,
) -> Array:
    """Where each vehicle aims to pass the nearest parked neighbour on its way, or NaN (the priority rule).

    A neighbour parked at its goal ranks below every moving vehicle (:func:`higher_priority`), and
    corridors never push it: a vehicle whose straight line to its goal runs into it would stop in
    front of it. So a moving vehicle plans *around* it, as around an obstacle: of the parked
    neighbours ahead (``0 < s < min(‖g − p‖ + c, LOOKAHEAD × D)`` along the line, less than
    ``c = DETOUR × D`` from it, ``D`` the keep-out distance) the nearest gives a subgoal ``c`` beside
    it, on the side of the line away from it (its right when it sits on the line).

    Parameters
    ----------
    first, second : ndarray of int, shape (K,)
        Candidate pairs: vehicle ``first[k]`` and neighbour ``second[k]``.
    own, goal : ndarray, shape (V, d)
        Each vehicle's position and final goal.
    other : ndarray, shape (S, d)
        The neighbours' positions.
    parked : ndarray of bool, shape (S,)
        Which neighbours are at their goals (their messages).
    keepout : float or ndarray, shape (K,)
        ``D`` of each pair, m.
    V : int

    Returns
    -------
    ndarray, shape (V, d)
        The subgoal of each vehicle, NaN where none.
    """
    d = own.shape[1]
    out = np.full((V, d), np.nan)
    if first.size == 0:
        return out
    line = goal[first] - own[first]
    L = np.sqrt(dot_last(line, line))
    u = line / np.maximum(L, 1e-12)[:, None]
    rel = other[second] - own[first]
    s_ = dot_last(rel, u)
    off = rel - s_[:, None] * u
    e = np.sqrt(dot_last(off, off))
    D = np.asarray(keepout, float)
    c = DETOUR * D
    ok = parked[second] & (L > 1e-9) & (s_ > 0) & (s_ < np.minimum(L, LOOKAHEAD * D)) & (e < BLOCKS * D)
    k = np.flatnonzero(ok)
    if k.size == 0:
        return out
    kk = nearest_per_vehicle(k, first, second, s_)  # per vehicle: the nearest ahead
    side = np.where((e[kk] > 1e-9)[:, None], -off[kk] / np.maximum(e[kk], 1e-12)[:, None], right_of(u[kk]))
    cc = np.reshape(c if np.ndim(c) == 0 else c[kk], (-1, 1))
    # a subgoal that another parked neighbour blocks: the other side; both blocked: none
    Dk = np.broadcast_to(D, first.shape)
    park = np.flatnonzero(parked[second])
    for sign in (1.0, -1.0):
        aim = other[second[kk]] + sign * cc * side
        out[first[kk]] = aim
        gap = out[first[park]] - other[second[park]]
        hit = np.zeros(V, dtype=bool)
        hit[first[park[np.sqrt(dot_last(gap, gap)) < BLOCKS * Dk[park]]]] = True
        bad = hit[first[kk]]
        if not bad.any():
            return out
        if sign > 0:
            kk, side, cc = kk[bad], side[bad], cc[bad]
    out[first[kk]] = np.nan
    return out


def goal_speed(reference: Any) -> float | None:
    """The speed of a straight reference to a goal (two waypoints, then at rest), else None.

    Only those are sought from where the vehicle is (:func:`seek`): a route of several waypoints
    (e.g. the swap's rotary route) is a path to follow, on time, not a goal.
    """
    pos = getattr(reference, "positions", None)
    times = getattr(reference, "times", None)
    if pos is None or times is None or goal_of(reference) is None or len(times) != 2:
        return None
    step = np.diff(np.asarray(pos, float), axis=0)
    dt = float(times[1]) - float(times[0])
    return float(np.sqrt(dot_last(step, step))[0] / max(dt, 1e-12))


def seek(
    own: Array, target: Array, to_goal: Array, speed: Array, decel: float, hold: float, velocity: bool,
    lead: float | Array, turn: Array | None = None, brake: Array | None = None,
) -> tuple[Array, Array]:
    """The reference of a vehicle that seeks its goal from where it is (the priority rule's subgoal).

    A time-parameterized reference runs away from a vehicle that fell behind it, and once it has
    reached the goal it pulls the vehicle in with zero velocity, slowly; LSC's planners seek the
    (sub)goal instead. So: velocity reference toward ``target`` at
    ``v = min(speed, √(2 decel ‖g − p‖))`` (full speed, then the braking profile of ``decel`` into
    the goal), position reference ahead of the own position by ``v × lead`` (at most to the
    target; :func:`cruise_lead`); within ``hold`` of the goal, and within the distance where it
    must brake at the input bound (``brake``, :func:`braking_distance`), the goal itself, at
    rest. The controller propagates the reference over its horizon at the reference's velocity
    (``r_k = r_0 + k δ v``), so near the goal a reference with a velocity runs past it: a vehicle
    alone kept 0.99 m/s until 0.25 m from its goal, overshot it by 0.23 m and settled 1.8 s after
    the free flight (0.7 s with the goal at rest once it must brake). Holding the goal at rest
    over a fixed distance instead (where the profile is below ``speed``) left vehicles that had
    slowed in a crowd creeping near their goals (the controller's regulation to a point is slow
    for small errors); with the braking distance of the actual speed, a slow vehicle is still
    pulled in.

    Parameters
    ----------
    own, target : ndarray, shape (V, d)
    to_goal, speed : ndarray, shape (V,)
        Distance to the final goal, m, and the goal speed, m/s.
    decel : float
        m/s².
    hold : float
        m.
    velocity : bool
        The state has velocities.
    lead : float or ndarray, shape (V,)
        s (:func:`cruise_lead`).
    turn : ndarray, shape (V,), optional
        Turn the direction to the target this far to the right, rad (:func:`keep_right`).
    brake : ndarray, shape (V,), optional
        Where the target is the goal, the distance in which the vehicle must start braking
        (:func:`braking_distance`; ``-inf`` elsewhere), m: nearer, the goal at rest.

    Returns
    -------
    position, velocity : ndarray, shape (V, d)
    """
    way = target - own
    L = np.sqrt(dot_last(way, way))
    u = way / np.maximum(L, 1e-12)[:, None]
    if turn is not None:  # keep right: the direction turned clockwise by ``turn``
        u = np.cos(turn)[:, None] * u + np.sin(turn)[:, None] * right_of(u)
    v = seek_speed(speed, decel, to_goal)
    at = to_goal <= hold
    if brake is not None:  # the target is the goal and the vehicle must brake now: the goal at rest
        at = at | (to_goal <= brake)
    at = at[:, None]
    ahead = np.minimum(lead * v, L)[:, None]
    vel = np.where(at, 0.0, v[:, None] * u) if velocity else np.zeros_like(own)
    return np.where(at, target, own + ahead * u), vel


def braking_distance(own: Array, goal: Array, velocity: Array, u_max: float, dt: float) -> Array:
    """How far from its goal a vehicle must start braking at the input bound, m (``w² / (2 u_max) + w δ``).

    ``w`` is its speed toward the goal (0 when it moves away); ``w δ`` covers the update it
    takes to notice. Returns shape (V,).
    """
    way = goal - own
    L = np.sqrt(dot_last(way, way))
    w = np.maximum(dot_last(velocity, way) / np.maximum(L, 1e-12), 0.0)
    out: Array = w * w / (2.0 * u_max) + w * dt
    return out


def seek_speed(speed: Array, decel: float, to_goal: Array) -> Array:
    """The speed :func:`seek` asks for: ``min(speed, √(2 decel ‖g − p‖))``, m/s."""
    out: Array = np.minimum(speed, np.sqrt(2.0 * decel * to_goal))
    return out


def closing_ahead(
    first: NDArray[np.intp],
    second: NDArray[np.intp],
    own: Array,
    target: Array,
    wanted: Array,
    other: Array,
    other_next: Array,
    moving: NDArray[np.bool_],
    keepout: float | Array,
    dt: float,
    V: int,
) -> NDArray[np.bool_]:
    """Which vehicles would run into a moving neighbour ahead, going straight at their seek speed.

    The keep-right rule's anticipation: vehicle ``i`` going straight toward its target at its seek
    speed ``w u`` and neighbour ``j`` going on at the velocity of its message (its next predicted
    position minus its present one, over δ) come closest at ``t* = −rᵀc / ‖c‖²``
    (``r = p_j − p_i``, ``c = v_j − w u``); a conflict is ``0 < t* ≤ ANTICIPATE``, ``j`` ahead
    (``rᵀu > 0``), not parked at its goal, at most ``LOOK`` keep-out distances away, with a miss
    distance ``‖r + t* c‖`` below the keep-out distance ``D``: the velocity obstacle of ``j``
    truncated at ``ANTICIPATE`` contains the wanted velocity.

    Parameters
    ----------
    first, second : ndarray of int, shape (K,)
        Candidate pairs: vehicle ``first[k]`` and neighbour ``second[k]``.
    own, target : ndarray, shape (V, d)
        Each vehicle's position and the point it seeks.
    wanted : ndarray, shape (V,)
        Its seek speed, m/s.
    other, other_next : ndarray, shape (S, d)
        The neighbours' positions now and one update later (their messages).
    moving : ndarray of bool, shape (S,)
        Which neighbours are not parked at their goals.
    keepout : float or ndarray, shape (K,)
        ``D`` of each pair, m.
    dt : float
        δ, s.
    V : int

    Returns
    -------
    ndarray of bool, shape (V,)
    """
    out = np.zeros(V, dtype=bool)
    if first.size == 0:
        return out
    way = target[first] - own[first]
    L = np.sqrt(dot_last(way, way))
    u = way / np.maximum(L, 1e-12)[:, None]
    rel = other[second] - own[first]
    c = (other_next[second] - other[second]) / dt - wanted[first][:, None] * u
    cc = dot_last(c, c)
    ts = -dot_last(rel, c) / np.maximum(cc, 1e-12)
    miss = rel + np.minimum(ts, ANTICIPATE)[:, None] * c
    D = np.asarray(keepout, float)
    hit = (
        moving[second] & (L > 1e-9) & (ts > 0) & (ts <= ANTICIPATE) & (dot_last(rel, u) > 0)
        & (dot_last(rel, rel) <= (LOOK * D) ** 2) & (dot_last(miss, miss) < D * D)
    )
    out[first[hit]] = True
    return out


def progress(best: Array, idle: Array, to_goal: Array, tolerance: float, dt: float) -> tuple[Array, Array]:
    """The priority rule's progress timer: each vehicle's closest distance to its goal so far and how long since it got closer.

    A vehicle that is not stuck (it moves) can still get nowhere: it jitters or circles beside
    parked vehicles that leave it no way through, which they do not see, because they make way
    only for a *stuck* neighbour (random N = 100, seed 5: one vehicle at 0.4 m/s beside two
    parked ones 1.11 m apart, 2.3 m from its goal for 50 s). ``idle`` counts the time since the
    distance to the goal last fell ``PROGRESS`` below ``best``; at the goal it is 0. A vehicle
    idle for ``IDLE_TIME`` tells its neighbours that it is stuck (:func:`priority_yields`).

    Parameters
    ----------
    best, idle : ndarray, shape (V,)
        m (``inf``: none yet), s.
    to_goal : ndarray, shape (V,)
        m.
    tolerance : float
        At the goal within this, m.
    dt : float
        s.

    Returns
    -------
    best, idle : ndarray, shape (V,)
    """
    better = (to_goal < best - PROGRESS) | (to_goal <= tolerance)
    return np.where(better, to_goal, best), np.where(better, 0.0, idle + dt)


def keep_right(
    level: Array, own: Array, target: Array, velocity: Array, wanted: Array, crowded: NDArray[np.bool_], dt: float,
    to_goal: Array, keepout: float | Array, closing: NDArray[np.bool_] | None = None,
) -> tuple[Array, Array]:
    """The keep-right rule of the priority rule: each vehicle's new slow level and its turn, rad.

    A vehicle that neighbours hold back (with neighbours, its velocity toward its target below
    ``SLOW × wanted`` for longer than ``TURN_GRACE``) turns its seek direction to the right,
    by up to ``TURN`` over ``TURN_RAMP`` more seconds, and back as it gets going again (the
    level, in seconds, counts up while slowed, down otherwise). This is LSC's right-hand rule
    made gradual: two vehicles that meet head-on both keep right and pass; a crowd converging
    on one point (a swap) turns into a roundabout, where going round is progress toward the
    antipodal goal, instead of a jam where everybody waits.

    Parameters
    ----------
    level : ndarray, shape (V,)
        s.
    own, target, velocity : ndarray, shape (V, d)
    wanted : ndarray, shape (V,)
        The seek speed, m/s.
    crowded : ndarray of bool, shape (V,)
        With neighbours (rows at the last update).
    dt : float
        δ, s.
    to_goal : ndarray, shape (V,)
        Distance to the final goal, m: the turn fades out linearly within ``TURN_FADE`` keep-out
        distances of it (a vehicle about to arrive heads for its goal).
    keepout : float or ndarray, shape (V,)
        The keep-out distance ``2 r + margin``, m.
    closing : ndarray of bool, shape (V,), optional
        A conflict ahead is predicted (:func:`closing_ahead`): the vehicle counts as held back and
        skips the grace (its turn starts ramping now, before the crowd ahead stops it).
    """
    way = target - own
    L = np.sqrt(dot_last(way, way))
    toward = dot_last(velocity, way) / np.maximum(L, 1e-12)
    fade = np.clip(to_goal / (TURN_FADE * np.asarray(keepout, float)), 0.0, 1.0)
    before = TURN * np.clip((level - TURN_GRACE) / TURN_RAMP, 0.0, 1.0) * fade
    # held back: slower toward the target than a share of what the present turn leaves of the
    # seek speed (a vehicle that turned and runs free is not, and turns back)
    slow = crowded & (toward < SLOW * wanted * np.cos(before))
    if closing is not None:
        slow = slow | closing
        level = np.where(closing, np.maximum(level, TURN_GRACE), level)
    new = np.clip(level + np.where(slow, dt, -dt), 0.0, TURN_GRACE + TURN_RAMP)
    turn = TURN * np.clip((new - TURN_GRACE) / TURN_RAMP, 0.0, 1.0) * fade
    return new, turn


def cruise_lead(
    H: Array, F: Array, nz: int, vel: int, d: int, speed: float, lb: Array, ub: Array,
    stop_U: Array | None = None, stop_q: Array | None = None, u_max: float | None = None,
) -> float:
    """The lead of :func:`seek` (s) at which cruising at ``speed`` is the controller's equilibrium.

    A vehicle at rest relative to the reference frame, moving at ``speed`` along the first axis,
    with the reference ``(p + L e₁, speed e₁)`` held over the horizon, plans a first input that
    grows with ``L``; the lead ``L / speed`` that makes it zero is what a seek reference needs so
    that the vehicle neither slows below ``speed`` nor pushes past it. Solved on the controller's
    own condensed problem ``min ½ Uᵀ H U + (F q)ᵀ U``, ``lb ≤ U ≤ ub``, with the stop input's
    bounds where corridors pad the plan (``stop_U U + stop_q q`` within ``±u_max``), by bisection
    on ``L`` (the first input is non-decreasing in it).

    Parameters
    ----------
    H : ndarray, shape (n_U, n_U)
    F : ndarray, shape (n_U, n_q)
    nz : int
        The state's size (``q = (x, position reference, velocity reference, …)``).
    vel : int
        The index of the first axis' velocity in the state.
    d : int
        Position components.
    speed : float
        m/s.
    lb, ub : ndarray, shape (n_U,)
    stop_U, stop_q : ndarray, optional
        The stop input's map (corridors), shapes (m, n_U) and (m, n_q).
    u_max : float, optional

    Returns
    -------
    float
        The lead, s (NaN if the first input does not change sign on ``|L| ≤ 100 s × speed``).
    """
    from flotilla.solvers.base import QP
    from flotilla.solvers.daqp_backend import solve_qp

    nq = F.shape[1]
    rows = stop_U is not None and stop_q is not None and u_max is not None

    def first(L: float) -> float:
        q = np.zeros(nq)
        q[vel] = speed
        q[nz] = L
        q[nz + d] = speed
        f = F @ q
        if rows:
            assert stop_U is not None and stop_q is not None and u_max is not None
            c = stop_q @ q
            qp = QP(H, f, lb, ub, stop_U, -u_max - c, u_max - c)
        else:
            qp = QP(H, f, lb, ub)
        sol = solve_qp(qp, primal_tol=1e-10)
        return float(sol.x[0])

    lo, hi = -100.0 * speed, 100.0 * speed
    if not (first(lo) < 0.0 < first(hi)):
        return float("nan")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if first(mid) < 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi) / speed


def nearest_per_vehicle(
    k: NDArray[np.intp], first: NDArray[np.intp], second: NDArray[np.intp], by: Array
) -> NDArray[np.intp]:
    """Of the candidate pairs ``k``, per vehicle ``first[k]`` the one with the smallest ``by``.

    Ties go to the smaller ``second`` (the neighbour's index): one strict order, the same
    for every vehicle. Returns pair indices, one per vehicle that has a candidate, in
    increasing vehicle order.
    """
    srt = k[np.lexsort((second[k], by[k], first[k]))]
    v = first[srt]
    head = np.ones(srt.shape[0], dtype=bool)
    head[1:] = v[1:] != v[:-1]
    return srt[head]


def right_of(direction: Array) -> Array:
    """Unit vectors to the right of ``direction`` (..., d) in the x-y plane (``direction × z``)."""
    out = np.zeros_like(direction)
    out[..., 0] = direction[..., 1]
    out[..., 1] = -direction[..., 0]
    g = np.sqrt((out * out).sum(axis=-1, keepdims=True))
    return out / np.maximum(g, 1e-12)


#: the reach of the priority rule, in keep-out distances: a neighbour within it blocks
REACH = 2.0
#: a parked neighbour this many keep-out distances from the line to the goal is passed (:func:`detour_aims`),
#: and the subgoal is as far beside it
DETOUR = 1.5
#: the braking of :func:`seek`, as a share of the input bound (m/s² per m/s² of ``u_max``)
SEEK_DECEL = 0.5
#: a parked neighbour blocks the way when it is less than this many keep-out distances from the line
BLOCKS = 1.05
#: parked neighbours at most this many keep-out distances ahead are passed
LOOKAHEAD = 3.0
#: keep right (:func:`keep_right`): slower than this share of the seek speed toward the target is held back
SLOW = 0.5
#: held back this long (s) before turning, then turning up to ``TURN`` (rad) over ``TURN_RAMP`` s
TURN_GRACE = 1.0
TURN_RAMP = 1.0
TURN = math.radians(60.0)
#: the turn fades out within this many keep-out distances of the goal
TURN_FADE = 4.0
#: the progress timer (:func:`progress`): closer by this (m) is progress; this long (s) without is stuck
PROGRESS = 0.1
IDLE_TIME = 2.0
#: keep right ahead of a conflict (:func:`closing_ahead`): one predicted within this many seconds,
#: with a neighbour at most ``LOOK`` keep-out distances away
ANTICIPATE = 1.5
LOOK = 6.0
__all__ = ["ANTICIPATE", "BLOCKS", "DETOUR", "LOOK", "LOOKAHEAD", "REACH", "SEEK_DECEL", "SLOW", "TURN", "TURN_FADE", "TURN_GRACE", "TURN_RAMP", "braking_distance", "closing_ahead", "cruise_lead", "detour_aims", "goal_of", "goal_speed", "higher_priority", "keep_right", "priority_yields", "right_of", "seek", "seek_speed"]
