"""The leaders-only array path of the avoiding fleet (control/drhc/leaders.py) and the stacked references.

- every reference evaluated at once is each reference's own ``state`` (bit for bit), and the
  formation errors built from them are the per-leader errors;
- a swap planned with arrays equals the same fleet with every vehicle through its own
  ``plan_steps`` (same rows, same batch solver: to 1e-9, and the same counters), and one
  controller per vehicle with DAQP at a tight tolerance (a second solver);
- the same with obstacles and followers (the followers keep the per-vehicle route), with
  the right-hand rule, with hard rows, and across skipped updates.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from flotilla import scenario as S
from flotilla.build import build
from flotilla.control.base import Inbox, Observation
from flotilla.control.drhc import controller as drhc_module
from flotilla.control.drhc.fleet import AvoidingFleet
from flotilla.control.keepout.rows import solve_with_rows
from flotilla.formation.graph import LeaderFollowerGraph
from flotilla.formation.reference import FunctionReference, OffsetSchedule, PiecewiseLinearReference
from flotilla.formation.spec import Formation
from flotilla.formation.stacked import StackedReferences
from flotilla.models import DoubleIntegrator


def _random_reference(rng: np.random.Generator, d: int) -> PiecewiseLinearReference:
    k = int(rng.integers(1, 6))
    times = np.cumsum(rng.uniform(0.1, 2.0, size=k)) - 0.1
    if rng.random() < 0.5:
        return PiecewiseLinearReference.from_waypoints(times, rng.normal(size=(k, d)))
    return PiecewiseLinearReference.from_velocity_phases(rng.normal(size=d), times, rng.normal(size=(k, d)))


def test_stacked_references_are_each_references_state(rng: np.random.Generator) -> None:
    refs = [_random_reference(rng, 2) for _ in range(40)]
    st = StackedReferences(refs)
    assert st.stacked
    knots = np.concatenate([r.times for r in refs])
    for t in [-1.0, 0.0, *knots, *(knots + 1e-13), *rng.uniform(-1, 12, size=50)]:
        want = np.array([r.state(float(t)) for r in refs])
        np.testing.assert_array_equal(st.states(float(t)), want)  # the same arithmetic: the same bits
    mixed = StackedReferences([refs[0], FunctionReference(lambda t: ([t, 0.0], [1.0, 0.0]))])
    assert not mixed.stacked
    np.testing.assert_array_equal(mixed.states(0.7), [refs[0].state(0.7), [0.7, 0.0, 1.0, 0.0]])


def test_formation_errors_are_each_vehicles_error(rng: np.random.Generator) -> None:
    model = DoubleIntegrator(2)
    g = LeaderFollowerGraph(("a", "b", "c", "d"), {"c": "a", "d": "c"})
    refs = {"a": _random_reference(rng, 2), "b": _random_reference(rng, 2)}
    off = OffsetSchedule((0.0, 1.0), ({"c": np.array([1.0, 0.0]), "d": np.array([0.0, 1.0])},
                                      {"c": np.array([2.0, 0.0]), "d": np.array([0.0, 2.0])}))
    form = Formation(g, refs, off)
    x = rng.normal(size=(4, 4))
    for t in (0.0, 0.5, 1.5, 3.0):
        e = form.errors(t, x, model)
        for i, v in enumerate(g.vehicles):
            if v in refs:
                np.testing.assert_array_equal(e[i], x[i] - refs[v].state(t))
            else:
                j = g.vehicles.index(g.leader_of[v])
                want = x[i] - x[j]
                want[:2] -= off.offset(v, t)
                np.testing.assert_array_equal(e[i], want)


def _fleet(args: list[str], arrays: bool = True) -> tuple[object, AvoidingFleet]:
    sim = build(S.load("swap-circle", [*args, "controller.batch=always"])).simulator
    fleet = sim.controllers[0]
    assert isinstance(fleet, AvoidingFleet)
    fleet.set_arrays(arrays)
    return sim, fleet


def _compare(args: list[str]) -> tuple[AvoidingFleet, AvoidingFleet]:
    a, fa = _fleet(args, True)
    b, fb = _fleet(args, False)
    assert fa.arrays is not None and fa.arrays.V == len(fa.vehicles)
    assert fb.arrays is None
    ra, rb = a.run(), b.run()  # type: ignore[attr-defined]
    np.testing.assert_allclose(ra.states, rb.states, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ra.inputs, rb.inputs, rtol=0, atol=1e-9)
    assert fa.counts == fb.counts  # rows, local problems with rows and without
    sa, sb = fa.solver.counts, fb.solver.counts
    assert sa["batched"] + sa["unconverged"] == sb["batched"] + sb["unconverged"]
    np.testing.assert_allclose(ra.costs, rb.costs, rtol=1e-9, atol=1e-9)
    return fa, fb


def test_the_array_path_equals_every_vehicle_through_its_own_plan() -> None:
    fa, fb = _compare(["vehicles.count=14", "duration=30"])
    assert fa.counts["constrained_solves"] > 0.8 * 14 * 150
    yields = sum(c._avoid.deadlock.yields for c in fb.subs)  # type: ignore[union-attr]
    assert fa.arrays is not None and int(fa.arrays.yields.sum()) == yields


@pytest.mark.parametrize(
    "extra",
    [
        ["controller.avoidance.mode=soft"],
        ["controller.avoidance.mode=soft", "controller.avoidance.deadlock=right_hand",
         "controller.avoidance.tangential_bias=0.2", "controller.avoidance.priority_share=0.0"],
        ["controller.avoidance.deadlock=right_hand", "controller.avoidance.priority_share=0.2"],
        ["controller.avoidance.mode=hard"],
        ["controller.avoidance.rotation=0.3", "controller.padding=terminal"],
        ["controller.avoidance.mode=soft", "controller.avoidance.planes=voronoi"],
        # corridors with the priority rule seeking straight goals, past parked vehicles, under v_max
        ["vehicles.route=straight", "vehicles.transitions=random", "vehicles.shape=disc", "model.v_max=1.0"],
        ["vehicles.route=straight", "model.v_max=0.9"],
    ],
)
def test_the_array_path_equals_the_per_vehicle_path_with_other_rules(extra: list[str]) -> None:
    _compare(["vehicles.count=10", "duration=12", *extra])


@pytest.fixture
def tight_daqp(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """One controller per vehicle solves its rows with DAQP at a tight primal tolerance."""

    def tight(*args: object, **kw: object) -> object:
        return solve_with_rows(*args, options={"primal_tol": 1e-11})  # type: ignore[arg-type]

    monkeypatch.setattr(drhc_module, "solve_with_rows", tight)
    yield


def test_the_array_path_equals_one_controller_per_vehicle(tight_daqp: None) -> None:
    args = ["vehicles.count=12", "duration=16"]
    a, fa = _fleet(args)
    b = build(S.load("swap-circle", [*args, "controller.batch=never"])).simulator
    assert len(b.controllers) == 12
    ra, rb = a.run(), b.run()  # type: ignore[attr-defined]
    assert fa.counts["constrained_solves"] > 0.8 * 12 * 80
    np.testing.assert_allclose(ra.states, rb.states, rtol=0, atol=1e-7)


def test_leaders_with_arrays_and_followers_by_themselves_cross_obstacles() -> None:
    args = ["duration=12", "controller.batch=always"]
    runs = []
    for arrays in (True, False):
        sim = build(S.load("formation-through-obstacles", args)).simulator
        fleet = sim.controllers[0]
        assert isinstance(fleet, AvoidingFleet)
        fleet.set_arrays(arrays)
        if arrays:
            assert fleet.arrays is not None and 0 < fleet.arrays.V < len(fleet.vehicles)  # leaders only
        runs.append((sim.run(), fleet))
    (ra, fa), (rb, fb) = runs
    np.testing.assert_allclose(ra.states, rb.states, rtol=0, atol=1e-9)
    assert fa.counts == fb.counts and fa.counts["constrained_solves"] > 0


def test_skipped_updates_shift_the_assumed_inputs_as_each_vehicle_does() -> None:
    _, fa = _fleet(["vehicles.count=8", "duration=4"], True)
    _, fb = _fleet(["vehicles.count=8", "duration=4"], False)
    rng = np.random.default_rng(3)
    x = np.array([c.reference.state(0.0) for c in fa.subs])  # type: ignore[union-attr]
    for t in (0.0, 0.2, 0.4, 1.0, 1.2, 2.0):  # 0.6 and 0.8, 1.4 … 1.8 skipped
        x[:, 2:] += 0.05 * rng.normal(size=(8, 2))
        obs = Observation(t, absolute={v: x[i].copy() for i, v in enumerate(fa.vehicles)})
        pa, pb = fa.plan(t, obs, Inbox()), fb.plan(t, obs, Inbox())
        np.testing.assert_allclose(pa.controls, pb.controls, rtol=0, atol=1e-9)
        x[:, :2] += 0.2 * x[:, 2:]
    assert fa.counts == fb.counts and fa.counts["constrained_solves"] > 0
