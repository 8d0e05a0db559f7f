"""Distributed receding-horizon formation control (DRHC).

Wang, He & Han (IFAC 2011), Algorithm 1, with the relative model (``model =
"relative"``, their Case B), and Dunbar & Murray (Automatica 2006) with absolute
models (``model = "absolute"``, Case A). One :class:`DRHCController` per vehicle:

1. At ``t_0`` solve with every assumed control zero and no compatibility constraint.
2. At each update, measure (own absolute state for a leader; the relative state
   to the leader, or both absolute states, for a follower), read the leader's
   assumed control from the inbox, and solve the local problem with the
   compatibility constraint ``‖u_i(s) − û_i(s)‖∞ ≤ δ²κ`` and the input bounds.
3. Apply the first interval; send the assumed control for the next update: the
   tail of the optimum padded with zero (Wang) or with the terminal feedback
   ``K e_N`` (Dunbar), ``padding = "zero" | "terminal"``.

Inputs are piecewise constant over the update period δ, the horizon is
``T = N δ``, and the cost is the paper's integral, computed exactly
(:mod:`flotilla.control.mpc.condensed`).
"""

from __future__ import annotations

import time
from collections.abc import Generator, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flotilla.control.base import (
    AssumedControl,
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
)
from flotilla.control.drhc.structure import DRHCSettings, DRHCStructure, build_structure
from flotilla.control.drhc.terms import (
    TermLayout,
    successor_terms,
)
from flotilla.control.keepout.avoider import Avoider
from flotilla.control.keepout.local import LocalAvoidance
from flotilla.control.keepout.rows import RowRequest, RowSolution, solve_with_rows, with_limits
from flotilla.control.mpc.condensed import CondensedProblem
from flotilla.control.mpc.prediction import PredictionModel
from flotilla.control.mpc.state_limits import LimitedQP
from flotilla.control.mpc.terminal import TerminalIngredients
from flotilla.errors import SolverError
from flotilla.formation.reference import OffsetSchedule, Reference
from flotilla.models.base import Array, LinearModel
from flotilla.solvers.base import QP, SOC, SolveStatus, make_solver


def drive_plan(steps: Generator[RowRequest, RowSolution, Plan], first: RowRequest | None = None) -> Plan:
    """Run :meth:`DRHCController.plan_steps` to its plan, solving its row problems one by one.

    ``first``: the request the generator already yielded. The plan's ``solve_time``
    includes the solves.
    """
    spent = 0.0
    try:
        request = next(steps) if first is None else first
        while True:
            t0 = time.perf_counter()
            sol = solve_with_rows(*request)
            spent += time.perf_counter() - t0
            request = steps.send(sol)
    except StopIteration as done:
        plan: Plan = done.value
    return replace(plan, solve_time=plan.solve_time + spent) if spent else plan


