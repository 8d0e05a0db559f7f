"""The nonlinear MPC baseline: its NLP against an independent solve, and the closed loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize
from tests.conftest import requires_casadi

from flotilla.control.base import Inbox, Observation
from flotilla.formation.leader_frame import LeaderFrameFormation
from flotilla.formation.paths import Circle, FigureEight, feedforward_array
from flotilla.models.discretize import rk4_step
from flotilla.models.unicycle import Unicycle
from flotilla.sim.network import Network
from flotilla.sim.sensors import NoiseSpec, Sensors
from flotilla.sim.simulator import Simulator

pytestmark = requires_casadi


def _ctrl(path, model=None, **kw):
    from flotilla.control.wheeled.nmpc import NMPCController, NMPCSettings

    return NMPCController("1", model or Unicycle(1.0, math.pi), NMPCSettings(0.05, **kw), path)


def _single_shooting_cost(ctrl, t: float, x0: np.ndarray, U: np.ndarray) -> float:
    """The NMPC cost by numpy RK4 on the unicycle (no CasADi, no multiple shooting)."""
    s, p, c, dt = ctrl.s, ctrl._p, ctrl._c, ctrl.update_period
    ts = t + dt * np.arange(p + 1)
    ev = ctrl.path.evaluate(ts)
    _, vr, wr = feedforward_array(ev[:, 1], ev[:, 2])
    U = U.reshape(c, 2)
    x, J = np.asarray(x0, float), 0.0
    for j in range(p):
        u = U[min(j, c - 1)]
        x = rk4_step(ctrl.model.f, x, u, dt, s.substeps)
        ep = x[:2] - ev[j + 1, 0]
        ev_ = u[0] * np.array([math.cos(x[2]), math.sin(x[2])]) - ev[j + 1, 1]
        J += s.Q_position @ ep**2 + s.Q_velocity @ ev_**2
    for j in range(c):
        J += s.R @ (U[j] - (vr[j], wr[j])) ** 2
    return float(J)


@pytest.mark.parametrize("kw", [{}, {"control_horizon": 2, "prediction_horizon": 8}])
def test_nlp_matches_an_independent_single_shooting_solve(kw: dict) -> None:
    path = FigureEight((1.1, 0.9), (0.7, 0.7), 30.0)
    ctrl = _ctrl(path, **kw)
    x0 = np.array([1.0, 0.7, math.radians(45)])
    plan = ctrl.plan(0.0, Observation(0.0, {"1": x0}), Inbox())
    assert plan.status.ok
    U = plan.controls[:, 0, :].ravel()
    c = ctrl._c
    m = ctrl.model
    ref = minimize(lambda u: _single_shooting_cost(ctrl, 0.0, x0, u), U * 0 + 0.3,
                   bounds=[(-m.v_max, m.v_max), (-m.omega_max, m.omega_max)] * c,
                   method="L-BFGS-B", options={"ftol": 1e-15, "gtol": 1e-11})  # fmt: skip
    np.testing.assert_allclose(U, ref.x, atol=2e-4)
    assert plan.cost == pytest.approx(_single_shooting_cost(ctrl, 0.0, x0, U), rel=1e-6)


def _run(ctrl, path, x0, T):
    model = ctrl.model
    form = LeaderFrameFormation(("1",), {}, {"1": path}, {})
    sim = Simulator(model, form, ("1",), np.atleast_2d(x0), [ctrl],
                    Sensors(model, ("1",), NoiseSpec(), NoiseSpec(), 0), Network(), T, 0.05, 0.005)  # fmt: skip
    return sim.run()


def test_started_on_a_circle_the_error_stays_near_zero() -> None:
    path = Circle((0.0, 0.0), 1.0, 0.25)
    r = _run(_ctrl(path), path, path.pose(np.array([0.0]))[0], 5.0)
    e = np.linalg.norm(r.states[:, 0, :2] - path.evaluate(r.times)[:, 0], axis=1)
    assert e.max() < 1e-6
    assert r.fallbacks.sum() == 0


def test_tracks_the_figure_eight_within_the_input_limits() -> None:
    path = FigureEight((1.1, 0.9), (0.7, 0.7), 30.0)
    model = Unicycle(0.4, 1.0)
    r = _run(_ctrl(path, model, R=np.array([0.01, 0.01])), path, [1.0, 0.7, math.radians(45)], 15.0)
    e = np.linalg.norm(r.states[:, 0, :2] - path.evaluate(r.times)[:, 0], axis=1)
    # the lobes of the eight turn faster than 1 rad/s: the saturated robot lags a little there
    assert e[r.times > 8].max() < 0.03
    assert e[-1] < 2e-3
    assert np.abs(r.inputs[:, 0, 0]).max() <= 0.4 + 1e-9
    assert np.abs(r.inputs[:, 0, 1]).max() <= 1.0 + 1e-9
