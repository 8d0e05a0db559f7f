"""The public API: what the docs name is importable, and a run made by hand gets its metrics."""

from __future__ import annotations

import numpy as np

from flotilla import metrics
from flotilla.control import (  # the names the README and docs/extending.md use
    BatchedDRHC,
    CentralizedMPC,
    ConsensusController,
    Controller,
    DRHCController,
    DRHCSettings,
    FBLinMPCController,
    FukushimaFollower,
    NMPCController,
    SolveStatus,
    SparseCentralizedMPC,
    check_controller,
)
from flotilla.families import Family, FleetParts, make_meta, register, unregister
from flotilla.formation import (
    Formation,
    LeaderFollowerGraph,
    OffsetSchedule,
    PiecewiseLinearReference,
)
from flotilla.models import DoubleIntegrator
from flotilla.sim import Network, NoiseSpec, Sensors, Simulator


def test_the_documented_names_are_exported() -> None:
    for cls in (BatchedDRHC, CentralizedMPC, ConsensusController, DRHCController, FBLinMPCController,
                FukushimaFollower, NMPCController, SparseCentralizedMPC):  # fmt: skip
        assert issubclass(cls, Controller)
    assert SolveStatus.OPTIMAL.ok and callable(check_controller)
    assert all(callable(f) for f in (make_meta, register, unregister)) and FleetParts and Family


def test_metrics_of_a_run_made_by_hand() -> None:
    """No meta at all: the common metrics take identity weights, closed_loop_cost = ∫ Σ ‖e‖² + ‖u‖²."""
    m = DoubleIntegrator(1)
    g = LeaderFollowerGraph(("l", "f"), {"f": "l"})
    ref = PiecewiseLinearReference.from_velocity_phases([0.0], (0.0,), [[0.5]])
    offsets = OffsetSchedule((0.0,), ({"f": np.array([-1.0])},))
    form = Formation(g, {"l": ref}, offsets)
    s = DRHCSettings(update_period=0.2, horizon_steps=5, kappa=10.0)
    ctrls = [DRHCController("l", m, s, reference=ref), DRHCController("f", m, s, leader="l", offsets=offsets)]
    x0 = np.array([[0.0, 0.0], [-2.0, 0.0]])
    sensors = Sensors(m, ("l", "f"), absolute=NoiseSpec(0.0, 0.0), relative=NoiseSpec(0.0, 0.0), seed=0)
    r = Simulator(m, form, ("l", "f"), x0, ctrls, sensors, Network(), 2.0, 0.2, 0.02).run()
    out = metrics.compute(r)
    dt = np.diff(r.times)[:, None]
    want = float(np.sum(dt * ((r.errors[:-1] ** 2).sum(axis=2) + (r.inputs[:-1] ** 2).sum(axis=2))))
    assert np.isclose(out["closed_loop_cost"], want, rtol=1e-12)
    assert out["solves"] == r.costs.size
