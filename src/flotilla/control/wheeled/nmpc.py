"""Nonlinear MPC of a unicycle on its path: the baseline for feedback linearization + linear MPC.

The same tracking problem as :mod:`flotilla.control.wheeled.fblin_mpc`, solved directly on
the unicycle kinematics with CasADi (multiple shooting, IPOPT). Decision
``(X_0 … X_p, U_0 … U_{c−1})`` with ``X_j = (x, y, θ)``, ``U_j = (v, ω)`` held over
each interval and ``U_j = U_{c−1}`` for ``j ≥ c``::

    min  Σ_{j=1..p} ‖p_j − p_r(t_j)‖²_{Q_p} + ‖v_{j−1} e(θ_j) − ṗ_r(t_j)‖²_{Q_v}
         + Σ_{j=0..c−1} ‖U_j − (v_r, ω_r)(t_j)‖²_R
    s.t. X_0 = x(t_k),   X_{j+1} = RK4(X_j, U_j; δ),   |v| ≤ v_max, |ω| ≤ ω_max

The penalty on position and velocity matches the linear MPC's ``z_e`` (a velocity
vector, so no heading wraps around); the input penalty is on the deviation from
the path's feedforward. The shooting intervals are integrated with the shared
:func:`~flotilla.models.discretize.rk4_step` on the model's CasADi expression. Each
update warm-starts IPOPT from the previous solution shifted by one interval.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flotilla.control.base import Controller, Inbox, MeasurementRequest, Observation, Plan
from flotilla.control.wheeled.fblin_mpc import UnicycleBroadcast
from flotilla.formation.paths import Path, feedforward_array
from flotilla.models.base import Array
from flotilla.models.discretize import rk4_step
from flotilla.models.unicycle import Unicycle
from flotilla.solvers.casadi_nlp import CasadiNLP


@dataclass(frozen=True)
class NMPCSettings:
    """Settings of the nonlinear MPC baseline.

    Parameters
    ----------
    update_period : float
        δ = Ts, s.
    prediction_horizon : int
        p (steps).
    control_horizon : int, optional
        c ≤ p (steps); default p.
    Q_position : ndarray, shape (2,)
        Diagonal weight on the position error.
    Q_velocity : ndarray, shape (2,)
        Diagonal weight on the velocity error.
    R : ndarray, shape (2,)
        Diagonal weight on ``(v − v_r, ω − ω_r)``.
    substeps : int
        RK4 steps per shooting interval.
    tol : float
        IPOPT tolerance.
    """

    update_period: float
    prediction_horizon: int = 5
    control_horizon: int | None = None
    Q_position: Array = field(default_factory=lambda: np.array([10.0, 10.0]))
    Q_velocity: Array = field(default_factory=lambda: np.array([1.0, 1.0]))
    R: Array = field(default_factory=lambda: np.array([0.01, 0.01]))
    substeps: int = 2
    tol: float = 1e-8

    @property
    def c(self) -> int:
        """The control horizon (steps)."""
        return self.prediction_horizon if self.control_horizon is None else self.control_horizon


class NMPCController(Controller):
    """Nonlinear MPC of one unicycle tracking a path (module docstring).

    Parameters
    ----------
    vehicle : str
    model : Unicycle
    settings : NMPCSettings
    path : Path
    reverse : bool
        Drive the path in reverse (the feedforward speed is negative).
    """

    def __init__(
        self,
        vehicle: str,
        model: Unicycle,
        settings: NMPCSettings,
        path: Path,
        reverse: bool = False,
    ) -> None:
        import casadi as ca

        s = settings
        p, c = s.prediction_horizon, s.c
        if not 1 <= c <= p:
            raise ValueError(
                f"need 1 <= control_horizon <= prediction_horizon, got c = {c}, p = {p}"
            )
        self.vehicle = vehicle
        self.vehicles = (vehicle,)
        self.model = model
        self.s = s
        self.update_period = dt = s.update_period
        self.path = path
        self.reverse = bool(reverse)
        self._p, self._c = p, c
        X = ca.SX.sym("X", 3, p + 1)
        U = ca.SX.sym("U", 2, c)
        x0 = ca.SX.sym("x0", 3)
        pr = ca.SX.sym("pr", 2, p)  # reference positions at t_1..t_p
        vr = ca.SX.sym("vr", 2, p)  # reference velocities at t_1..t_p
        ff = ca.SX.sym("ff", 2, c)  # feedforward (v_r, ω_r) at t_0..t_{c-1}
        Qp, Qv, Rw = (np.asarray(a, float).ravel() for a in (s.Q_position, s.Q_velocity, s.R))
        g = [X[:, 0] - x0]
        J: Any = 0
        for j in range(p):
            uj: Any = U[:, min(j, c - 1)]
            xj: Any = X[:, j]
            xn = rk4_step(model.f_casadi, xj, uj, dt, s.substeps)
            g.append(X[:, j + 1] - xn)
            ep = X[:2, j + 1] - pr[:, j]
            th = X[2, j + 1]
            ev = ca.vertcat(uj[0] * ca.cos(th), uj[0] * ca.sin(th)) - vr[:, j]
            J = (
                J
                + Qp[0] * ep[0] ** 2
                + Qp[1] * ep[1] ** 2
                + Qv[0] * ev[0] ** 2
                + Qv[1] * ev[1] ** 2
            )
        for j in range(c):
            du = U[:, j] - ff[:, j]
            J = J + Rw[0] * du[0] ** 2 + Rw[1] * du[1] ** 2
        w = ca.vertcat(ca.reshape(X, -1, 1), ca.reshape(U, -1, 1))
        par = ca.vertcat(x0, ca.reshape(pr, -1, 1), ca.reshape(vr, -1, 1), ca.reshape(ff, -1, 1))
        self._nlp = CasadiNLP(w, par, J, ca.vertcat(*g), tol=s.tol)
        self._nx = 3 * (p + 1)
        nw = self._nx + 2 * c
        self._lbx = np.full(nw, -np.inf)
        self._ubx = np.full(nw, np.inf)
        for j in range(c):
            k = self._nx + 2 * j
            self._lbx[k], self._ubx[k] = -model.v_max, model.v_max
            self._lbx[k + 1], self._ubx[k + 1] = -model.omega_max, model.omega_max
        self._zeros_g = np.zeros(3 * (p + 1))
        self._steps = np.arange(p + 1) * dt
        self.reset()

    def measurements(self) -> tuple[MeasurementRequest, ...]:
        return (MeasurementRequest("absolute", self.vehicle),)

    def reset(self) -> None:
        self._guess: Array | None = None
        self._k = 0

    def _parameters(self, t: float, x0: Array) -> tuple[Array, Array]:
        c = self._c
        ev = self.path.evaluate(np.asarray(t + self._steps, dtype=np.float64))
        _, v_r, w_r = feedforward_array(ev[:, 1], ev[:, 2], self.reverse)
        ff = np.column_stack([v_r[:c], w_r[:c]])
        # CasADi reshapes column-major: (x_1, y_1, x_2, y_2, ...), (v_0, ω_0, v_1, ω_1, ...)
        par = np.concatenate([x0, ev[1:, 0].ravel(), ev[1:, 1].ravel(), ff.ravel()])
        return par, ff

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        t_start = time.perf_counter()
        p, c, dt = self._p, self._c, self.update_period
        x0 = np.asarray(observation.absolute[self.vehicle], float)
        par, ff = self._parameters(t, x0)
        if self._guess is None:
            guess = np.concatenate([np.tile(x0, p + 1), ff.ravel()])
        else:
            guess = self._guess
            guess[:3] = x0
        x_init = np.minimum(np.maximum(guess, self._lbx), self._ubx)
        sol = self._nlp.solve(par, x_init, self._lbx, self._ubx, self._zeros_g, self._zeros_g)
        fallback = not sol.status.ok
        if fallback:
            if self._guess is not None:
                wsol = self._guess
            else:
                wsol = guess
        else:
            wsol = sol.x
        Uopt = wsol[self._nx :].reshape(c, 2)
        v, om = self.model.saturate(float(Uopt[0, 0]), float(Uopt[0, 1]))
        # warm start of the next update: shift states and inputs by one interval
        X = wsol[: self._nx].reshape(p + 1, 3)
        nxt = np.empty_like(wsol)
        nxt[: 3 * p] = X[1:].ravel()
        nxt[3 * p : self._nx] = X[-1]
        Un = np.vstack([Uopt[1:], Uopt[-1:]]) if c > 1 else Uopt.copy()
        nxt[self._nx :] = Un.ravel()
        self._guess = nxt
        self._k += 1
        controls = Uopt.copy()
        controls[0] = (v, om)
        msg = UnicycleBroadcast(self.vehicle, t + dt, dt, controls[:1].copy(), self._k, v, 0.0, om)
        elapsed = time.perf_counter() - t_start
        cost = sol.cost if math.isfinite(sol.cost) else float("nan")
        ep = X[1:, :2] - par[3 : 3 + 2 * p].reshape(p, 2)
        enorm = float(np.sqrt((ep * ep).sum(axis=1).max()))
        return Plan(
            self.vehicles,
            t,
            controls[:, None, :],
            cost,
            float("nan"),
            sol.status,
            elapsed,
            sol.iterations,
            fallback,
            (msg,),
            enorm,
        )

    def __repr__(self) -> str:
        return f"NMPCController({self.vehicle!r}, p={self._p}, c={self._c})"


__all__ = ["NMPCController", "NMPCSettings"]
