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
from flotilla.control.drhc.structure import DRHCSettings
from flotilla.control.keepout.centralized import JointAvoidance, JointPlanes, joint_half_planes
from flotilla.control.keepout.rows import SLACK_WEIGHT, solve_with_rows, with_limits
from flotilla.control.keepout.settings import AvoidanceSettings
from flotilla.control.mpc.condensed import CondensedProblem, discretize_interval
from flotilla.control.mpc.prediction import PredictionModel
from flotilla.control.mpc.state_limits import LimitedQP, LimitRows, fleet_limit_rows
from flotilla.control.mpc.terminal import terminal_ingredients
from flotilla.formation.graph import LeaderFollowerGraph
from flotilla.formation.reference import OffsetSchedule, Reference
from flotilla.models.base import Array, LinearModel
from flotilla.solvers.base import QP, SolveStatus, make_solver
from flotilla.solvers.osqp_backend import DEFAULTS as OSQP_DEFAULTS
from flotilla.solvers.osqp_backend import OSQPWorkspace

#: Clarabel's settings for the sparse centralized MPC's updates with keep-out rows
CLARABEL_ROWS = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "verbose": False}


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
        avoidance: tuple[Mapping[str, float], Any, AvoidanceSettings] | None = None,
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
                    terminal_ingredients(base.A, base.B, Q, R, settings.update_period).P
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
        self._qp0 = QP(pr.H, np.zeros(pr.nu), np.full(pr.nu, -umax), np.full(pr.nu, umax))
        self._solver.setup(self._qp0)
        self._pos = np.asarray(base.position_indices)
        self._vel = np.asarray(base.velocity_indices, dtype=int)
        # keep-out rows (flotilla.control.keepout): (radii, obstacles, settings)
        self._avoid = None if avoidance is None else JointAvoidance(self, self.vehicles, *avoidance)
        # state limits (flotilla.control.mpc.state_limits) on every vehicle's predicted states
        self._solver_name = solver
        self.limits: LimitRows | None = None
        self._limited: LimitedQP | None = None
        lim = settings.limits
        if lim is not None and lim.active:
            from dataclasses import replace

            Zs = pr.Z.reshape(N + 1, V * n, -1)
            uidx = (np.arange(N)[:, None, None] * V * m + np.arange(V)[None, :, None] * m
                    + np.arange(m)[None, None, :])
            self.limits = fleet_limit_rows(
                replace(lim, u_max=settings.u_max), base, settings.update_period,
                Zs[1:, :, : pr.nu], Zs[1:, :, pr.nu :], V, uidx,
            )
            self._limited = LimitedQP(pr.H, self._qp0.lb, self._qp0.ub, self.limits, solver, lim.penalty)

    def reset(self) -> None:
        """Forget the solver's warm start (set the QP up again) and the keep-out state."""
        self._solver.setup(self._qp0)
        if getattr(self, "_limited", None) is not None:
            assert self.limits is not None and self.s.limits is not None
            qp = self._qp0
            self._limited = LimitedQP(qp.H, qp.lb, qp.ub, self.limits, self._solver_name, self.s.limits.penalty)
        if getattr(self, "_avoid", None) is not None:
            self._avoid.reset()  # type: ignore[union-attr]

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
        rows = None
        sol: Any  # a backend's Solution, or a RowSolution with keep-out rows
        if self._avoid is not None:
            x0 = z0.reshape(self._V, self._n)[:, self._pos]
            rows = self._avoid.rows(x0, p)
        lim = self._limited
        if rows is not None and (rows.count or lim is not None):
            assert self._solver.qp is not None and self._avoid is not None
            qp = self._solver.qp
            soft = False
            if lim is not None:
                soft = lim.rows.outside(p)
                rows = with_limits(rows, lim.rows, p, soft, lim.penalty)
            sol = solve_with_rows(pr.H, pr.F @ p, qp.lb, qp.ub, rows, self._avoid.s)
            if lim is not None:
                if not sol.status.ok and not soft:  # no input keeps the bound: soft, once
                    lim.counts["retried"] += 1
                    rows = with_limits(rows, lim.rows, p, True, lim.penalty)
                    sol = solve_with_rows(pr.H, pr.F @ p, qp.lb, qp.ub, rows, self._avoid.s)
                else:
                    lim.counts["soft" if soft else "hard"] += 1
        elif lim is not None:
            qp = self._qp0
            sol = lim.solve(pr.F @ p, qp.lb, qp.ub, p)
        else:
            self._solver.update(f=pr.F @ p)
            sol = self._solver.solve()
        fallback = not sol.status.ok
        U = np.zeros(pr.nu) if fallback else sol.x
        if self._avoid is not None:
            self._avoid.remember(U, p)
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


