"""The network's fault model, in process: fates, delivery rules, counters, schedules, outages."""

from __future__ import annotations

import itertools
import zlib

import numpy as np
import pytest
from scipy.stats import chi2 as chi2_law

from flotilla import metrics, scenario
from flotilla.build import build, simulate
from flotilla.control.base import AssumedControl
from flotilla.errors import ScenarioError
from flotilla.sim.network import N_DRAWS, FaultModel, Mailbox, Network, Outage, uniforms

BASE = "wang2011-sim1-relative"


def msg(sender: str, t: float, seq: int = 1) -> AssumedControl:
    return AssumedControl(sender, t + 0.2, 0.2, np.full((10, 1), t), seq)


def test_ideal_network_delivers_at_the_next_update() -> None:
    net = Network()
    net.subscribe("2", ("1",))
    assert net.inbox(("1",), 0.0, "2").messages == {}
    net.send([msg("1", 0.0)], 0.0)
    assert net.inbox(("1",), 0.2, "2").messages["1"].t0 == pytest.approx(0.2)
    assert net.stats.sent == 1 and net.stats.delivered == 1 and net.stats.stale_uses == 0


def test_delay_is_read_at_the_first_update_after_arrival() -> None:
    net = Network(FaultModel(delay=0.3))
    net.subscribe("2", ("1",))
    net.send([msg("1", 0.0)], 0.0)
    assert "1" not in net.inbox(("1",), 0.2, "2").messages  # due at 0.3
    assert net.stats.stale_uses == 1  # relied on nothing although "1" had sent
    assert net.inbox(("1",), 0.4, "2").messages["1"].seq == 1


def test_fates_are_stateless_and_nested_in_the_loss_rate() -> None:
    args = [(7, "1", r, k * 0.2) for r in ("2", "3") for k in range(400)]
    low, high = FaultModel(loss=0.1), FaultModel(loss=0.4)
    lost_low = {a for a in args if not low.fate(*a)}
    lost_high = {a for a in args if not high.fate(*a)}
    assert lost_low <= lost_high  # common random numbers across a sweep
    assert 0.05 < len(lost_low) / len(args) < 0.15
    assert 0.33 < len(lost_high) / len(args) < 0.47
    assert [high.fate(*a) for a in args] == [high.fate(*a) for a in args]


def test_fate_uniforms_are_the_same_one_by_one_and_in_arrays() -> None:
    """The counter-based generator: a pure function of the key, in any batch and order."""
    rng = np.random.default_rng(3)
    hs = rng.integers(0, 2**32, 500, dtype=np.uint64)
    hr = rng.integers(0, 2**32, 500, dtype=np.uint64)
    tick = rng.integers(0, 10**9, 500, dtype=np.uint64)
    block = uniforms(11, hs, hr, tick)
    assert block.shape == (500, N_DRAWS)
    one = np.array([uniforms(11, int(a), int(b), int(c)) for a, b, c in zip(hs, hr, tick)])
    np.testing.assert_array_equal(one, block)  # bit for bit
    order = rng.permutation(500)
    np.testing.assert_array_equal(uniforms(11, hs[order], hr[order], tick[order]), block[order])
    assert not np.array_equal(uniforms(12, hs, hr, tick), block)  # the seed matters
    # a message's fate reads the same numbers as the block
    np.testing.assert_array_equal(FaultModel.draws(11, "a", "b", 0.4), uniforms(11, zlib.crc32(b"a"), zlib.crc32(b"b"), 400000))


def test_fate_uniforms_are_uniform_and_independent() -> None:
    """Against the uniform law: a chi-square over 20 bins per draw, no correlation between the
    five draws of a message or between consecutive send times of a link."""
    n = 200_000
    tick = np.arange(n, dtype=np.uint64) * 200_000  # one link, a message every 0.2 s
    U = uniforms(0, 17, 42, tick)
    for j in range(N_DRAWS):
        counts = np.bincount((U[:, j] * 20).astype(int), minlength=20)
        chi2 = float(((counts - n / 20) ** 2 / (n / 20)).sum())
        assert chi2 < chi2_law.ppf(0.9999, 19), (j, chi2)
        assert abs(np.corrcoef(U[:-1, j], U[1:, j])[0, 1]) < 0.01  # successive messages
    C = np.corrcoef(U.T)
    assert np.abs(C - np.eye(N_DRAWS)).max() < 0.01  # the five draws of one message
    # neighbouring keys (links 17 -> 42 and 17 -> 43) are unrelated
    assert abs(np.corrcoef(U[:, 0], uniforms(0, 17, 43, tick)[:, 0])[0, 1]) < 0.01


def test_duplicates_and_reordered_messages_are_discarded_and_counted() -> None:
    # every message duplicated; every first copy held back one period, so the next overtakes it
    f = FaultModel(duplicate=1.0, reorder=1.0, reorder_delay=0.45)
    box = Mailbox("2", f, seed=0)
    for k in range(4):
        box.post(msg("1", 0.2 * k, k + 1), 0.2 * k)
    inbox = box.inbox(("1",), 2.0)
    assert inbox.messages["1"].seq == 4  # the newest wins
    st = box.stats
    assert st.duplicated == 4 and st.held_back == 4 and st.delivered == 8
    # each message is taken once; the other copy is either a duplicate or, overtaken, stale
    assert st.discarded_duplicate + st.discarded_stale == 4
    assert st.discarded_stale == 3 and st.discarded_duplicate == 1


