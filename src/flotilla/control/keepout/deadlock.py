"""The deadlock rule of a vehicle that tracks its own goal (a leader): stuck timer, yields, right-hand rule.

``controller.avoidance.deadlock`` selects it: the priority rule (priority-based subgoals after
LSC), the right-hand yield, or none (:mod:`flotilla.control.keepout.subgoals`).

:class:`DeadlockRule` is the rule of one vehicle (:class:`~flotilla.control.keepout.local.LocalAvoidance` holds one);
:class:`~flotilla.control.drhc.leaders.LeaderArrays` runs the same rule on arrays of vehicles.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from flotilla.control.base import Inbox
from flotilla.control.keepout.avoider import Avoider
from flotilla.control.keepout.geometry import (
    dot_last,
    pair_factor,
    rotate_normals,
)
from flotilla.control.keepout.messages import PredictedControl
from flotilla.control.keepout.subgoals import (
    IDLE_TIME,
    REACH,
    SEEK_DECEL,
    braking_distance,
    closing_ahead,
    cruise_lead,
    detour_aims,
    goal_of,
    goal_speed,
    keep_right,
    priority_yields,
    progress,
    right_of,
    seek,
    seek_speed,
)
from flotilla.models.base import Array


class DeadlockRule:
    """The deadlock rule of one vehicle tracking its own goal (see :meth:`steer`).

    Parameters
    ----------
    ctrl : DRHCController
        The vehicle's controller (its structure, prediction model and δ).
    avoider : Avoider
        Its keep-out rows (their settings and the neighbours of the last update).
    pos : list of int
        The position components of the state.
    """

    def __init__(self, ctrl: Any, avoider: Avoider, pos: list[int]) -> None:
        self.ctrl = ctrl
        self.avoider = avoider
        self.pos = pos
        #: the final goal of a leader's reference that comes to rest (the priority rule's)
        self.goal = goal_of(ctrl.reference) if ctrl.leader is None else None
        #: and its speed (the priority rule seeks the goal at it: subgoals.seek)
        self.speed = goal_speed(ctrl.reference) if self.goal is not None else None
        #: the seek reference's lead (s), computed on the first seek (subgoals.cruise_lead)
        self.lead: float | None = None
        self.reset()

    def reset(self) -> None:
        self.stuck = 0.0
        self.attempt = 0
        self.yield_until = -np.inf
        self.yield_goal = np.zeros(len(self.pos))
        self.yields = 0
        #: how long the vehicle had been stuck, as its messages tell (before a yield resets it), s
        self.waited = 0.0
        #: its distance to its goal as its last message told (negative: none), m
        self.sent_to_goal = -1.0
        #: how long it has been held back, for keeping right (subgoals.keep_right), s
        self.slow = 0.0
        #: its closest distance to its goal so far (m) and the time since it got closer (s): subgoals.progress
        self.best = np.inf
        self.idle = 0.0

    def steer(self, t: float, observation: Any, q: Array, inbox: Inbox | None = None) -> None:
        """Deadlock resolution of a vehicle tracking its own goal (a leader): edit ``q``.

        A vehicle stopped short of its goal with neighbours for ``stuck_time`` s is in a
        deadlock (e.g. a ring of identical vehicles, each blocked by the separating planes of
        the others). Each time it is, a number that only (vehicle, attempt) decides makes it
        *yield* with probability ``yield_share``: for ``yield_time`` s its goal is
        ``yield_distance`` away, turned ``yield_angle`` from straight back (default: to its
        right). Yielding to the right turns a jam into a roundabout (everybody circulates
        the same way) and the vehicles pass. With ``deadlock = "priority"`` a vehicle parked
        at its goal first makes way for a stuck higher-priority neighbour (read from the
        ``inbox``; :mod:`flotilla.control.keepout.subgoals`); with ``"none"`` nobody yields.
        """
        ctrl = self.ctrl
        s = self.avoider.s
        if ctrl.leader is not None or not ctrl.structure.reduced or s.stuck_time <= 0:
            return
        nz, d = ctrl.pm.nz, len(self.pos)
        x = np.asarray(observation.absolute[ctrl.vehicle], float)
        p = x[self.pos]
        if t < self.yield_until:
            q[nz : nz + d] = self.yield_goal
            q[nz + d : nz + 2 * d] = 0.0
            self.best, self.idle = np.inf, 0.0  # the progress timer starts again after the yield
            return
        goal = q[nz : nz + d]
        vel = list(ctrl.base.velocity_indices)
        speed = float(np.linalg.norm(x[vel])) if vel else 0.0
        far = float(np.linalg.norm(goal - p)) > s.goal_tolerance
        if far and speed < s.stuck_speed and self.avoider.last_neighbors:
            self.stuck += ctrl.update_period
        else:
            self.stuck = 0.0
        self.waited = self.stuck  # what the messages tell (before a yield resets it)
        if s.deadlock == "priority" and self.goal is not None and self.speed is not None:
            # getting nowhere for IDLE_TIME counts as stuck for the neighbours (subgoals.progress)
            g = (self.goal - p)[None]
            best, idle = progress(
                np.array([self.best]), np.array([self.idle]), np.sqrt(dot_last(g, g)), s.goal_tolerance,
                ctrl.update_period,
            )
            self.best, self.idle = float(best[0]), float(idle[0])
            if self.idle >= IDLE_TIME - 1e-9:
                self.waited = max(self.waited, s.stuck_time)
        if s.deadlock == "priority":
            j = self._priority_yield(p, inbox)
            if j is not None:  # step out of the higher-priority neighbour's way, to the right
                self.stuck = 0.0
                self.yield_goal = p + s.yield_distance * right_of((j - p)[None])[0]
                self.yield_until = t + s.yield_time
                self.yields += 1
                q[nz : nz + d] = self.yield_goal
                q[nz + d : nz + 2 * d] = 0.0
                return
        if s.deadlock != "none" and self.stuck >= s.stuck_time - 1e-9:
            self.stuck = 0.0
            self.attempt += 1
            if pair_factor(ctrl.vehicle, f"yield{self.attempt}") - 0.5 < s.yield_share:
                away = p - goal
                away /= max(float(np.linalg.norm(away)), 1e-9)
                away = rotate_normals(away[None], s.yield_angle)[0]  # back, turned (to the right)
                self.yield_goal = p + s.yield_distance * away
                self.yield_until = t + s.yield_time
                self.yields += 1
                q[nz : nz + d] = self.yield_goal
                q[nz + d : nz + 2 * d] = 0.0
                return
        if s.deadlock == "priority" and self.goal is not None and self.speed is not None:
            # seek the goal from here (or a subgoal past the parked neighbour ahead)
            aim = self._detour(p, inbox) if far else None
            gap = self.goal - p
            target = (self.goal if aim is None else aim)[None]
            to_goal = np.sqrt(dot_last(gap, gap))[None]
            speed_ = np.array([self.speed])
            decel = SEEK_DECEL * (ctrl.s.u_max or np.inf)
            turn = None
            if vel:  # keep right when held back
                far_ = to_goal > s.goal_tolerance
                crowded = np.array([self._moving_near(p, inbox)]) & far_
                wanted = seek_speed(speed_, decel, to_goal)
                closing = self._closing(p, target, wanted, inbox) & far_
                level, turn = keep_right(
                    np.array([self.slow]), p[None], target, x[vel][None], wanted, crowded,
                    ctrl.update_period, to_goal, 2 * self.avoider.radius + s.margin, closing,
                )
                self.slow = float(level[0])
            brake = None
            if vel and aim is None and ctrl.s.u_max is not None:
                brake = braking_distance(p[None], self.goal[None], x[vel][None], ctrl.s.u_max, ctrl.update_period)
            pos, vel_ref = seek(
                p[None], target, to_goal, speed_, decel, 0.5 * s.goal_tolerance, bool(vel), self._lead(), turn, brake,
            )
            q[nz : nz + d] = pos[0]
            if vel:
                q[nz + d : nz + 2 * d] = vel_ref[0]
            return
        if s.tangential_bias and far:
            # the right-hand rule: aim beside the goal, to the right of the straight line by
            # tangential_bias × the distance (vanishing at the goal), so that vehicles crossing a
            # common centre all pass it on the same side and circulate instead of meeting head-on
            side = rotate_normals((goal - p)[None], -math.pi / 2)[0]
            q[nz : nz + d] = goal + s.tangential_bias * side

    def _lead(self) -> float:
        """The seek reference's lead, s (:func:`seek_lead`)."""
        if self.lead is None:
            self.lead = seek_lead(self.ctrl, self.speed)
        return self.lead

    def _moving_near(self, p: Array, inbox: Inbox | None) -> bool:
        """Whether a neighbour not parked at its goal is within ``REACH`` keep-out distances (keep right)."""
        s = self.avoider.s
        if inbox is None:
            return False
        reach = REACH * (2 * self.avoider.radius + s.margin)
        for v, msg in inbox.messages.items():
            if v == self.ctrl.vehicle or not isinstance(msg, PredictedControl) or msg.dim == 0:
                continue
            if 0.0 <= msg.to_goal <= s.goal_tolerance:
                continue
            g = msg.path()[0] - p
            if float(np.sqrt(dot_last(g, g))) <= reach:
                return True
        return False

    def _closing(self, p: Array, target: Array, wanted: Array, inbox: Inbox | None) -> np.ndarray:
        """Whether a conflict with a moving neighbour ahead is predicted (:func:`closing_ahead`), shape (1,)."""
        s = self.avoider.s
        if inbox is None:
            return np.zeros(1, dtype=bool)
        now, nxt, moving, dist = [], [], [], []
        for v, msg in inbox.messages.items():
            if v == self.ctrl.vehicle or not isinstance(msg, PredictedControl) or msg.dim == 0 or v not in self.avoider.radii:
                continue
            P = msg.path()
            now.append(P[0])
            nxt.append(P[1] if P.shape[0] > 1 else P[0])
            moving.append(not (0.0 <= msg.to_goal <= s.goal_tolerance))
            dist.append(self.avoider.radius + self.avoider.radii[v] + s.margin)
        if not now:
            return np.zeros(1, dtype=bool)
        k = np.arange(len(now), dtype=np.intp)
        return closing_ahead(
            np.zeros(len(now), dtype=np.intp), k, p[None], target, wanted, np.asarray(now, float),
            np.asarray(nxt, float), np.asarray(moving, dtype=bool), np.asarray(dist, float), self.ctrl.update_period, 1,
        )

    def _detour(self, p: Array, inbox: Inbox | None) -> Array | None:
        """The priority rule's subgoal past the nearest parked neighbour ahead (:func:`detour_aims`), or None."""
        s = self.avoider.s
        if inbox is None or self.goal is None:
            return None
        pos, park, dist = [], [], []
        for v, msg in inbox.messages.items():
            if v == self.ctrl.vehicle or not isinstance(msg, PredictedControl) or msg.dim == 0 or v not in self.avoider.radii:
                continue
            pos.append(msg.path()[0])
            park.append(0.0 <= msg.to_goal <= s.goal_tolerance)
            dist.append(self.avoider.radius + self.avoider.radii[v] + s.margin)
        if not pos:
            return None
        k = np.arange(len(pos), dtype=np.intp)
        aim = detour_aims(
            np.zeros(len(pos), dtype=np.intp), k, p[None], self.goal[None], np.asarray(pos, float),
            np.asarray(park, dtype=bool), np.asarray(dist, float), 1,
        )[0]
        return None if np.isnan(aim[0]) else aim

    def _priority_yield(self, p: Array, inbox: Inbox | None) -> Array | None:
        """The priority rule (:mod:`flotilla.control.keepout.subgoals`): the position to yield to, or None."""
        s = self.avoider.s
        if inbox is None or self.goal is None:
            return None
        names, pos, tg, wt = [], [], [], []
        for v, msg in inbox.messages.items():
            if v == self.ctrl.vehicle or not isinstance(msg, PredictedControl) or msg.dim == 0:
                continue
            names.append(v)
            pos.append(msg.path()[0])
            tg.append(msg.to_goal)
            wt.append(msg.waiting)
        if not names:
            return None
        P = np.asarray(pos)
        gap = np.sqrt(dot_last(P - p, P - p))
        sj = np.arange(len(names), dtype=np.intp)
        reach = REACH * (2 * self.avoider.radius + s.margin)
        k = priority_yields(
            np.zeros(len(names), dtype=np.intp), sj, gap, np.array([self.sent_to_goal]),
            np.array([self.ctrl.vehicle], dtype=object),
            np.asarray(tg, float), np.asarray(names, dtype=object), np.asarray(wt, float) >= s.stuck_time - 1e-9,
            reach, s.goal_tolerance, 1,
        )[0]
        return None if k < 0 else P[k]


