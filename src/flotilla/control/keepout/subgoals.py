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
    turns into a roundabout). Making way among moving vehicles by distance to the goal, or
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

from typing import Any

import numpy as np
from numpy.typing import NDArray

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
    srt = k[np.lexsort((second[k], gap[k], first[k]))]  # per vehicle: the closest first
    v = first[srt]
    head = np.ones(srt.shape[0], dtype=bool)
    head[1:] = v[1:] != v[:-1]
    out[v[head]] = srt[head]
    return out


def right_of(direction: Array) -> Array:
    """Unit vectors to the right of ``direction`` (..., d) in the x-y plane (``direction × z``)."""
    out = np.zeros_like(direction)
    out[..., 0] = direction[..., 1]
    out[..., 1] = -direction[..., 0]
    g = np.sqrt((out * out).sum(axis=-1, keepdims=True))
    return out / np.maximum(g, 1e-12)


#: the reach of the priority rule, in keep-out distances: a neighbour within it blocks
REACH = 2.0
__all__ = ["REACH", "goal_of", "higher_priority", "priority_yields", "right_of"]