def test_mailbox_does_not_depend_on_posting_order() -> None:
    f = FaultModel(delay=0.1, jitter=0.5, loss=0.2, duplicate=0.3, reorder=0.3, reorder_delay=0.2)
    sent = [(msg(s, 0.2 * k, k), 0.2 * k) for k in range(10) for s in ("1", "4")]
    views = []
    for order in (sent, sent[::-1], sorted(sent, key=lambda x: x[0].sender)):
        box = Mailbox("2", f, seed=3)
        for m, t in order:
            box.post(m, t)
        seen = [
            {s: (m.seq, m.t0) for s, m in box.inbox(("1", "4"), 0.2 * k).messages.items()}
            for k in range(14)
        ]
        views.append((seen, box.stats.as_dict()))
    assert views[0] == views[1] == views[2]


def test_outage_schedule() -> None:
    f = FaultModel(outages=(Outage("2", 1.0, 2.0), Outage("3", 0.4)))
    assert [f.down("2", t) for t in (0.8, 1.0, 1.8, 2.0)] == [False, True, True, False]
    assert f.down("3", 99.0) and not f.down("1", 1.0)
    with pytest.raises(ValueError):
        FaultModel(loss=1.0)


def test_lossy_run_completes_and_counts_its_fallbacks() -> None:
    sc = scenario.load(BASE, ["network.loss=0.3"])
    r = simulate(sc)
    m = metrics.compute(r)
    net, faults = m["network"], m["faults"]
    assert net["sent"] == 150 and 0.15 < net["dropped"] / net["posted"] < 0.45
    assert faults["message_lost"] == net["dropped"]
    assert faults["stale_assumed"] == net["stale_uses"] > 0
    assert np.isfinite(r.states).all()
    assert m["formation_error_final"] < 0.5


def test_faulty_runs_are_repeatable() -> None:
    sc = scenario.load(BASE, ["network.loss=0.2", "network.jitter=0.3", "network.duplicate=0.2"])
    a, b = simulate(sc), simulate(sc)
    np.testing.assert_array_equal(a.states, b.states)
    assert a.meta["network"] == b.meta["network"]
    c = simulate(scenario.load(BASE, ["network.loss=0.2", "network.jitter=0.3"], seed=5))
    assert not np.array_equal(a.states, c.states)


def test_killed_vehicle_holds_its_plan_then_rejoins_and_the_formation_recovers() -> None:
    sc = scenario.load(BASE, ['network.outages=[{vehicle = "2", start = 2.0, end = 4.0}]'])
    run = build(sc)
    r = run.simulator.run()
    down = np.flatnonzero(r.statuses[:, 1] == "down")
    assert list(r.update_times[down]) == pytest.approx(np.arange(2.0, 4.0, 0.2))
    # while down, vehicle 2 follows its last plan shifted (then zero): what vehicle 3 assumes for it
    k0 = down[0] - 1
    plan = r.plans[k0, 1, :, 0]
    for j, k in enumerate(down, start=1):
        row = int(round(r.update_times[k] / r.meta["update_period"] * 10))
        expected = plan[j] if j < plan.size else 0.0
        assert r.inputs[row, 1, 0] == pytest.approx(expected)
    m = metrics.compute(r)
    assert m["faults"]["vehicle_down"] == 1 and m["faults"]["vehicle_restart"] == 1
    assert m["faults"]["updates_down"] == 10 and m["faults"]["silent_neighbor"] == 10
    assert m["failed"] == 0
    # it rejoins from its current measurement and the formation recovers: error back under 0.1 m
    assert m["formation_error_final"] < 0.1


def test_sequential_schedule_plans_one_controller_per_update() -> None:
    r = simulate(scenario.load(BASE, ["sim.schedule=sequential"]))
    planned = r.statuses == "optimal"
    assert (planned.sum(axis=1) == 1).all()
    assert all(planned[k, k % 3] for k in range(len(r.update_times)))
    assert metrics.compute(r)["formation_error_final"] < 0.5


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("network.loss=1.0", "network.loss"),
        ("network.delay=-0.1", "network.delay"),
        ('network.outages=[{vehicle = "9", start = 1.0}]', "network.outages[0].vehicle"),
        ('network.outages=[{vehicle = "2", start = 3.0, end = 2.0}]', "network.outages[0].end"),
        ('network.outages=[{vehicle = "2", start = 30.0}]', "network.outages[0].start"),
        (
            'network.outages=[{vehicle = "2", start = 1.0, end = 3.0}, {vehicle = "2", start = 2.0}]',
            "network.outages[1].start",
        ),
        ("sim.schedule=random", "sim.schedule"),
    ],
)
def test_bad_network_keys_name_the_key(override: str, key: str) -> None:
    with pytest.raises(ScenarioError) as e:
        scenario.load(BASE, [override])
    assert e.value.key == key


def test_every_fault_combination_runs() -> None:
    for loss, delay in itertools.product((0.0, 0.5), (0.0, 0.4)):
        r = simulate(
            scenario.load(BASE, [f"network.loss={loss}", f"network.delay={delay}", "duration=2.0"])
        )
        assert np.isfinite(r.states).all()
