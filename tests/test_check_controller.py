"""``flotilla.control.check_controller`` over the controllers of every built-in family, and on broken ones."""

from __future__ import annotations

import numpy as np
import pytest

from flotilla import registry, scenario
from flotilla.build import build
from flotilla.control import (
    ContractError,
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
    SolveStatus,
    check_controller,
)
from flotilla.control.base import AssumedControl
from flotilla.models import SingleIntegrator

#: (scenario, overrides): every built-in family and each controller class it builds
CASES = [
    ("wang2011-sim1-relative", []),  # DRHC, relative model
    ("wang2011-sim1-absolute", []),  # DRHC, absolute model
    ("wang2011-sim1-relative", ["controller.terminal_set=0.5", "controller.u_max=2.0"]),  # SOC terminal set
    ("wang2011-sim1-relative", ["controller.solver=casadi"]),  # the NLP path
    ("wang2011-sim1-relative", ["controller.type=centralized"]),  # condensed centralized MPC
    ("scale", ["vehicles.count=25", "controller.type=centralized"]),  # sparse centralized MPC
    ("scale", ["vehicles.count=3", "controller.batch=always"]),  # batched followers
    ("elkamel2009-obstacle", []),  # consensus
    ("kamel2015-ellipse", []),  # FL + linear MPC with potential fields
    ("kamel2015-tracking-nmpc", []),  # NMPC
    ("fukushima2005-swap", []),  # MIQP followers
]


def test_the_cases_cover_every_builtin_family() -> None:
    kinds = set()
    for case in CASES:
        name, ov = case.values if hasattr(case, "values") else case
        kinds.add(scenario.load(name, list(ov)).controller.type)
    assert kinds == set(registry.types())


@pytest.mark.parametrize(("name", "overrides"), CASES)
def test_builtin_controllers_keep_the_contract(name: str, overrides: list[str]) -> None:
    sc = scenario.load(name, overrides)
    run, twin = build(sc), build(sc)
    states = dict(zip(run.simulator.vehicles, run.simulator.x0))
    for c, c2 in zip(run.simulator.controllers, twin.simulator.controllers, strict=True):
        check_controller(c, run.model, states, twin=c2)


# -- the checker catches what it promises to ---------------------------------------------------
class Follow(Controller):
    """u = −k x for one single integrator; the knobs break one rule each."""

    def __init__(self, shape: tuple[int, ...] = (1, 1, 1), raise_far: bool = False, noisy: bool = False,
                 sticky: bool = False, alias: bool = False) -> None:  # fmt: skip
        self.vehicles = ("a",)
        self.update_period = 0.1
        self.shape, self.raise_far, self.noisy, self.sticky, self.alias = shape, raise_far, noisy, sticky, alias
        self.k = 0
        self.buf = np.zeros((3, 1))

    def measurements(self) -> tuple[MeasurementRequest, ...]:
        return (MeasurementRequest("absolute", "a"),)

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        x = observation.absolute["a"]
        if self.raise_far and abs(x[0]) > 100:
            raise RuntimeError("infeasible")
        u = -x[0] + (np.random.default_rng().normal() if self.noisy else 0.0) + 0.1 * self.k
        if self.sticky:
            self.k += 1
        self.buf[:] = u
        sent = self.buf if self.alias else self.buf.copy()
        msg = AssumedControl("a", t, self.update_period, sent)
        controls = np.full(self.shape, u)
        return Plan(("a",), t, controls, float(u * u), float(u * u), SolveStatus.OPTIMAL, 1e-6,
                    messages=(msg,))  # fmt: skip

    def reset(self) -> None:
        self.buf[:] = 0.0  # in place: shows what `alias` breaks


MODEL = SingleIntegrator(1)
STATES = {"a": np.array([1.0])}


def test_a_correct_controller_passes() -> None:
    check_controller(Follow(), MODEL, STATES, twin=Follow())


@pytest.mark.parametrize(
    ("broken", "message"),
    [
        (Follow(shape=(1, 1)), "shape"),
        (Follow(raise_far=True), "raised RuntimeError"),
        (Follow(sticky=True), "does not forget the past"),
        (Follow(alias=True), "changed afterwards"),
    ],
)
def test_a_broken_controller_is_named(broken: Follow, message: str) -> None:
    with pytest.raises(ContractError, match=message):
        check_controller(broken, MODEL, STATES)


def test_nondeterminism_is_caught_with_a_twin() -> None:
    with pytest.raises(ContractError, match="not deterministic"):
        check_controller(Follow(noisy=True), MODEL, STATES, twin=Follow(noisy=True))


def test_undeclared_measurement_is_caught() -> None:
    with pytest.raises(ContractError, match="no state"):
        check_controller(Follow(), MODEL, {"b": np.zeros(1)})