class SparseCentralizedMPC(Controller):
    """Centralized MPC in the sparse (multiple-shooting) form, for large fleets.

    Decision variables are every vehicle's states ``x_{i,0..N}`` and inputs
    ``u_{i,0..N−1}``; the dynamics are equality constraints and the cost is the same
    exact ZOH integral as the condensed form, assembled term by term from each
    vehicle's (leader) or each pair's (follower) interval matrices, so the Hessian
    has a few dense blocks per vehicle and OSQP's sparse factorization scales
    linearly with the fleet. Per update only the linear term (from the
    references) and the initial-state bounds change.

    Keep-out (``avoidance``): the rows of :func:`~flotilla.control.keepout.centralized.joint_half_planes`
    (the condensed form's, linearized about the previous joint plan, pairs within the sensing
    radius from a :class:`scipy.spatial.cKDTree`) become sparse rows of OSQP's constraint
    matrix on the position entries of the states (the assumed tail's step ``N + 1`` on
    ``A_d x_N``), soft with one slack per pair and per vehicle and obstacle (cost
    ``ρ s + ½ w s²``, ``s ≥ 0``, as :func:`~flotilla.control.keepout.rows.solve_with_rows`) or
    hard. While the rows' pattern (pairs, obstacles in range, so rows and slacks) stays the
    same, only the matrix's values, the bounds and the linear term are updated and OSQP keeps
    its factorization's pattern and warm start; when it changes the problem is set up again
    (counted in :attr:`counts`, timed in :attr:`setup_time`).

    Parameters
    ----------
    graph, base, settings, references, offsets
        As :class:`CentralizedMPC`.
    solver_settings : dict, optional
        OSQP settings.
    avoidance : (mapping of str to float, obstacles, AvoidanceSettings), optional
        Radii, obstacles and the keep-out settings.
    row_solver : {"clarabel", "osqp"}
        The backend of the updates with keep-out rows. OSQP (ADMM) needs thousands of
        iterations once pair rows are active (1,700–4,700 at 1e-9 on a 6-vehicle swap, ~30–160
        ms per update), Clarabel's interior point ~13 (~15 ms), so Clarabel is the default;
        updates without rows stay on OSQP.
    """

    def __init__(
        self,
        graph: LeaderFollowerGraph,
        base: LinearModel,
        settings: DRHCSettings,
        references: Mapping[str, Reference],
        offsets: OffsetSchedule,
        solver_settings: dict[str, Any] | None = None,
        avoidance: tuple[Mapping[str, float], Any, AvoidanceSettings] | None = None,
        row_solver: str = "clarabel",
    ) -> None:
        import scipy.sparse as sp

        if row_solver not in ("osqp", "clarabel"):
            raise ValueError(f"row_solver must be 'osqp' or 'clarabel', got {row_solver!r}")
        self.row_solver = row_solver

        self.graph, self.base, self.s = graph, base, settings
        self.vehicles = graph.vehicles
        self.neighbors = ()
        self.update_period = settings.update_period
        self.references, self.offsets = references, offsets
        V, n, m, Nh = len(self.vehicles), base.n_x, base.n_u, settings.horizon_steps
        self._V, self._n, self._m, self._N = V, n, m, Nh
        dt = settings.update_period
        R = settings.R if settings.R is not None else np.eye(m)
        nb = (Nh + 1) * n + Nh * m
        self._nb = nb
        index = {v: k for k, v in enumerate(self.vehicles)}
        ar = np.arange(V)
        xi = lambda v, k: v[:, None] * nb + k * n + np.arange(n)[None, :]  # noqa: E731
        ui = lambda v, k: v[:, None] * nb + (Nh + 1) * n + k * m + np.arange(m)[None, :]  # noqa: E731
        ci = lambda v, k: (v[:, None] * (Nh + 1) + k) * n + np.arange(n)[None, :]  # noqa: E731
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        vals: list[np.ndarray] = []
        grows: list[np.ndarray] = []
        gcols: list[np.ndarray] = []
        gvals: list[np.ndarray] = []
        krows: list[np.ndarray] = []
        kcols: list[np.ndarray] = []
        kvals: list[np.ndarray] = []

        def add(Wfull: Array, nd: int, dec: np.ndarray, par: np.ndarray) -> None:
            """Add terms  d' Wdd d + 2 d' Wdp c + c' Wpp c  for every row of dec/par."""
            Wdd, Wdp, Wpp = Wfull[:nd, :nd], Wfull[:nd, nd:], Wfull[nd:, nd:]
            T = dec.shape[0]
            rows.append(np.repeat(dec, nd, axis=1).ravel())
            cols.append(np.tile(dec, (1, nd)).ravel())
            vals.append(np.tile(Wdd.ravel(), T))
            grows.append(np.repeat(dec, par.shape[1], axis=1).ravel())
            gcols.append(np.tile(par, (1, nd)).ravel())
            gvals.append(np.tile(2.0 * Wdp.ravel(), T))
            krows.append(np.repeat(par, par.shape[1], axis=1).ravel())
            kcols.append(np.tile(par, (1, par.shape[1])).ravel())
            kvals.append(np.tile(Wpp.ravel(), T))

        leaders = np.array([index[v] for v in self.vehicles if graph.is_leader(v)], dtype=int)
        fol = np.array([index[v] for v in self.vehicles if not graph.is_leader(v)], dtype=int)
        led = np.array(
            [index[graph.leader_of[v]] for v in self.vehicles if not graph.is_leader(v)], dtype=int
        )
        I, Z = np.eye(n), np.zeros
        for kind, Q in (("leader", settings.Q), ("follower", settings.Q_rel)):
            Q = np.eye(n) if Q is None else np.asarray(Q, float)
            if kind == "leader":
                if leaders.size == 0:
                    continue
                iv = discretize_interval(PredictionModel.leader(base), Q, R, dt)
                W = np.block([[iv.Qd, iv.Md], [iv.Md.T, iv.Rd]])  # over (z, c, u)
                # (z, c, u) from (dec = (x, u), par = c)
                S = np.block(
                    [
                        [I, Z((n, m)), Z((n, n))],
                        [Z((n, n)), Z((n, m)), I],
                        [Z((m, n)), np.eye(m), Z((m, n))],
                    ]
                )
                Wf = S.T @ W @ S
                for k in range(Nh):
                    add(Wf, n + m, np.hstack([xi(leaders, k), ui(leaders, k)]), ci(leaders, k))
                P = self._terminal_weight(Q, R)
                St = np.hstack([I, -I])  # e = x - c over (dec = x, par = c)
                add(St.T @ P @ St, n, xi(leaders, Nh), ci(leaders, Nh))
            else:
                if fol.size == 0:
                    continue
                iv = discretize_interval(PredictionModel.relative(base), Q, R, dt)
                W = np.block([[iv.Qd, iv.Md], [iv.Md.T, iv.Rd]])  # over (z, c, u_i, u_j)
                # (z, c, u_i, u_j) from (dec = (x_i, x_j, u_i, u_j), par = c)
                S = np.zeros((2 * n + 2 * m, 2 * n + 2 * m + n))
                S[:n, :n], S[:n, n : 2 * n] = I, -I
                S[n : 2 * n, 2 * n + 2 * m :] = I
                S[2 * n :, 2 * n : 2 * n + 2 * m] = np.eye(2 * m)
                Wf = S.T @ W @ S
                for k in range(Nh):
                    dec = np.hstack([xi(fol, k), xi(led, k), ui(fol, k), ui(led, k)])
                    add(Wf, 2 * n + 2 * m, dec, ci(fol, k))
                P = self._terminal_weight(Q, R)
                St = np.hstack([I, -I, -I])  # e = x_i - x_j - c
                add(St.T @ P @ St, 2 * n, np.hstack([xi(fol, Nh), xi(led, Nh)]), ci(fol, Nh))
        nvar, npar = V * nb, V * (Nh + 1) * n
        Hs = sp.coo_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(nvar, nvar)
        ).tocsc()
        self._H = 0.5 * (Hs + Hs.T)
        self._G = sp.coo_matrix(
            (np.concatenate(gvals), (np.concatenate(grows), np.concatenate(gcols))),
            shape=(nvar, npar),
        ).tocsr()
        self._K = sp.coo_matrix(
            (np.concatenate(kvals), (np.concatenate(krows), np.concatenate(kcols))),
            shape=(npar, npar),
        ).tocsr()
        Ad, Bd = base.discretize(dt)
        blocks = []
        # initial states: x_{i,0} = x0 (bounds updated per update)
        A0 = sp.coo_matrix(
            (np.ones(V * n), (np.arange(V * n), xi(ar, 0).ravel())), shape=(V * n, nvar)
        )
        blocks.append(A0)
        # dynamics: x_{k+1} - Ad x_k - Bd u_k = 0
        drow, dcol, dval = [], [], []
        r0 = 0
        for k in range(Nh):
            rr = r0 + ar[:, None] * n + np.arange(n)[None, :]  # (V, n)
            xk, uk = xi(ar, k), ui(ar, k)
            for r_, c_, v_ in (
                (rr, xi(ar, k + 1), np.ones(V * n)),  # + x_{k+1}
                (
                    np.repeat(rr, n, axis=1),
                    np.tile(xk, (1, n)),
                    np.tile(-Ad.ravel(), V),
                ),  # - Ad x_k
                (
                    np.repeat(rr, m, axis=1),
                    np.tile(uk, (1, n)),
                    np.tile(-Bd.ravel(), V),
                ),  # - Bd u_k
            ):
                drow.append(r_.ravel())
                dcol.append(c_.ravel())
                dval.append(v_)
            r0 += V * n
        blocks.append(
            sp.coo_matrix(
                (np.concatenate(dval), (np.concatenate(drow), np.concatenate(dcol))),
                shape=(Nh * V * n, nvar),
            )
        )
        lower = [np.zeros(V * n), np.zeros(Nh * V * n)]
        upper = [np.zeros(V * n), np.zeros(Nh * V * n)]
        if settings.u_max is not None:
            uidx = np.concatenate([ui(ar, k).ravel() for k in range(Nh)])
            blocks.append(
                sp.coo_matrix(
                    (np.ones(uidx.size), (np.arange(uidx.size), uidx)), shape=(uidx.size, nvar)
                )
            )
            lower.append(np.full(uidx.size, -settings.u_max))
            upper.append(np.full(uidx.size, settings.u_max))
        # state limits (flotilla.control.mpc.state_limits): speed polytope and workspace rows on
        # the state (or input) entries, one slack per vehicle and step after the states and
        # inputs, pinned at 0 (rows of 0 ≤ σ ≤ 0) unless a measured state is outside the bound
        self._nl = 0
        self.limit_counts = {"hard": 0, "soft": 0, "retried": 0}
        lim = settings.limits
        if lim is not None and lim.active:
            ncols = V * nb
            LA, Lh, Lk = self._limit_rows(lim, xi, ui, ncols)
            L = V * Nh
            self._nl = L
            blocks = [sp.hstack([b_, sp.csc_matrix((b_.shape[0], L))]) for b_ in blocks]
            E = sp.csc_matrix((np.ones(Lk.size), (np.arange(Lk.size), Lk)), shape=(Lk.size, L))
            blocks.append(sp.hstack([LA, -E]))
            blocks.append(sp.hstack([sp.csc_matrix((L, ncols)), sp.identity(L)]))
            lower += [np.full(Lh.size, -np.inf), np.zeros(L)]
            upper += [Lh, np.zeros(L)]
        self._A = sp.vstack(blocks, format="csc")
        self._l, self._u = np.concatenate(lower), np.concatenate(upper)
        opts = dict(OSQP_DEFAULTS)
        opts.update(solver_settings or {})
        self._opts = opts
        self._P = sp.triu(2.0 * self._H, format="csc")
        if self._nl:
            self._P = sp.block_diag([self._P, SLACK_WEIGHT * sp.identity(self._nl)], format="csc")
            self._penalty = np.full(self._nl, lim.penalty if lim is not None else 0.0)
        self._osqp = OSQPWorkspace(self._P, np.zeros(nvar + self._nl), self._A, self._l, self._u, **opts)
        self._uidx = np.stack([ui(ar, k) for k in range(Nh)])  # (Nh, V, m)
        self._pos = list(base.position_indices)
        self._vel = list(base.velocity_indices)
        self._Ad = Ad
        # keep-out rows (flotilla.control.keepout.centralized.joint_half_planes): (radii, obstacles, settings)
        self.avoid: AvoidanceSettings | None = None if avoidance is None else avoidance[2]
        if avoidance is not None:
            self._radii = np.array([float(avoidance[0][v]) for v in self.vehicles])
            self._obstacles = tuple(avoidance[1]) if avoidance[2].obstacles else ()
        self.counts = {"setups": 0, "updates": 0, "plain": 0}
        self.setup_time = 0.0
        self.rows_last = 0
        self.last_planes: JointPlanes | None = None
        self._reset_rows()

    def _clarabel(self, P: Any, q: Array, A: Any, lower: Array, upper: Array, keep: int) -> tuple[Array | None, SolveStatus, int]:
        """One Clarabel solve of ``min ½ yᵀ P̄ y + qᵀ y, lower ≤ A y ≤ upper`` (``P`` upper triangular): the first ``keep`` entries."""
        import scipy.sparse as sp

        n_all = A.shape[1]
        full = P + P.T - sp.diags(P.diagonal())  # the symmetric Hessian of ½ yᵀ H y
        qp = QP(full, q, np.full(n_all, -np.inf), np.full(n_all, np.inf), A, lower, upper)
        backend = make_solver("clarabel", **CLARABEL_ROWS)
        backend.setup(qp)
        self.counts["setups"] += 1
        sol = backend.solve()  # (its set-up is part of its solve)
        if not sol.status.ok:
            return None, sol.status, sol.iterations
        return np.asarray(sol.x)[:keep], sol.status, sol.iterations

    def _limit_rows(self, lim: Any, xi: Any, ui: Any, ncols: int) -> tuple[Any, Array, Array]:
        """The state-limit rows on the sparse variables: ``(A, upper, slack of each row)``."""
        import scipy.sparse as sp

        from flotilla.control.mpc.state_limits import speed_polytope

        base, dt = self.base, self.s.update_period
        V, Nh = self._V, self._N
        pos = list(base.position_indices)
        vel = list(base.velocity_indices)
        d = len(pos)
        rows, cols, vals, up, slack = [], [], [], [], []
        r = 0
        ar = np.arange(V)
        self._speed_check = bool(vel) and lim.v_max is not None
        if lim.v_max is not None:
            F, c = speed_polytope(d, lim.tolerance)
            for k in range(1, Nh + 1):
                # velocity entries of x_{v,k} (or the input u_{v,k−1} of a single integrator)
                idx = xi(ar, k)[:, vel] if vel else ui(ar, k - 1)[:, :d]  # (V, d)
                for f in range(F.shape[0]):
                    rows.append(np.repeat(r + ar, d))
                    cols.append(idx.ravel())
                    vals.append(np.tile(F[f], V))
                    up.append(np.full(V, c * lim.v_max))
                    slack.append(ar * Nh + (k - 1))
                    r += V
        self._box = None
        if lim.workspace is not None:
            w = np.asarray(lim.workspace, float)
            m_ = lim.box_margin(dt, bool(vel))
            box = np.column_stack([w[:, 0] + m_, w[:, 1] - m_])
            self._box = box
            for k in range(1, Nh + 1):
                idx = xi(ar, k)[:, pos]
                for a in range(d):
                    for sign, bound in ((1.0, box[a, 1]), (-1.0, -box[a, 0])):
                        rows.append(r + ar)
                        cols.append(idx[:, a])
                        vals.append(np.full(V, sign))
                        up.append(np.full(V, bound))
                        slack.append(ar * Nh + (k - 1))
                        r += V
        A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(r, ncols))
        return A, np.concatenate(up), np.concatenate(slack).astype(np.intp)

    def _limits_outside(self, x0: Array) -> bool:
        """Whether a measured state is outside the state limits (their rows then go soft)."""
        from flotilla.control.mpc.state_limits import INSIDE_TOL

        lim = self.s.limits
        X = x0.reshape(self._V, self._n)
        if lim is not None and lim.v_max is not None and self._speed_check:
            sp_ = np.linalg.norm(X[:, self._vel], axis=1)
            if np.any(sp_ > lim.v_max * (1 + INSIDE_TOL) + INSIDE_TOL):
                return True
        if self._box is not None:
            P = X[:, self._pos]
            return bool(np.any(P < self._box[:, 0] - INSIDE_TOL) or np.any(P > self._box[:, 1] + INSIDE_TOL))
        return False

    def _reset_rows(self) -> None:
        self.prev: Array | None = None  # (N + 1, V, d): the linearization point
        self._row_solver: Any = None
        self._row_pattern: tuple[Any, ...] | None = None
        self._row_x: Array | None = None

    def reset(self) -> None:
        """Forget OSQP's warm start and adapted step (set the QP up again), and the keep-out state."""
        self._osqp = OSQPWorkspace(self._P, np.zeros(self._P.shape[0]), self._A, self._l, self._u, **self._opts)
        self._reset_rows()
        self.limit_counts = {"hard": 0, "soft": 0, "retried": 0}

    # -- keep-out ---------------------------------------------------------------------------
    def positions(self, y: Array) -> Array:
        """Every vehicle's positions at steps 1..N+1 of a plan ``y`` (the last with zero input), (N + 1, V, d)."""
        V, n, Nh, nb = self._V, self._n, self._N, self._nb
        X = y[: V * nb].reshape(V, nb)[:, : (Nh + 1) * n].reshape(V, Nh + 1, n)
        P = np.empty((Nh + 1, V, len(self._pos)))
        P[:Nh] = X[:, 1:, :][:, :, self._pos].transpose(1, 0, 2)
        P[Nh] = (X[:, Nh] @ self._Ad.T)[:, self._pos]
        return P

    def _hold_still(self, x0: Array) -> Array:
        """The positions at steps 1..N+1 with zero input from the states ``x0`` (V, n)."""
        out = np.empty((self._N + 1, self._V, len(self._pos)))
        x = x0
        for k in range(self._N + 1):
            x = x @ self._Ad.T
            out[k] = x[:, self._pos]
        return out

    def row_matrix(self, jp: JointPlanes) -> tuple[Any, Array]:
        """The rows as a sparse matrix on the decision vector (without slacks) and their lower bounds."""
        import scipy.sparse as sp

        n, Nh, nb = self._n, self._N, self._nb
        R = jp.count
        pos = np.asarray(self._pos, dtype=int)
        # a row's coefficients on the full state of the step it constrains (explicit zeros kept,
        # so that the pattern only depends on which vehicles and steps have rows)
        coef = np.zeros((R, n))
        tail = jp.steps >= Nh
        coef[np.ix_(~tail, pos)] = jp.normals[~tail]
        if np.any(tail):
            coef[tail] = jp.normals[tail] @ self._Ad[pos, :]
        kk = np.minimum(jp.steps + 1, Nh)
        rows, cols, vals = [], [], []
        for who, sign in ((jp.first, 1.0), (jp.second, -1.0)):
            use = who >= 0
            base = who[use] * nb + kk[use] * n
            rows.append(np.repeat(np.nonzero(use)[0], n))
            cols.append((base[:, None] + np.arange(n)[None, :]).ravel())
            vals.append(sign * coef[use].ravel())
        A = sp.csc_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(R, self._V * nb + self._nl)
        )
        return A, jp.lower.copy()

    def _solve_rows(self, q: Array, jp: JointPlanes) -> tuple[Array | None, SolveStatus, int]:
        """The QP with the keep-out rows (and slacks): set up when the pattern changed, else updated."""
        import scipy.sparse as sp

        assert self.avoid is not None
        s = self.avoid
        nvar = self._V * self._nb
        Ar, lo = self.row_matrix(jp)
        R = jp.count
        soft = s.mode != "hard"
        ns = int(jp.groups.max()) + 1 if soft and R else 0
        if ns:
            S = sp.csc_matrix((np.ones(R), (np.arange(R), jp.groups)), shape=(R, ns))
            A = sp.bmat(
                [[self._A, None], [Ar, S], [None, sp.identity(ns, format="csc")]], format="csc"
            )
            P = sp.block_diag([self._P, SLACK_WEIGHT * sp.identity(ns)], format="csc")
            qq = np.concatenate([q, np.full(ns, s.penalty)])
            lower = np.concatenate([self._l, lo, np.zeros(ns)])
            upper = np.concatenate([self._u, np.full(R + ns, np.inf)])
        else:
            A = sp.vstack([self._A, Ar], format="csc")
            P, qq = self._P, q
            lower = np.concatenate([self._l, lo])
            upper = np.concatenate([self._u, np.full(R, np.inf)])
        A.sort_indices()
        if self.row_solver == "clarabel":  # an interior point: set up and solved at every update
            return self._clarabel(P, qq, A, lower, upper, nvar + self._nl)
        pattern = (A.shape, ns, A.indptr.tobytes(), A.indices.tobytes())
        if self._row_solver is not None and pattern == self._row_pattern:
            self._row_solver.update(q=qq, l=lower, u=upper, Ax=A.data)
            self.counts["updates"] += 1
        else:
            t0 = time.perf_counter()
            self._row_solver = OSQPWorkspace(P, qq, A, lower, upper, **self._opts)
            self.setup_time += time.perf_counter() - t0
            self.counts["setups"] += 1
            self._row_pattern = pattern
            if self._row_x is not None:  # warm start from the last plan (slacks at zero)
                x = np.zeros(nvar + self._nl + ns)
                x[: nvar + self._nl] = self._row_x[: nvar + self._nl]
                self._row_solver.warm_start(x)
        y, status, iters = self._row_solver.solve()
        if not status.ok or y is None:
            return None, status, iters
        self._row_x = y
        return y[:nvar], status, iters

    def _terminal_weight(self, Q: Array, R: Array) -> Array:
        if self.s.terminal_cost == "riccati":
            return terminal_ingredients(
                self.base.A, self.base.B, Q, R, self.s.update_period
            ).P
        return self.s.P if self.s.P is not None else np.eye(self.base.n_x)

    def measurements(self) -> tuple[MeasurementRequest, ...]:
        return tuple(MeasurementRequest("absolute", v) for v in self.vehicles)

    def _references(self, t: float) -> Array:
        V, n, Nh, dt = self._V, self._n, self._N, self.update_period
        d = len(self._pos)
        c = np.zeros((V, Nh + 1, n))
        for k, v in enumerate(self.vehicles):
            if self.graph.is_leader(v):
                ref = self.references[v].sample(t, dt, Nh + 1, self.s.preview)
                c[k][:, self._pos] = ref[:, :d]
                if self._vel:
                    c[k][:, self._vel] = ref[:, d : 2 * d]
            else:
                c[k][:, self._pos] = self.offsets.sample(v, t, dt, Nh + 1, self.s.preview)
        return c.ravel()

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        t0 = time.perf_counter()
        V, n = self._V, self._n
        x0 = np.concatenate([observation.absolute[v] for v in self.vehicles])
        c = self._references(t)
        q0 = self._G @ c
        q = np.concatenate([q0, self._penalty]) if self._nl else q0
        self._l[: V * n] = x0
        self._u[: V * n] = x0
        soft = False
        if self._nl:
            soft = self._limits_outside(x0)
            self._u[-self._nl :] = np.inf if soft else 0.0
        jp = None
        if self.avoid is not None:
            X0 = x0.reshape(V, n)
            prev = self._hold_still(X0) if self.prev is None else self.prev
            jp = joint_half_planes(X0[:, self._pos], prev, self._radii, self._obstacles, self.avoid, self.update_period)
            self.last_planes = jp
            self.rows_last = jp.count
        for attempt in range(2):
            if jp is not None and jp.count:
                ys, status, iters = self._solve_rows(q, jp)
                fallback = ys is None
                y = np.zeros(V * self._nb + self._nl) if ys is None else ys
            elif self._nl and self.row_solver == "clarabel":
                # OSQP needs thousands of iterations once limit rows are active (1,850 median on a
                # three-vehicle run at 1e-9, 22,000 with a workspace): the interior point, as for keep-out rows
                ys, status, iters = self._clarabel(self._P, q, self._A, self._l, self._u, V * self._nb)
                fallback = ys is None
                y = np.zeros(V * self._nb) if ys is None else ys
            else:
                self._osqp.update(q=q, l=self._l, u=self._u)
                yp, status, iters = self._osqp.solve()
                self.counts["plain"] += 1
                fallback = not status.ok or yp is None
                y = np.zeros(V * self._nb + self._nl) if fallback or yp is None else yp
            if not self._nl or soft or not fallback or attempt:
                break
            # no input keeps the state limits (with the other constraints): soft, once
            self.limit_counts["retried"] += 1
            soft = True
            self._u[-self._nl :] = np.inf
        if self._nl and not fallback:
            self.limit_counts["soft" if soft else "hard"] += 1
        y = y[: V * self._nb]
        if self.avoid is not None:
            # the next update's linearization point: this plan (zero input where it failed), shifted
            P = self._hold_still(x0.reshape(V, n)) if fallback else self.positions(y)
            self.prev = np.concatenate([P[1:], P[-1:]], axis=0)
        controls = y[self._uidx]
        elapsed = time.perf_counter() - t0
        cost = float(y @ (self._H @ y) + q0 @ y + c @ (self._K @ c))
        return Plan(
            self.vehicles,
            t,
            controls,
            cost,
            float("nan"),
            status,
            elapsed,
            iters,
            fallback,
        )