class DRHCController(Controller):
    """One vehicle's DRHC local problem.

    Parameters
    ----------
    vehicle : str
        Id of the vehicle this controller commands.
    base : LinearModel
        Its dynamics (every vehicle of a DRHC run shares the model).
    settings : DRHCSettings
    reference : Reference, optional
        Required for a leader: its desired trajectory.
    leader : str, optional
        Required for a follower: the vehicle it follows.
    offsets : OffsetSchedule, optional
        Required for a follower: desired ``q_i − q_leader`` in time.
    like : DRHCController, optional
        A controller of the same role and settings whose (read-only) structure to share,
        so that a large fleet builds its condensed problem once.
    root : str, optional
        The root leader of the follower's tree (``topology = "predecessor-leader"``).
    place_offsets : OffsetSchedule, optional
        Desired ``q_i − q_root`` in time (``topology = "predecessor-leader"``).
    structure : DRHCStructure, optional
        The structure to use (built from the settings if not given and no ``like``).
    successors : sequence of str
        The vehicle's own followers (``topology = "bidirectional"``).
    """

    def __init__(
        self,
        vehicle: str,
        base: LinearModel,
        settings: DRHCSettings,
        reference: Reference | None = None,
        leader: str | None = None,
        offsets: OffsetSchedule | None = None,
        like: DRHCController | None = None,
        root: str | None = None,
        place_offsets: OffsetSchedule | None = None,
        structure: DRHCStructure | None = None,
        successors: Sequence[str] = (),
        avoider: Avoider | None = None,
    ) -> None:
        if (reference is None) == (leader is None):
            raise ValueError("give a leader vehicle a reference, or a follower a leader (not both)")
        if leader is not None and offsets is None:
            raise ValueError("a follower needs an offset schedule")
        self.vehicle = vehicle
        self.vehicles = (vehicle,)
        self.base = base
        self.s = settings
        self.update_period = settings.update_period
        self.reference = reference
        self.leader = leader
        self.offsets = offsets
        self.compatibility_bound = (
            settings.compatibility_bound if settings.compatibility else np.inf
        )
        n, m, N = base.n_x, base.n_u, settings.horizon_steps
        self._n, self._m, self._N = n, m, N
        self.successors = tuple(successors) if leader is not None and settings.topology == "bidirectional" else ()
        if (
            structure is None and like is not None and like.s == settings
            and (like.leader is None) == (leader is None) and len(like.successors) == len(self.successors)
        ):
            structure = like.structure  # the same local problem: share the matrices (read-only)
        if structure is None:
            structure = build_structure(base, settings, leader is None, len(self.successors))
        self.structure: DRHCStructure = structure
        lay = structure.layout
        self.root = None
        self.place_offsets = place_offsets
        if lay is not None and "leader" in lay.terms:
            if root is None or place_offsets is None:
                raise ValueError("topology 'predecessor-leader' needs the root leader and place offsets")
            self.root = root
        nb = [] if leader is None else [leader]
        if self.root is not None and self.root != leader:
            nb.append(self.root)
        nb += [c for c in self.successors if c not in nb]
        if lay is not None and len(successor_terms(lay)) != len(self.successors):
            raise ValueError(f"vehicle {vehicle!r}: the structure has a different number of successors")
        self.neighbors = tuple(nb)
        self._build_solver()
        # keep-out rows (flotilla.control.keepout): listens to the vehicles it avoids
        self._avoid = None if avoider is None else LocalAvoidance(self, avoider)
        if avoider is not None:
            self.neighbors = tuple(dict.fromkeys((*self.neighbors, *avoider.others)))
        self.reset()

    @property
    def avoider(self) -> Avoider | None:
        """The vehicle's keep-out rows (None without keep-out): its radius, the others' radii, settings, δ.

        Fleet objects read them here (and hand the :class:`Avoider` its ``pending`` rows).
        """
        return None if self._avoid is None else self._avoid.avoider

    # -- structure, read through public attributes of DRHCStructure ------------------------
    @property
    def pm(self) -> PredictionModel:
        return self.structure.pm

    @property
    def problem(self) -> CondensedProblem:
        return self.structure.problem

    @property
    def terminal(self) -> TerminalIngredients:
        return self.structure.terminal

    def _build_solver(self) -> None:
        """This vehicle's own solver workspace and buffers."""
        st, settings, N, m = self.structure, self.s, self._N, self._m
        pr = st.problem
        solver = settings.solver
        if solver == "auto":
            solver = "clarabel" if settings.terminal_epsilon is not None else "daqp"
        self.solver_name = solver
        self._qp_solver = None
        if solver != "casadi":
            soc: tuple[SOC, ...] = ()
            if st.soc_F is not None:
                assert settings.terminal_epsilon is not None
                eps = float(np.sqrt(settings.terminal_epsilon))
                soc = (SOC(st.soc_F, np.zeros(st.soc_F.shape[0]), eps),)
            self._qp_solver = make_solver(solver)
            if soc and not self._qp_solver.supports_soc:
                raise SolverError(f"solver {solver!r} cannot impose the terminal set (needs cones)")
            self._qp = QP(pr.H, np.zeros(pr.nu), st.lb0.copy(), st.ub0.copy(), soc=soc)
            self._qp_solver.setup(self._qp)
        #: the local problem with state limits (hard, soft when the measured state is outside)
        self._limited: LimitedQP | None = None
        if st.limits is not None and solver != "casadi":
            assert settings.limits is not None
            soc_l = () if st.soc_F is None else self._qp.soc
            self._limited = LimitedQP(pr.H, st.lb0, st.ub0, st.limits, solver, settings.limits.penalty, soc=soc_l)
        self._pos = _as_index(self.base.position_indices)
        self._vel = _as_index(self.base.velocity_indices)
        self._c = np.zeros((N + 1, self.pm.ne))  # velocities of follower references stay zero
        self._pr = np.zeros(st.T.shape[1])
        self._y = np.zeros(pr.nu + pr.np_)
        self._lb = np.empty(N * m)
        self._ub = np.empty(N * m)

    # -- contract --------------------------------------------------------------------------
    def measurements(self) -> tuple[MeasurementRequest, ...]:
        if self.leader is None:
            return (MeasurementRequest("absolute", self.vehicle),)
        own = MeasurementRequest("absolute", self.vehicle)
        got = self._measurements()
        if self.structure.limits is not None and own not in got:
            got = (*got, own)  # the state limits are on the own absolute state
        return got

    def _measurements(self) -> tuple[MeasurementRequest, ...]:
        assert self.leader is not None
        if self.s.model == "relative":
            out = [MeasurementRequest("relative", self.vehicle, self.leader)]
            if self.root is not None and self.root != self.leader:
                out.append(MeasurementRequest("relative", self.vehicle, self.root))
            out += [MeasurementRequest("relative", self.vehicle, c) for c in self.successors]
            lay = self.structure.layout
            if lay is not None and lay.headway:
                out.append(MeasurementRequest("absolute", self.vehicle))
            return tuple(out)
        return (
            MeasurementRequest("absolute", self.vehicle),
            MeasurementRequest("absolute", self.leader),
        )

    def reset(self) -> None:
        self._assumed = np.zeros((self._N, self._m))
        self._assumed_flat = self._assumed.reshape(-1)
        self._assumed_t0 = 0.0
        self._k = 0
        avoid = getattr(self, "_avoid", None)
        if avoid is not None:
            avoid.reset()

    def _shift_assumed(self, t: float) -> None:
        """Align the own assumed input with ``t`` (zero beyond the old horizon), as the neighbours do."""
        shift = int(round((t - self._assumed_t0) / self.update_period))
        a = np.zeros_like(self._assumed)
        if 0 < shift < self._N:
            a[: self._N - shift] = self._assumed[shift:]
        elif shift <= 0:
            a = self._assumed
        self._assumed = a
        self._assumed_flat = a.reshape(-1)
        self._assumed_t0 = t

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        return drive_plan(self.plan_steps(t, observation, inbox))

    def plan_steps(
        self, t: float, observation: Observation, inbox: Inbox
    ) -> Generator[RowRequest, RowSolution, Plan]:
        """:meth:`plan`, which yields its local problem when it has keep-out rows.

        The generator yields ``(H, f, lb, ub, rows, settings, solver)`` (the arguments of
        :func:`~flotilla.control.keepout.rows.solve_with_rows`) and expects the
        :class:`~flotilla.control.keepout.rows.RowSolution` back, so that a fleet
        (:class:`~flotilla.control.drhc.fleet.AvoidingFleet`) can solve the problems of
        all its vehicles in one batch; it returns the plan.
        """
        t_start = time.perf_counter()
        st = self.structure
        N, m, dt, pr = self._N, self._m, self.update_period, st.problem
        if self._k and abs(t - self._assumed_t0) > 1e-9 * max(1.0, abs(t)):
            self._shift_assumed(t)  # skipped updates (sequential schedule, outage): shift own plan
        q = self._fill_parameters(t, observation, inbox)
        if self._avoid is not None:
            self._avoid.deadlock.steer(t, observation, q, inbox)  # deadlock resolution (may move the goal)
        if self._k == 0 or not self.s.compatibility:
            lb, ub = st.lb0, st.ub0
        else:
            b = self.compatibility_bound
            lb = np.maximum(st.lb0, self._assumed_flat - b, out=self._lb)
            ub = np.minimum(st.ub0, self._assumed_flat + b, out=self._ub)
        sol: Any  # a backend's Solution, or a RowSolution with keep-out rows
        if st.nlp is not None:
            sl = pr.slices
            p = st.T @ q
            w = p[sl["w"]].reshape(N, self.pm.mw) if self.pm.mw else None
            sol = st.nlp.solve(
                p[sl["z0"]],
                p[sl["c"]].reshape(N + 1, self.pm.ne),
                w,
                lb,
                ub,
                guess=self._assumed_flat,
            )
        else:
            assert self._qp_solver is not None
            f = st.F @ q
            rows = None if self._avoid is None else self._avoid.rows(t, observation, inbox, q, self._assumed_flat)
            if self._avoid is not None and self._k == 0 and self._avoid.avoider.others:
                sol = self._avoid.initial_plan()  # a plan the neighbours can trust from the start
            elif (rows is not None and rows.count) or (rows is not None and self._limited is not None):
                assert self._avoid is not None
                soft = False
                if self._limited is not None:
                    own = np.asarray(observation.absolute[self.vehicle], float)
                    soft = self._limited.rows.outside(own)
                    rows = with_limits(rows, self._limited.rows, own, soft, self._limited.penalty, lb, ub)
                t_out = time.perf_counter()
                sol = yield (pr.H, f, lb, ub, rows, self._avoid.avoider.s, self.solver_name)
                if self._limited is not None:
                    if not sol.status.ok and not soft:  # no input keeps the bound: soft, once
                        self._limited.counts["retried"] += 1
                        rows = with_limits(rows, self._limited.rows, own, True, self._limited.penalty, lb, ub)
                        sol = yield (pr.H, f, lb, ub, rows, self._avoid.avoider.s, self.solver_name)
                    else:
                        self._limited.counts["soft" if soft else "hard"] += 1
                t_start += time.perf_counter() - t_out  # the time away is the solver's, not this plan's
            elif self._limited is not None:
                soc_g = None if st.soc_G is None else (st.soc_G @ q,)
                own = np.asarray(observation.absolute[self.vehicle], float)
                sol = self._limited.solve(f, lb, ub, own, soc_g)
            else:
                soc_g = None if st.soc_G is None else (st.soc_G @ q,)
                self._qp_solver.update(f=f, lb=lb, ub=ub, soc_g=soc_g)
                sol = self._qp_solver.solve()
        status = sol.status
        fallback = not status.ok
        if fallback:
            U = self._assumed_flat.copy()
        elif st.nlp is not None:
            U = np.minimum(np.maximum(sol.x, lb), ub)
        else:
            U = sol.x
        controls = U.reshape(N, m)
        assumed = np.empty((N, m))
        assumed[:-1] = controls[1:]
        if self._avoid is not None and self._avoid.stop is not None:
            assumed[-1] = self._avoid.stop_input(U, q)  # corridors: every plan ends at rest
        elif self.s.padding == "terminal":
            eN = st.EN_U @ U + st.EN_p @ q
            pad = self.terminal.K @ eN[st.pad_rows]
            if self.s.u_max is not None:
                pad = np.clip(pad, -self.s.u_max, self.s.u_max)
            assumed[-1] = pad
        else:
            assumed[-1] = 0.0
        self._assumed = assumed
        self._assumed_flat = assumed.reshape(-1)
        self._assumed_t0 = t + dt
        self._k += 1
        if self._avoid is None:
            msg = AssumedControl(self.vehicle, t + dt, dt, assumed, self._k)
        else:
            msg = self._avoid.message(t, U, q, assumed[-1], assumed, self._k, inbox)
        elapsed = time.perf_counter() - t_start
        # diagnostics for the metrics (not part of computing the control)
        p = st.T @ q
        y = self._y
        y[: pr.nu] = U
        y[pr.nu :] = p
        const = float(p @ (pr.K @ p))
        if fallback or st.nlp is not None:
            cost = float(0.5 * U @ (pr.H @ U) + (pr.F @ p) @ U) + const
        else:
            cost = sol.cost + const
        ys = y[st.h0_idx]
        stage = float(ys @ (st.h0 @ ys))
        E = (pr.E @ y).reshape(N + 1, self.pm.ne)
        enorm = float(np.sqrt((E * E).sum(axis=1).max()))
        return Plan(
            self.vehicles,
            t,
            controls[:, None, :],
            cost,
            stage,
            status,
            elapsed,
            sol.iterations,
            fallback,
            (msg,),
            enorm,
        )

    # -- pieces ----------------------------------------------------------------------------
    def _fill_parameters(self, t: float, obs: Observation, inbox: Inbox) -> Array:
        """The parameter vector of this update: ``q = (z0, r, w)`` (no preview) or the full ``p``."""
        N, n, m, nz = self._N, self._n, self._m, self.pm.nz
        q = self._pr
        lay = self.structure.layout
        if lay is not None and not lay.paper:
            return self._fill_terms(t, obs, inbox, lay)
        if self.leader is None:
            q[:nz] = obs.absolute[self.vehicle]
        elif self.s.model == "relative":
            q[:nz] = obs.relative[(self.vehicle, self.leader)]
        else:
            q[:n] = obs.absolute[self.vehicle]
            q[n:nz] = obs.absolute[self.leader]
        if self.leader is not None:
            q[q.shape[0] - N * m :] = inbox.assumed_controls(self.leader, t, N, m).reshape(-1)
        if self.structure.reduced:
            if self.leader is None:
                assert self.reference is not None
                r = self.reference.state(t)
            else:
                assert self.offsets is not None
                r = self.offsets.offset(self.vehicle, t)
            q[nz : nz + r.shape[0]] = r
            return q
        c = self._c
        dt = self.update_period
        if self.leader is None:
            assert self.reference is not None
            ref = self.reference.sample(t, dt, N + 1, True)
            d = len(self.base.position_indices)
            c[:, self._pos] = ref[:, :d]
            if self.base.velocity_indices:
                c[:, self._vel] = ref[:, d : 2 * d]
        else:
            assert self.offsets is not None
            c[:, self._pos] = self.offsets.sample(self.vehicle, t, dt, N + 1, True)
        q[nz : nz + c.size] = c.reshape(-1)
        return q

    def _fill_terms(self, t: float, obs: Observation, inbox: Inbox, lay: TermLayout) -> Array:
        """``q`` of a follower with the string-stable terms (:mod:`flotilla.control.drhc.terms`)."""
        N, m, v = self._N, self._m, self.vehicle
        assert self.leader is not None and self.offsets is not None
        q = self._pr
        rel = obs.relative[(v, self.leader)]
        q[lay.z0("predecessor")] = rel
        q[lay.r("predecessor")] = self.offsets.offset(v, t)
        q[lay.w("predecessor")] = inbox.assumed_controls(self.leader, t, N, m).reshape(-1)
        if "leader" in lay.terms:
            assert self.root is not None and self.place_offsets is not None
            q[lay.z0("leader")] = rel if self.root == self.leader else obs.relative[(v, self.root)]
            q[lay.r("leader")] = self.place_offsets.offset(v, t)
            q[lay.w("leader")] = inbox.assumed_controls(self.root, t, N, m).reshape(-1)
        for term, c in zip(successor_terms(lay), self.successors):
            q[lay.z0(term)] = obs.relative[(v, c)]
            q[lay.r(term)] = -self.offsets.offset(c, t)
            q[lay.w(term)] = inbox.assumed_controls(c, t, N, m).reshape(-1)
        if "move" in lay.terms:
            q[lay.z0("move")] = 0.0
            q[lay.w("move")] = self._assumed_flat
        if lay.headway:
            q[lay.own_state] = obs.absolute[v]
        return q

    def __repr__(self) -> str:
        role = "leader" if self.leader is None else f"follower of {self.leader!r}"
        return f"DRHCController({self.vehicle!r}, {role}, model={self.s.model!r}, solver={self.solver_name!r})"


def _as_index(indices: tuple[int, ...]) -> slice | NDArray[np.intp]:
    """A slice when the indices are contiguous (faster to assign through), else an index array."""
    if indices and list(indices) == list(range(indices[0], indices[-1] + 1)):
        return slice(indices[0], indices[-1] + 1)
    return np.asarray(indices, dtype=int)


__all__ = ["DRHCController", "SolveStatus", "drive_plan"]
