"""Centralized MPC over all vehicles with the same costs as DRHC: the baseline.

One problem over the stacked state of every vehicle, with all-to-all
information: no assumed controls and no compatibility constraint. The error
of a leader is its tracking error; that of a follower its formation error
``x_i − x_j − x_ij^c``; weights, horizon, terminal weights and input bounds are
those of the distributed controllers.

The problem is condensed (inputs only) like the local ones and handed to OSQP
by default; DAQP is a choice for small fleets.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.linalg import block_diag

from flotilla.control.base import Controller, Inbox, MeasurementRequest, Observation, Plan
from flotilla.control.condensed import CondensedProblem
from flotilla.control.drhc import DRHCSettings
from flotilla.control.prediction import PredictionModel
from flotilla.control.terminal import terminal_ingredients
from flotilla.formation.graph import LeaderFollowerGraph
from flotilla.formation.reference import OffsetSchedule, Reference
from flotilla.models.base import Array, LinearModel
from flotilla.solvers.base import QP, make_solver


class CentralizedMPC(Controller):
    """Centralized receding-horizon formation control.

    Parameters
    ----------
    graph : LeaderFollowerGraph
    base : LinearModel
        Model of every vehicle.
    settings : DRHCSettings
        Same settings as the distributed run (``model``, ``kappa`` and ``padding`` are unused).
    references : mapping of str to Reference
        For every leader.
    offsets : OffsetSchedule
    solver : str
        QP backend (default ``"osqp"``).
    """

    def __init__(
        self,
        graph: LeaderFollowerGraph,
        base: LinearModel,
        settings: DRHCSettings,
        references: Mapping[str, Reference],
        offsets: OffsetSchedule,
        solver: str = "osqp",
    ) -> None:
        self.graph = graph
        self.vehicles = graph.vehicles
        self.neighbors = ()
        self.update_period = settings.update_period
        self.s = settings
        self.references = references
        self.offsets = offsets
        V, n, m, N = len(self.vehicles), base.n_x, base.n_u, settings.horizon_steps
        self._V, self._n, self._m, self._N = V, n, m, N
        index = {v: k for k, v in enumerate(self.vehicles)}
        C = np.zeros((V * n, V * n))
        Qs, Ps = [], []
        R = settings.R if settings.R is not None else np.eye(m)
        for k, v in enumerate(self.vehicles):
            C[k * n : (k + 1) * n, k * n : (k + 1) * n] = np.eye(n)
            if graph.is_leader(v):
                Q = settings.Q if settings.Q is not None else np.eye(n)
            else:
                j = index[graph.leader_of[v]]
                C[k * n : (k + 1) * n, j * n : (j + 1) * n] -= np.eye(n)
                Q = settings.Q_rel if settings.Q_rel is not None else np.eye(n)
            Qs.append(Q)
            if settings.terminal_cost == "riccati":
                Ps.append(
                    terminal_ingredients(base.A, base.B, Q, R, settings.update_period).P_riccati
                )
            else:
                Ps.append(settings.P if settings.P is not None else np.eye(n))
        Az = block_diag(*([base.A] * V))
        Bu = block_diag(*([base.B] * V))

        def f(z: Any, u: Any, w: Any) -> Any:
            import casadi as ca

            return ca.vertcat(
                *[base.f_casadi(z[k * n : (k + 1) * n], u[k * m : (k + 1) * m]) for k in range(V)]
            )

        def fref(c: Any) -> Any:
            import casadi as ca

            return ca.vertcat(
                *[base.f_casadi(c[k * n : (k + 1) * n], ca.DM.zeros(m, 1)) for k in range(V)]
            )

        self.pm = PredictionModel(Az, Bu, np.zeros((V * n, 0)), C, Az.copy(), f, fref)
        self.problem = CondensedProblem(
            self.pm,
            block_diag(*Qs),
            block_diag(*([np.asarray(R, float)] * V)),
            block_diag(*Ps),
            settings.update_period,
            N,
        )
        umax = np.inf if settings.u_max is None else settings.u_max
        self._solver = make_solver(solver)
        pr = self.problem
        self._solver.setup(QP(pr.H, np.zeros(pr.nu), np.full(pr.nu, -umax), np.full(pr.nu, umax)))
        self._pos = np.asarray(base.position_indices)
        self._vel = np.asarray(base.velocity_indices, dtype=int)

    def measurements(self) -> tuple[MeasurementRequest, ...]:
        return tuple(MeasurementRequest("absolute", v) for v in self.vehicles)

    def _references(self, t: float) -> Array:
        N, n, dt = self._N, self._n, self.update_period
        d = len(self._pos)
        c = np.zeros((N + 1, self._V * n))
        for k, v in enumerate(self.vehicles):
            block = np.zeros((N + 1, n))
            if self.graph.is_leader(v):
                ref = self.references[v].sample(t, dt, N + 1, self.s.preview)
                block[:, self._pos] = ref[:, :d]
                if len(self._vel):
                    block[:, self._vel] = ref[:, d : 2 * d]
            else:
                block[:, self._pos] = self.offsets.sample(v, t, dt, N + 1, self.s.preview)
            c[:, k * n : (k + 1) * n] = block
        return c

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        t0 = time.perf_counter()
        z0 = np.concatenate([observation.absolute[v] for v in self.vehicles])
        pr = self.problem
        p = pr.parameters(z0, self._references(t), None)
        self._solver.update(f=pr.F @ p)
        sol = self._solver.solve()
        fallback = not sol.status.ok
        U = np.zeros(pr.nu) if fallback else sol.x
        y = np.concatenate([U, p])
        E = pr.errors(U, p)
        return Plan(
            vehicles=self.vehicles,
            t=t,
            controls=U.reshape(self._N, self._V, self._m),
            cost=pr.cost(U, p),
            stage_cost=float(y @ (pr.H0 @ y)),
            status=sol.status,
            solve_time=time.perf_counter() - t0,
            iterations=sol.iterations,
            fallback=fallback,
            error_norm=float(np.sqrt((E * E).sum(axis=1).max())),
        )
