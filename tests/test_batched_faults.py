"""The batched group (array messages, per-link fates) equals one controller per vehicle, exactly.

Same scenario twice, ``controller.batch = "always"`` and ``"never"``: under every fault
of the network model and under the sequential schedule, the true trajectories agree to
1e-9 m and the network's counters and fault events are identical (``posted`` counts one
message-link pair per receiver, lost or not). Both the paper's scheme (one link per
member) and the string-stable default of generated fleets (predecessor and root
leader, input reference; several links and measurements per member) are checked, and
the other string-stable options (bidirectional, move weight, time headway) once each.
"""

from __future__ import annotations

import numpy as np
import pytest

from flotilla import metrics, scenario
from flotilla.build import build
from flotilla.control.drhc.batched import BatchedDRHC
from flotilla.sim.result import Result

PAPER = ['controller.topology="predecessor"', 'controller.input_reference="none"']
GRID = [
    'vehicles.topology="tree"',
    "model.dimension=2",
    'vehicles.shape="grid"',
    'formation.phases=[{start=0.0, leader_velocity={"0"=[1.0, 0.5]}}]',
]

FAULTS = {
    "ideal": [],
    "loss": ["network.loss=0.3"],
    "delay": ["network.delay=0.3"],
    "jitter": ["network.jitter=0.35"],
    "reorder": ["network.reorder=0.4", "network.reorder_delay=0.25", "network.jitter=0.1"],
    "duplicate": ["network.duplicate=0.5", "network.jitter=0.3"],
    "outages": [
        'network.outages=[{vehicle="3", start=0.6, end=1.8}, {vehicle="17", start=1.0},'
        ' {vehicle="0", start=2.0, end=2.4}, {vehicle="30", start=0.0, end=1.0}]'
    ],
    "everything": [
        "network.loss=0.2",
        "network.delay=0.1",
        "network.jitter=0.3",
        "network.duplicate=0.3",
        "network.reorder=0.3",
        'network.outages=[{vehicle="5", start=0.4, end=1.4}]',
    ],
    "sequential": ['sim.schedule="sequential"'],
    "absolute+noise+loss": [
        'controller.model="absolute"',
        "controller.kappa=5.0",
        "network.loss=0.3",
        "sensors.absolute_position_std=0.05",
    ],
    "noise": ["sensors.relative_position_std=0.05", "sensors.relative_velocity_std=0.02"],
    "sequential+loss": ['sim.schedule="sequential"', "network.loss=0.3", "network.jitter=0.2"],
}


#: the string-stable options beyond the default (predecessor-leader + leader input reference)
OPTIONS = {
    "bidirectional": [
        'controller.topology="bidirectional"',
        'controller.input_reference="predecessor"',
        "network.loss=0.2",
        "network.jitter=0.2",
    ],
    "move+headway": [
        "controller.move_weight=0.5",
        'controller.spacing="headway"',
        "controller.headway=0.4",
        "network.duplicate=0.4",
        "network.jitter=0.3",
    ],
}


def _pair(extra: list[str], count: int, scheme: list[str] = PAPER) -> dict[str, Result]:
    out = {}
    for batch in ("never", "always"):
        sc = scenario.load(
            "scale",
            [
                f"vehicles.count={count}",
                "duration=3.0",
                *scheme,
                *GRID,
                *extra,
                f'controller.batch="{batch}"',
            ],
        )
        run = build(sc)
        batched = any(isinstance(c, BatchedDRHC) for c in run.simulator.controllers)
        assert batched == (batch == "always")
        out[batch] = run.simulator.run()
    return out


def _check_equal(runs: dict[str, Result]) -> None:
    a, b = runs["always"], runs["never"]
    assert np.abs(a.states - b.states).max() <= 1e-9
    assert np.abs(a.inputs - b.inputs).max() <= 1e-9
    net_a, net_b = a.meta["network"], b.meta["network"]
    assert net_a == net_b
    ma, mb = metrics.compute(a), metrics.compute(b)
    assert ma["faults"] == mb["faults"]
    assert ma["solves"] == mb["solves"]
    assert ma["cost_mean"] == pytest.approx(mb["cost_mean"], rel=1e-8)


@pytest.mark.parametrize("case", list(FAULTS))
def test_batched_equals_per_vehicle_under_faults(case: str) -> None:
    count = 60 if case == "everything" else 30
    _check_equal(_pair(FAULTS[case], count))


#: the default scheme's cases (its model is relative: no absolute-model case)
DEFAULT_CASES = [c for c in FAULTS if not c.startswith("absolute")]


@pytest.mark.parametrize("case", DEFAULT_CASES)
def test_default_scheme_batched_equals_per_vehicle_under_faults(case: str) -> None:
    """The string-stable default: each member listens to its predecessor and its root."""
    # sequential: 12 units over 15 updates, so members plan twice (a skipped-update shift)
    count = 11 if case.startswith("sequential") else {"everything": 40, "outages": 31}.get(case, 24)
    _check_equal(_pair(FAULTS[case], count, scheme=[]))


@pytest.mark.parametrize("case", list(OPTIONS))
def test_string_options_batched_equal_per_vehicle(case: str) -> None:
    _check_equal(_pair(OPTIONS[case], 24, scheme=[]))


def test_default_scheme_listens_to_predecessor_and_root_per_link() -> None:
    """posted: one link to the predecessor, plus one to the root unless it is the predecessor."""
    count, updates = 40, 15
    for batch, r in _pair([], count, scheme=[]).items():
        pairs = r.meta["pairs"]
        leader = next(j for _, j in pairs if j not in {f for f, _ in pairs})
        links = count + sum(j != leader for _, j in pairs)
        net = r.meta["network"]
        assert net["posted"] == links * updates, batch
        assert net["delivered"] == links * (updates - 1), batch


def test_posted_counts_every_message_link_pair() -> None:
    """Ideal network: every follower hears its leader once per update."""
    count, updates = 40, 15
    runs = _pair([], count)
    for r in runs.values():
        net = r.meta["network"]
        assert net["sent"] == (count + 1) * updates  # every vehicle sends at every update
        assert net["posted"] == count * updates
        assert net["delivered"] == count * (updates - 1)  # the last update's are never read
        assert net["dropped"] == net["stale_uses"] == 0


def test_a_lossy_link_is_drawn_per_link() -> None:
    """With loss, the same sender's message reaches some of its followers and not others."""
    r = _pair(["network.loss=0.3"], 30)["always"]
    lost = {(e["t"], e["sender"], e["receiver"]) for e in r.events if e["kind"] == "message_lost"}
    net = r.meta["network"]
    assert net["dropped"] == len(lost)
    assert 0.2 < net["dropped"] / net["posted"] < 0.4
    # a sender with two followers lost its message to exactly one of them at some update
    followers: dict[str, set[str]] = {}
    for f, j in r.meta["pairs"]:
        followers.setdefault(j, set()).add(f)
    split = 0
    for t in r.update_times:
        for j, fs in followers.items():
            got = {f for f in fs if (t, j, f) in lost}
            split += 0 < len(got) < len(fs)
    assert split > 0


def test_a_second_run_of_the_same_simulator_counts_like_the_per_vehicle_one() -> None:
    """Links declared again reuse their block (as mailboxes are reused): no double counting."""
    nets = {}
    for batch in ("never", "always"):
        sc = scenario.load(
            "scale",
            [
                "vehicles.count=30",
                "duration=1.0",
                "network.loss=0.2",
                f'controller.batch="{batch}"',
            ],
        )
        sim = build(sc).simulator
        sim.run()
        nets[batch] = sim.run().meta["network"]
    assert nets["always"] == nets["never"]