def seek_lead(ctrl: Any, speed: float | None) -> float:
    """The lead of a controller's seek reference at ``speed``, s.

    Where ``speed`` is the speed bound itself (``model.v_max``), half the horizon: the reference
    then pushes the vehicle against the bound, which holds it there (a lone vehicle reaches 95 %
    of the speed in 0.96 s, against 1.86 s at the equilibrium lead). Else the lead at which
    cruising at ``speed`` is the controller's own equilibrium (:func:`cruise_lead` on its
    problem, −0.43 s with corridors for the built-ins' weights): half the horizon there made a
    vehicle without a speed bound cruise at 1.7 m/s for a 1 m/s reference. Half the horizon
    also where that has no root, or without velocities.
    """
    half = 0.5 * ctrl._N * ctrl.update_period
    vel = list(ctrl.base.velocity_indices)
    lim = ctrl.s.limits
    v_max = lim.v_max if lim is not None else None
    if speed is None or not vel or speed <= 0 or (v_max is not None and speed >= v_max * (1.0 - 1e-9)):
        return half
    st = ctrl.structure
    la = ctrl._avoid
    stop_U = getattr(la, "stop_U", None) if la is not None and la.stop is not None else None
    stop_q = getattr(la, "stop_q", None) if stop_U is not None else None
    lead = cruise_lead(
        st.problem.H, st.F, ctrl.pm.nz, vel[0], len(ctrl.base.position_indices), float(speed), st.lb0, st.ub0,
        stop_U, stop_q, ctrl.s.u_max,
    )
    return half if not np.isfinite(lead) else lead


__all__ = [
    "DeadlockRule",
    "seek_lead",
]
