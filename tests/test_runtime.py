"""``flotilla agents``: one process per controller over Zenoh, on loopback only.

Every test starts real processes and cleans them up (the ``workdir`` fixture kills
anything whose command line names the test's folder); every wait is on something the
run writes and ends when the launcher does (``tests/runtime_helpers.py``). No timing asserts.
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from flotilla import metrics, scenario, warn
from flotilla.control.base import Observation
from flotilla.runtime import schema
from flotilla.runtime.schema import SCHEMA_VERSION, Expectations
from flotilla.runtime.transport import Keys, zenoh_config
from flotilla.sim.result import Result
from runtime_helpers import BASE, agents, no_process_left, reference, running


def in_process(name: str, overrides: list[str]) -> Result:
    return reference(*overrides, name=name)


def _cases() -> list[tuple[str, list[str]]]:
    """One built-in scenario per controller family (type, model), shortened; and the sequential schedule."""
    seen: dict[tuple[str, str, bool], tuple[str, list[str]]] = {}
    for n in scenario.builtin_names():
        sc = scenario.load(n)
        c = sc.controller
        fam = (c.type, c.model if c.type == "drhc" else "", getattr(c, "apf", None) is not None)
        if fam in seen or n == "scale":
            continue
        dur = min(sc.duration, 15 * sc.controller.update_period)
        seen[fam] = (n, [f"duration={dur!r}"])
    cases = list(seen.values())
    cases.append((BASE, ["duration=3.0", "controller.type=centralized"]))
    cases.append((BASE, ["duration=3.0", "sim.schedule=sequential"]))
    return cases


def _sets(overrides: list[str]) -> list[str]:
    return [x for o in overrides for x in ("--set", o)]


@pytest.mark.parametrize(
    ("name", "overrides"), _cases(), ids=lambda v: v if isinstance(v, str) else "+".join(v)
)
def test_same_trajectory_as_flotilla_run(workdir: Path, name: str, overrides: list[str]) -> None:
    p = agents(workdir, *_sets(overrides), name=name)
    assert p.returncode == 0, p.stderr[-2000:]
    a = Result.load(workdir)
    b = in_process(name, overrides)
    assert a.states.shape == b.states.shape
    np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.inputs, b.inputs, rtol=0, atol=1e-9)
    m = json.loads((workdir / "metrics.json").read_text())
    assert m["runtime"]["processes"] == len(a.controllers) + 1
    assert m["faults"]["updates_missed"] == 0
    # the same warnings as flotilla run on the same trajectory (BASE for 3 s: place_drift), printed
    assert [w["name"] for w in m["warnings"]] == [w["name"] for w in metrics.compute(b)["warnings"]]
    assert [ln for ln in p.stderr.splitlines() if ln.startswith("flotilla: warning: ")] == warn.lines(m["warnings"])
    if name == BASE:
        assert "place_drift" in [w["name"] for w in m["warnings"]]


def test_under_30_percent_loss_the_run_completes_and_fallbacks_are_counted(workdir: Path) -> None:
    faults = ["--loss", "0.3", "--jitter", "0.1", "--duplicate", "0.2", "--reorder", "0.2"]
    p = agents(workdir, "--set", "duration=4.0", *faults)
    assert p.returncode == 0, p.stderr[-2000:]
    m = json.loads((workdir / "metrics.json").read_text())
    assert m["faults"]["message_lost"] > 0 and m["network"]["stale_uses"] > 0
    assert m["faults"]["stale_assumed"] == m["network"]["stale_uses"]
    assert m["faults"]["duplicate_discarded"] + m["faults"]["stale_discarded"] > 0
    # the fault model is the in-process one, seeded alike: the same trajectory
    ref = in_process(
        BASE,
        [
            "duration=4.0",
            "network.loss=0.3",
            "network.jitter=0.1",
            "network.duplicate=0.2",
            "network.reorder=0.2",
        ],
    )
    np.testing.assert_allclose(Result.load(workdir).states, ref.states, rtol=0, atol=1e-9)


def test_killed_and_restarted_vehicle_rejoins_and_the_formation_recovers(workdir: Path) -> None:
    p = agents(workdir, "--kill", "2@2.0:4.0")
    assert p.returncode == 0, p.stderr[-2000:]
    m = json.loads((workdir / "metrics.json").read_text())
    f = m["faults"]
    assert f["vehicle_down"] == 1 and f["vehicle_restart"] == 1 and f["updates_down"] == 10
    log = (workdir / "runtime" / "logs" / "agent-2.log").read_text()
    assert "incarnation 0 ready" in log and "incarnation 1 ready" in log  # a new process
    r = Result.load(workdir)
    assert (r.statuses[10:20, 1] == "down").all() and (r.statuses[20:, 1] == "optimal").all()
    # the formation recovers: error back under 0.1 m by the end (it is ~0.06 m without the kill)
    assert m["formation_error_final"] < 0.1
    ref = in_process(BASE, ['network.outages=[{vehicle = "2", start = 2.0, end = 4.0}]'])
    np.testing.assert_allclose(r.states, ref.states, rtol=0, atol=1e-9)


def _listening(ports: set[int]) -> dict[int, str]:
    """Local address of every listening TCP socket on ``ports`` (from /proc/net/tcp*)."""
    out: dict[int, str] = {}
    for f in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(f).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            addr, port = cols[1].split(":")
            if cols[3] == "0A" and int(port, 16) in ports:  # LISTEN
                out[int(port, 16)] = addr
    return out


def test_malformed_and_foreign_messages_are_dropped_and_counted(workdir: Path) -> None:
    import zenoh

    # plain TCP, so that the foreign peer gets a session (with TLS it cannot connect at all:
    # tests/test_runtime_security.py); its unsealed messages are dropped before decoding
    args = ["--set", "duration=3.0", "--realtime", "--run-id", "inject", "--insecure"]
    with running(workdir, *args) as run:
        spec = run.spec()
        ports = {spec["plant_port"], *spec["ports"].values()}
        keys = Keys("inject")
        plant_ep = f"tcp/127.0.0.1:{spec['plant_port']}"
        a2_ep = f"tcp/127.0.0.1:{spec['ports']['2']}"
        ok = schema.PlanMessage(
            SCHEMA_VERSION,
            "inject",
            "1",
            0,
            0,
            0.0,
            schema.WireAssumed("1", 0.2, 0.2, [[0.0]] * 10, 1),
        )
        nan = schema.PlanMessage(
            SCHEMA_VERSION,
            "inject",
            "1",
            0,
            0,
            0.0,
            schema.WireAssumed("1", 0.2, 0.2, [[math.nan]] * 10, 1),
        )
        bad = [
            (keys.measurement("2"), b"\x93garbage"),  # malformed
            (keys.plan("1"), schema.encode(nan)),  # non-finite
            (
                keys.plan("1"),
                schema.encode(
                    schema.PlanMessage(SCHEMA_VERSION, "other-run", "1", 0, 0, 0.0, ok.message)
                ),
            ),
            (
                keys.plan("1"),
                schema.encode(schema.Ping(SCHEMA_VERSION, "inject", "intruder")),
            ),  # unknown sender
            (
                keys.plan("1"),
                schema.encode(schema.Ping(SCHEMA_VERSION + 1, "inject", "1")),
            ),  # version
            (keys.plan("1"), b"\x00" * ((1 << 20) + 1000)),  # oversized
            (keys.control("2"), b"not msgpack at all"),  # to the plant
        ]
        # the processes listen (and count) from the barrier on: inject from then until the run ends
        run.ready()
        seen = _listening(ports)
        s = zenoh.open(zenoh_config([], [plant_ep, a2_ep], 1 << 20))
        while run.going():
            for key, payload in bad:
                s.put(key, payload)
            seen.update(_listening(ports))
            time.sleep(0.1)
        s.close()
    assert run.proc.returncode == 0, run.err[-2000:]
    # nothing listens beyond loopback: every listening socket of the run is 127.0.0.1
    assert seen and all(addr == "0100007F" for addr in seen.values()), seen
    m = json.loads((workdir / "metrics.json").read_text())
    net = m["network"]
    for reason in ("unsigned", "signature", "oversized"):
        assert net.get(f"rejected_{reason}", 0) > 0, (reason, net)
    # rejections are counters, not events; faults.message_rejected is their sum
    rejected = sum(v for k, v in net.items() if k.startswith("rejected_"))
    assert m["faults"]["message_rejected"] == rejected > 0
    assert not any(e["kind"] == "message_rejected" for e in Result.load(workdir).events)
    # and none of it changed the run
    np.testing.assert_allclose(
        Result.load(workdir).states, in_process(BASE, ["duration=3.0"]).states, atol=1e-9
    )


def test_ctrl_c_stops_every_process_and_still_writes_results(workdir: Path) -> None:
    with running(workdir, "--realtime") as run:
        run.under_way(after=1.0)  # the run is under way (realtime, 10 s)
        run.proc.send_signal(signal.SIGINT)
    assert run.proc.returncode == 130, run.err[-2000:]
    assert no_process_left(workdir)
    m = json.loads((workdir / "metrics.json").read_text())
    assert 0 < m["stopped_at"] < 10.0
    r = Result.load(workdir)
    assert r.times[-1] == pytest.approx(m["stopped_at"])
    assert (workdir / "trajectory.csv").exists()


def test_schema_rejects_every_kind_of_bad_message() -> None:
    exp = Expectations("r", frozenset({"plant", "1", "2"}), n_x=2, n_u=1, max_bytes=4096)
    good = schema.measurement("r", 3, scenario_obs(), [("1", 2, 1)])
    assert schema.decode(schema.encode(good), exp, "plant") == good
    cases = {
        "oversized": b"\x00" * 5000,
        "malformed": b"\xc1",
        "version": schema.encode(schema.Ping(SCHEMA_VERSION + 1, "r", "plant")),
        "foreign_run": schema.encode(schema.Ping(SCHEMA_VERSION, "x", "plant")),
        "unknown_sender": schema.encode(schema.Ping(SCHEMA_VERSION, "r", "9")),
        "non_finite": schema.encode(
            schema.Measurement(SCHEMA_VERSION, "r", "plant", 0, 0.0, {"1": [0.0, math.inf]}, [], [])
        ),
        "bad_shape": schema.encode(
            schema.Measurement(SCHEMA_VERSION, "r", "plant", 0, 0.0, {"1": [0.0]}, [], [])
        ),
    }
    for reason, payload in cases.items():
        got = schema.decode(payload, exp)
        assert isinstance(got, schema.Rejected) and got.reason == reason, (reason, got)
    # a message whose key names another sender is rejected too
    assert (
        schema.decode(schema.encode(schema.Ping(SCHEMA_VERSION, "r", "1")), exp, "2").reason
        == "unknown_sender"
    )


def scenario_obs() -> Observation:
    return Observation(0.6, {"1": np.array([1.0, 0.5])}, {("2", "1"): np.array([-4.0, 0.1])})


def test_zenoh_config_is_peer_mode_with_explicit_endpoints_and_no_scouting() -> None:
    conf = zenoh_config(["tcp/127.0.0.1:7000"], ["tcp/127.0.0.1:7001"], 1 << 20)
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7000"]
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7001"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False


def test_a_stalled_agent_is_named_stalled_its_updates_are_down_and_its_vehicle_holds_its_plan(workdir: Path) -> None:
    """SIGSTOP stops the agent's heartbeat thread too: the plant names it stalled (an event), does
    not wait for it (no deadline miss, although the deadline is long) and counts its updates down
    until it beats again."""
    with running(workdir, "--set", "duration=6.0", "--realtime", "--deadline", "5.0") as run:
        stalled = run.pid("3")
        run.under_way("3", after=1.0)  # the run is under way (realtime: 0.2 s per update)
        os.kill(stalled, signal.SIGSTOP)
        time.sleep(1.2)
        os.kill(stalled, signal.SIGCONT)
    assert run.proc.returncode == 0, run.err[-2000:]
    m = json.loads((workdir / "metrics.json").read_text())
    assert m["faults"]["agent_stalled"] == 1 and m["faults"]["updates_down"] > 0
    assert m["faults"]["updates_missed"] == 0 and m["faults"]["deadline_miss"] == 0
    assert "updates_down" in [w["name"] for w in m["warnings"]]
    r = Result.load(workdir)
    kinds = [e["kind"] for e in r.events if e.get("vehicles") == ["3"]]
    assert kinds.index("agent_stalled") < kinds.index("agent_resumed")
    down = np.flatnonzero(r.statuses[:, 2] == "down")
    assert down.size == m["faults"]["updates_down"] and np.isfinite(r.states).all()
    assert (r.statuses[down[-1] + 1 :, 2] != "down").all()  # it rejoined
    # while it was down, vehicle 3 executed its last plan, shifted
    k0 = down[0] - 1
    row = int(round(r.update_times[down[0]] / 0.2 * 10))
    assert r.inputs[row, 2, 0] == pytest.approx(r.plans[k0, 2, 1, 0])
