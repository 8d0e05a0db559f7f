"""The keep-out rows of one DRHC controller's local problem: :class:`LocalAvoidance`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from flotilla.control.base import Inbox
from flotilla.control.keepout.avoider import Avoider
from flotilla.control.keepout.corridors import rest_box_rows, stop_gain, terminal_rows
from flotilla.control.keepout.deadlock import DeadlockRule
from flotilla.control.keepout.geometry import dot_last
from flotilla.control.keepout.messages import PredictedControl, predicted_path
from flotilla.control.keepout.rows import Rows, RowSolution, rows_on_inputs
from flotilla.models.base import Array
from flotilla.solvers.base import SolveStatus


class LocalAvoidance:
    """The avoidance rows of one :class:`~flotilla.control.drhc.controller.DRHCController`.

    Maps the controller's condensed prediction onto its own absolute positions
    ``p_k = PU[k] U + Pq[k] q (+ p̂_leader,k for the relative model)``, builds the rows of
    each update from its :class:`Avoider`, solves with them, and writes the
    :class:`PredictedControl` the controller sends.

    Parameters
    ----------
    ctrl : DRHCController
        Built (its condensed problem and reduction map exist).
    avoider : Avoider
    """

    def __init__(self, ctrl: Any, avoider: Avoider) -> None:
        pr = ctrl.problem
        N, nz, nu = ctrl._N, ctrl.pm.nz, pr.nu
        pos = list(ctrl.base.position_indices)
        self.ctrl = ctrl
        self.avoider = avoider
        self.N = N
        self.pos = pos
        Zs = pr.Z.reshape(N + 1, nz, -1)
        T = ctrl.structure.T
        self.Az = pr.interval.Az
        self.Bu = pr.interval.Bu
        #: corridor mode: the stop input ``K z_N`` pads every plan (it ends at rest one interval
        #: after the horizon), kept within the input bound by the terminal rows
        self.stop: Array | None = None
        self.rest_box: tuple[Array, Array, Any] | None = None
        if avoider.s.mode == "corridor":
            self.stop = stop_gain(self.Az, self.Bu, list(ctrl.base.velocity_indices))
        # steps 1..N of the plan and N + 1 (the assumed tail's: zero input, or the stop)
        tail = self.Az if self.stop is None else self.Az + self.Bu @ self.stop
        Zx = np.concatenate([Zs[1:], (tail @ Zs[N])[None]], axis=0)
        Zp = Zx[:, pos, :]
        self.PU = np.ascontiguousarray(Zp[:, :, :nu])
        self.Pq = np.ascontiguousarray(Zp[:, :, nu:] @ T)
        self.ZN_U = Zs[N, :, :nu]
        self.ZN_q = Zs[N, :, nu:] @ T
        if self.stop is not None:
            self.stop_U = self.stop @ self.ZN_U
            self.stop_q = self.stop @ self.ZN_q
            # with a workspace: the rest point in the same box as the samples (see rest_box_rows)
            lim = ctrl.structure.limits
            self.rest_box = None if lim is None or lim.box is None else rest_box_rows(lim.box, N)
        self.relative = ctrl.leader is not None and ctrl.s.model == "relative"
        # ‖p_k − p̄_k‖ ≤ deviation[k]: |u − û| ≤ b per component moves a double integrator at
        # most √d b (kδ)²/2 (a single integrator √d b kδ) from the previous prediction
        bound = ctrl.compatibility_bound
        if ctrl.s.u_max is not None:
            bound = min(bound, 2 * ctrl.s.u_max)
        kdt = ctrl.update_period * np.arange(1, N + 2)
        twice = len(ctrl.base.velocity_indices) > 0
        dev = math.sqrt(len(pos)) * bound * (0.5 * kdt**2 if twice else kdt)
        self.deviation = dev * (1 + 1e-6) + 1e-9
        self.last: PredictedControl | None = None
        self.rows_last = 0
        #: the deadlock rule of a vehicle tracking its own goal (its :meth:`~DeadlockRule.steer`)
        self.deadlock = DeadlockRule(ctrl, avoider, pos)
        self.reset()

    def reset(self) -> None:
        self.last = None
        self.deadlock.reset()

    def initial_plan(self) -> RowSolution:
        """Update 0 with neighbours to avoid: zero input, no solve.

        Nobody has heard from anybody yet, so the first predictions must be safe on their
        own: vehicles at rest and apart stay apart with zero input, and from then on each
        vehicle's shifted previous plan satisfies the next update's rows (the separating
        planes of two predictions that are apart), so the hard problem stays feasible.
        """
        nu = self.PU.shape[2]
        return RowSolution(np.zeros(nu), SolveStatus.OPTIMAL, 0.0, 0, 0.0)

    def _leader_path(self, t: float, inbox: Inbox) -> Array | None:
        return predicted_path(inbox.messages.get(self.ctrl.leader), t, self.N + 1)

    def offsets(self, t: float, observation: Any, inbox: Inbox, q: Array) -> tuple[Array, Array] | None:
        """Current own position (d,) and ``c`` (N, d) of ``p_k = PU[k] U + c[k]``; None if unknown."""
        c = self.Pq @ q
        ctrl = self.ctrl
        if self.relative:
            lp = self._leader_path(t, inbox)
            if lp is None:
                return None
            now = observation.relative[(ctrl.vehicle, ctrl.leader)][self.pos] + lp[0]
            return now, c + lp[1 : self.N + 2]
        return np.asarray(observation.absolute[ctrl.vehicle], float)[self.pos], c

    def rows(self, t: float, observation: Any, inbox: Inbox, q: Array, assumed: Array) -> Rows | None:
        """The rows of this update (None when the own position is not known yet)."""
        oc = self.offsets(t, observation, inbox, q)
        if oc is None:
            return None
        now, c = oc
        prev = predicted_path(self.last, t, self.N + 1)
        own_prev = prev[1:] if prev is not None else (self.PU @ assumed + c)
        dev = self.deviation if self.ctrl._k else None
        start = prev[0] if prev is not None else None
        n, b, steps, nv, exact = self.avoider.half_planes(t, now, own_prev, inbox, self.N + 1, dev, start)
        A, lower = rows_on_inputs(n, b, steps, self.PU, c)
        groups = tuple(rows_on_inputs(fn, fb, fk, self.PU, c) for fn, fb, fk in exact)
        grp = self.avoider.last_groups
        if self.stop is not None:
            # the stop input stays within the input bound (the plan can end at rest), always:
            # a plan that could not stop would not be a feasible shifted plan at the next update
            At, lt = terminal_rows(self.stop_U, self.stop_q, q, self.ctrl.s.u_max)
            if self.rest_box is not None:
                Ab, lb_ = rows_on_inputs(*self.rest_box, self.PU, c)
                At, lt = np.vstack([At, Ab]), np.concatenate([lt, lb_])
            A, lower = np.vstack([A, At]), np.concatenate([lower, lt])
            grp = np.concatenate([grp, np.zeros(lt.shape[0], dtype=int)])
        self.rows_last = A.shape[0] + len(groups)
        return Rows(A, lower, nv, groups, grp)

    def stop_input(self, U: Array, q: Array) -> Array:
        """Corridor mode: the input after the horizon that brings the plan to rest, ``K z_N``."""
        assert self.stop is not None
        out: Array = self.stop_U @ U + self.stop_q @ q
        return out

    def message(
        self, t: float, U: Array, q: Array, pad: Array, assumed: Array, seq: int, inbox: Inbox
    ) -> PredictedControl:
        """The assumed control with the positions predicted at ``t + δ … t + (N + 1) δ``."""
        ctrl = self.ctrl
        N, dt = self.N, ctrl.update_period
        P = np.empty((N + 1, len(self.pos)))
        P[:N] = np.einsum("kdu,u->kd", self.PU[:N], U) + self.Pq[:N] @ q
        zN = self.ZN_U @ U + self.ZN_q @ q
        P[N] = (self.Az @ zN + self.Bu @ pad)[self.pos]
        dim = len(self.pos)
        if self.relative:
            lp = self._leader_path(t, inbox)
            if lp is None:
                dim, P = 0, np.zeros((0, 1))  # own absolute positions unknown: send none
            else:
                P += lp[1 : N + 2]
        to_goal = -1.0
        goal = self.deadlock.goal
        if goal is not None and not self.relative:
            gap = q[self.pos] - goal
            to_goal = float(np.sqrt(dot_last(gap, gap)))
        self.deadlock.sent_to_goal = to_goal
        msg = PredictedControl(
            ctrl.vehicle, t + dt, dt, assumed, seq, P.reshape(-1).copy(), dim, to_goal, float(self.deadlock.waited)
        )
        self.last = msg
        return msg


__all__ = [
    "LocalAvoidance",
]
