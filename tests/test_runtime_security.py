"""Issue 16: a runtime no foreign process can read or steer (loopback only, bounded waits).

Each test reproduces one finding of the attack on the unsecured runtime: a foreign
Zenoh peer that listens and forges, schema-valid messages that crashed a process,
floods, and liveness faults (a killed agent, a killed plant, a port in use, Ctrl-C).
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flotilla import fsio, scenario
from flotilla.runtime import schema, security
from flotilla.runtime.schema import SCHEMA_VERSION, Expectations
from flotilla.runtime.transport import Keys, RateLimit, zenoh_config
from flotilla.sim.result import Result
from runtime_helpers import (
    BASE,
    Run,
    agents_cmd,
    no_process_left,
    procs_naming,
    reference,
    running,
    wait_for,
)

FORGED = 77.0  # the input every forged control and plan carries
RUN4 = ("--set", "duration=4.0", "--realtime")  # a 4 s run, paced at wall time


def _reference(*overrides: str) -> Result:
    return reference(*overrides)


def _forgeries(run: str, n_u: int, steps: int) -> list[tuple[str, bytes]]:
    """Every forged message of the attack, as (key, unsealed payload)."""
    keys = Keys(run)
    v = SCHEMA_VERSION
    plan = [[[FORGED] * n_u] for _ in range(steps)]
    assumed = schema.WireAssumed("2", 0.2, 0.2, [[FORGED] * n_u] * steps, 1)
    out: list[tuple[str, bytes]] = []
    for k in range(40):
        ctl = schema.Control(
            v, run, "2", 0, k, 0.2 * k, ["2"], plan, 0.0, 0.0, "optimal", 0.0, 1, False, 1, 0,
            0.0, [], {}, [],
        )  # fmt: skip
        out.append((keys.control("2"), schema.encode(ctl)))
        pm = schema.PlanMessage(v, run, "2", 0, k, 0.2 * k, assumed)
        out.append((keys.plan("2"), schema.encode(pm)))
        meas = schema.Measurement(v, run, "plant", k + 1, 0.2 * k, {}, [("3", "2", [9.0] * 4)], [])
        out.append((keys.measurement("3"), schema.encode(meas)))
    big = schema.Measurement(v, run, "plant", 10**9, 0.0, {}, [], [])
    out.append((keys.measurement("3"), schema.encode(big)))
    out.append((keys.measurement("2"), schema.encode(schema.Stop(v, run, "plant", "forged"))))
    return out


def _foreign_session(connect: list[str], tls: dict[str, Any] | None = None) -> Any:
    import zenoh

    conf = zenoh_config([], connect, 1 << 20, tls)
    conf.insert_json5("connect/timeout_ms", "1500")
    if tls is not None:  # a foreign peer may also try plain TCP: allow every protocol
        conf.insert_json5("transport/link/protocols", '["tcp", "tls"]')
    return zenoh.open(conf)


def _foreign_ca(folder: Path, run: str) -> dict[str, Any]:
    """A certificate of *another* CA claiming to be agent 2 of the run."""
    folder.mkdir()
    security.make_pki(folder, run, ["2"], ["127.0.0.1"])
    stem = security.process_file("2")
    return {
        "root_ca_certificate": str(folder / "ca.pem"),
        "connect_certificate": str(folder / f"{stem}.crt"),
        "connect_private_key": str(folder / f"{stem}.key"),
        "enable_mtls": True,
        "verify_name_on_connect": False,
    }


def _check_run_untouched(out: Path, ref: Result) -> dict[str, Any]:
    m = json.loads((out / "metrics.json").read_text())
    r = Result.load(out)
    np.testing.assert_allclose(r.states, ref.states, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.inputs, ref.inputs, rtol=0, atol=1e-9)
    assert m["faults"]["updates_missed"] == 0
    assert not np.isclose(r.inputs, FORGED).any()
    return dict(m)


# -- 1. authentication -------------------------------------------------------------------------
def test_a_foreign_peer_sees_no_traffic_and_changes_nothing(workdir: Path, tmp_path_factory: Any) -> None:
    """No certificate, the run's CA only, another CA's certificate: no session, no effect."""
    seen: list[str] = []
    with running(workdir, *RUN4) as run:
        spec = run.spec()
        ports = [spec["plant_port"], *spec["ports"].values()]
        tcp = [f"tcp/127.0.0.1:{p}" for p in ports]
        tls = [f"tls/127.0.0.1:{p}" for p in ports]
        private = Path(spec["private"])
        assert private.stat().st_mode & 0o777 == 0o700
        assert not private.is_relative_to(workdir)  # never in the published folder
        ca_only = {"root_ca_certificate": str(private / "ca.pem"), "verify_name_on_connect": False}
        other = _foreign_ca(tmp_path_factory.mktemp("foreign") / "pki", spec["run"])
        run.ready(after=0.5)
        forged = _forgeries(spec["run"], 2, 10)
        sessions = [
            _foreign_session(tcp),
            _foreign_session(tls, ca_only),
            _foreign_session(tls, other),
        ]
        mine = {p for _, p in forged}
        assert [list(s.info.peers_zid()) for s in sessions] == [[], [], []]  # no session opened
        for s in sessions:
            s.declare_subscriber(
                "flotilla/**",
                lambda sample: None
                if sample.payload.to_bytes() in mine
                else seen.append(str(sample.key_expr)),
            )
        _put_for(run, 2.0, [(s, forged) for s in sessions])
        for s in sessions:
            s.close()
    assert run.proc.returncode == 0, run.err[-2000:]
    assert seen == []  # not one sample of the run reached a foreign peer
    m = _check_run_untouched(workdir, _reference("duration=4.0"))
    assert "messages_rejected" not in [w["name"] for w in m["warnings"]]  # nothing got through to be refused
    assert "messages were rejected" not in run.err
    assert not private.exists()  # keys removed at the end
    assert sorted(os.listdir(workdir.parent)) == ["run"]  # and the live folder with them


def _put_for(run: Run, seconds: float, what: list[tuple[Any, list[tuple[str, bytes]]]]) -> None:
    """Put every (key, payload) through its session every 50 ms for ``seconds`` (or until the run ends)."""
    until = time.monotonic() + seconds
    while time.monotonic() < until and run.going():
        for s, messages in what:
            for key, payload in messages:
                s.put(key, payload)
        time.sleep(0.05)


def test_an_agent_of_the_run_cannot_speak_for_another(workdir: Path) -> None:
    """With agent 3's own certificate and keys: agent 2's controls, the plant's measurements
    and Stop are refused by the access rules (and could not be sealed)."""
    with running(workdir, *RUN4) as run:
        spec = run.spec()
        run_id = spec["run"]
        cred = security.Credentials(Path(spec["private"]), "3", True)
        run.ready(after=0.5)
        sealer = cred.sealer(epoch=99)
        eps = [f"tls/127.0.0.1:{p}" for p in [spec["plant_port"], spec["ports"]["2"]]]
        s = _foreign_session(eps, cred.zenoh_tls())
        assert wait_for(lambda: len(list(s.info.peers_zid())) == 2, 10)  # it is let in
        k3 = Keys(run_id).measurement("3")
        # sealed with agent 3's key of its own measurement where it has one
        forged = [(key, sealer.seal(k3, p) if key == k3 else p) for key, p in _forgeries(run_id, 2, 10)]
        _put_for(run, 2.0, [(s, forged)])
        s.close()
    assert run.proc.returncode == 0, run.err[-2000:]
    _check_run_untouched(workdir, _reference("duration=4.0"))


def test_insecure_mode_still_drops_forged_and_replayed_messages(workdir: Path) -> None:
    """Plain TCP: a foreign peer hears sealed traffic; its forgeries and replays are dropped."""
    captured: list[tuple[str, bytes]] = []
    with running(workdir, *RUN4, "--insecure") as run:
        spec = run.spec()
        assert spec["tls"] is False
        ports = [spec["plant_port"], *spec["ports"].values()]
        run.ready(after=0.5)
        s = _foreign_session([f"tcp/127.0.0.1:{p}" for p in ports])
        forged = _forgeries(spec["run"], 2, 10)
        mine = {p for _, p in forged}
        s.declare_subscriber(
            "flotilla/**",
            lambda x: None
            if x.payload.to_bytes() in mine or len(captured) > 2000
            else captured.append((str(x.key_expr), x.payload.to_bytes())),
        )
        until = time.monotonic() + 2.0
        while time.monotonic() < until and run.going():
            for key, payload in [*forged, *captured[-50:]]:
                s.put(key, payload)
            time.sleep(0.05)
        s.close()
    assert run.proc.returncode == 0, run.err[-2000:]
    assert captured  # plain TCP: the traffic can be heard (this is what TLS prevents)
    m = _check_run_untouched(workdir, _reference("duration=4.0"))
    net = m["network"]
    assert net.get("rejected_signature", 0) + net.get("rejected_unsigned", 0) > 0, net
    assert net.get("rejected_replay", 0) > 0, net
    # warned (flotilla.warn), with its counters, though the run itself was untouched
    (w,) = [w for w in m["warnings"] if w["name"] == "messages_rejected"]
    assert w["value"] == sum(v for k, v in net.items() if k.startswith("rejected_")) and "rejected_replay" in w["message"]
    assert f"flotilla: warning: {w['message']}" in run.err


def test_seals_drop_tampering_replays_and_old_epochs() -> None:
    key = {"t": b"k" * 32}
    a, b = security.Sealer(key, epoch=1), security.Sealer(key, epoch=0)
    m1, m2 = a.seal("t", b"one"), a.seal("t", b"two")
    assert b.open("t", m2) == b"two" and b.open("t", m1) == b"one"  # out of order is fine
    assert b.open("t", m1) is None  # replay
    assert b.open("t", m1[:-1] + b"X") is None  # tampered
    assert b.open("t", b"short") is None
    assert b.open("other", m1) is None  # a topic it has no key for
    assert b.open("t", security.Sealer(key, epoch=0).seal("t", b"old")) is None  # older epoch
    assert security.Sealer({"t": b"x" * 32}, 2).seal("t", b"z") and b.counts["rejected_replay"] == 2
    assert b.counts["rejected_signature"] == 1 and b.counts["rejected_unsigned"] == 1


def test_access_rules_name_each_peer_by_certificate_and_allow_only_its_keys() -> None:
    table = security.topics("r", ["1", "2"], {"1": ["1"], "2": ["2"]}, {"1": [], "2": ["1"]})
    acl = security.access_control("r", "plant", table)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    by_id = {r["id"]: r for r in acl["rules"]}
    assert by_id["in-s-agent-2"]["key_exprs"] == ["flotilla/r/2/control", "flotilla/r/2/heartbeat"]
    assert by_id["out-s-agent-2"]["key_exprs"] == ["flotilla/r/2/measurement"]
    subj = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subj["s-agent-1"] == ["flotilla-r-agent-1"]
    a2 = {r["id"]: r for r in security.access_control("r", "2", table)["rules"]}
    assert a2["in-s-agent-1"]["key_exprs"] == ["flotilla/r/1/plan"]  # 2 reads 1's plan only
    assert "out-s-agent-1" not in a2  # and tells agent 1 nothing


# -- 2. every decoded field checked ----------------------------------------------------------
def _exp() -> Expectations:
    return Expectations("r", frozenset({"plant", "1", "2"}), n_x=4, n_u=2)


def _control(**kw: Any) -> schema.Control:
    base: dict[str, Any] = dict(
        v=SCHEMA_VERSION, run="r", sender="2", incarnation=0, k=1, t=0.2, vehicles=["2"],
        controls=[[[0.0, 0.0]]] * 10, cost=1.0, stage_cost=1.0, status="optimal",
        solve_time=0.0, iterations=1, fallback=False, n_solves=1, n_fallbacks=0,
        error_norm=0.0, messages=[], stats={}, events=[],
    )  # fmt: skip
    base.update(kw)
    return schema.Control(**base)


def test_a_message_with_extra_fields_and_no_class_is_rejected_not_a_crash() -> None:
    w = schema.WireAssumed("1", 0.2, 0.2, [[0.0, 0.0]] * 10, 1, "", {"speed": 1.0})
    pm = schema.PlanMessage(SCHEMA_VERSION, "r", "1", 0, 0, 0.0, w)
    got = schema.decode(schema.encode(pm), _exp(), "1")
    assert isinstance(got, schema.Rejected) and got.reason == "bad_shape"


@pytest.mark.parametrize("field", ["cost", "stage_cost", "solve_time", "error_norm"])
def test_a_control_with_a_non_finite_scalar_is_rejected(field: str) -> None:
    for bad in (math.inf, -math.inf) if field != "solve_time" else (math.nan, math.inf):
        got = schema.decode(schema.encode(_control(**{field: bad})), _exp(), "2")
        assert isinstance(got, schema.Rejected) and got.reason == "non_finite"


def test_a_message_class_is_never_imported_because_a_message_names_it() -> None:
    code = (
        "import sys\n"
        "from flotilla.runtime import schema\n"
        "exp = schema.Expectations('r', frozenset({'1'}), 4, 2)\n"
        "w = schema.WireAssumed('1', 0.2, 0.2, [[0.0, 0.0]], 1, 'flotilla.sweep:run', {})\n"
        "m = schema.PlanMessage(schema.SCHEMA_VERSION, 'r', '1', 0, 0, 0.0, w)\n"
        "r = schema.decode(schema.encode(m), exp, '1')\n"
        "print(type(r).__name__, getattr(r, 'reason', ''), 'flotilla.sweep' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ["Rejected", "malformed", "False"], out.stderr[-2000:]


def test_the_plant_refuses_a_short_plan_and_an_assumed_control_of_another_sender() -> None:
    from flotilla.build import build
    from flotilla.runtime.plant import RemoteFleet
    from flotilla.runtime.spec import RunSpec

    class _Bus:
        counts: dict[str, int] = {}  # noqa: RUF012

        def subscribe(self, key: str, callback: Any = None) -> None:
            pass

    sc = scenario.load(BASE, ["duration=1.0"])
    sim = build(sc).simulator
    names = [c.vehicles[0] for c in sim.controllers]
    spec = RunSpec(
        "r", "", "", "127.0.0.1", 1, {a: 2 + i for i, a in enumerate(names)}, names,
        {a: list(c.vehicles) for a, c in zip(names, sim.controllers)},
        {a: list(c.neighbors) for a, c in zip(names, sim.controllers)},
    )  # fmt: skip
    fleet = RemoteFleet(sim, spec, _Bus())  # type: ignore[arg-type]
    fleet.steps = 10
    assert fleet._bad_control("2", _control()) == ""
    assert "length" in fleet._bad_control("2", _control(controls=[[[0.0, 0.0]]] * 5))
    plant_msg = schema.WireAssumed("plant", 0.2, 0.2, [[0.0, 0.0]] * 10, 1)
    assert fleet._bad_control("2", _control(messages=[plant_msg]))
    assert fleet._bad_control("2", _control(vehicles=["3"]))


def test_rate_limit_and_bounded_queue() -> None:
    r = RateLimit(rate=10.0, burst=5)
    assert sum(r.take(0.0) for _ in range(100)) == 5
    assert sum(r.take(1.0) for _ in range(100)) == 5  # refilled at 10/s, capped at the burst
    assert sum(r.take(1.25) for _ in range(100)) == 2


# -- 3. floods -------------------------------------------------------------------------------
def test_a_flood_grows_counters_not_results(workdir: Path) -> None:
    """Thousands of bad messages a second (insecure mode, so they reach the processes)."""
    sent = 0
    with running(workdir, *RUN4, "--insecure") as run:
        spec = run.spec()
        ports = [spec["plant_port"], *spec["ports"].values()]
        run.ready(after=0.5)
        s = _foreign_session([f"tcp/127.0.0.1:{p}" for p in ports])
        keys = Keys(spec["run"])
        targets = [keys.control("2"), keys.plan("2"), keys.measurement("3"), keys.plan("1")]
        until = time.monotonic() + 2.5
        while time.monotonic() < until and run.going():
            for key in targets:
                for _ in range(50):
                    s.put(key, b"\x00" * 60)
                    sent += 1
        s.close()
    assert run.proc.returncode == 0, run.err[-2000:]
    assert sent > 5000
    m = _check_run_untouched(workdir, _reference("duration=4.0"))
    assert m["network"].get("rejected_signature", 0) > 1000
    size = (workdir / "result.json").stat().st_size
    ref = _reference("duration=4.0")
    assert not any(e.get("kind") == "message_rejected" for e in Result.load(workdir).events)
    assert size < 4 * max(len(json.dumps(ref.events)), 1) + 200_000


# -- 4. liveness -------------------------------------------------------------------------------
def _kill_an_agent(workdir: Path, victim: str, *args: str) -> tuple[Result, dict[str, Any]]:
    """Run 6 s (realtime), SIGKILL agent ``victim`` 1 s after every agent planned; result, metrics."""
    with running(workdir, "--set", "duration=6.0", "--realtime", *args) as run:
        pid = run.pid(victim)
        run.under_way(after=1.0)
        os.kill(pid, signal.SIGKILL)
    assert run.proc.returncode == 0, run.err[-2000:]
    return Result.load(workdir), json.loads((workdir / "metrics.json").read_text())


def test_an_agent_killed_from_outside_is_recorded_down_at_once(workdir: Path) -> None:
    r, m = _kill_an_agent(workdir, "3")
    died = [e for e in r.events if e["kind"] == "process_died"]
    assert len(died) == 1 and died[0]["vehicles"] == ["3"]
    assert m["network"]["process_died"] == 1
    # not one update waited for the dead agent up to the 5 s deadline
    assert m["runtime"]["update_ms"]["max"] < 2500
    # its updates are down (as in an outage), not deadline misses
    down = int((r.statuses[:, 2] == "down").sum())
    assert down > 0 and m["faults"]["updates_down"] == down
    assert m["faults"]["updates_missed"] == m["faults"]["deadline_miss"] == 0
    assert (r.statuses[int(np.argmax(r.statuses[:, 2] == "down")) :, 2] == "down").all()
    assert np.isfinite(r.states).all()


def test_a_dead_agent_is_restarted_when_asked(workdir: Path) -> None:
    r, _ = _kill_an_agent(workdir, "2", "--respawn")
    kinds = [e["kind"] for e in r.events]
    assert "process_died" in kinds and "process_respawned" in kinds
    log = (workdir / "runtime" / "logs" / "agent-2.log").read_text()
    assert "incarnation 1 ready" in log
    assert (r.statuses[-5:, 1] == "optimal").all()  # planning again by the end


def test_a_dead_plant_ends_every_agent_within_two_seconds(workdir: Path) -> None:
    with running(workdir, "--set", "duration=20.0", "--realtime", "--insecure") as run:
        spec = run.spec()
        run.under_way(after=1.0)
        plant = run.plant_pid()
        live = run.live()
        ports = [spec["plant_port"], *spec["ports"].values()]
        s = _foreign_session([f"tcp/127.0.0.1:{p}" for p in ports])  # traffic meanwhile
        keys = Keys(spec["run"])
        for _ in range(300):
            s.put(keys.measurement("2"), b"\x00" * 60)
        os.kill(plant, signal.SIGKILL)
        t0 = time.monotonic()
        gone = wait_for(lambda: not procs_naming(f"flotilla.runtime.agent {live}"), 10)
        elapsed = time.monotonic() - t0
        s.close()
    assert gone and elapsed < 2.0, elapsed
    assert run.proc.returncode not in (0, None)
    lines = [x for x in run.err.strip().splitlines() if "error" in x]
    assert len(lines) == 1, run.err[-2000:]
    assert no_process_left(workdir)
    # a failed run publishes nothing; its logs are kept in its live folder, named in the line
    assert not workdir.exists()
    assert str(live / "logs") in lines[0] and (live / "logs" / "plant.log").exists()
    assert not (live / "private").exists()


def test_a_port_in_use_is_reported_in_one_line_naming_it(workdir: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        t0 = time.monotonic()
        p = subprocess.run(
            agents_cmd(workdir, "--port-base", str(port - 2)), capture_output=True, text=True, timeout=60
        )
        elapsed = time.monotonic() - t0
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and f"port {port} on 127.0.0.1 is in use" in lines[0], p.stderr
    assert elapsed < 30  # today: 13-75 s and no cause; here: before any process starts
    assert no_process_left(workdir)
    assert os.listdir(workdir.parent) == []  # nothing written, no live folder left


def test_ctrl_c_is_not_a_deadline_miss(workdir: Path) -> None:
    with running(workdir, "--realtime") as run:
        run.under_way(after=2.0)
        run.proc.send_signal(signal.SIGINT)
    assert run.proc.returncode == 130, run.err[-2000:]
    m = json.loads((workdir / "metrics.json").read_text())
    assert 0 < m["stopped_at"] < 10.0
    assert m["faults"]["deadline_miss"] == 0 and m["faults"]["updates_missed"] == 0
    ref = _reference()
    r = Result.load(workdir)
    n = len(r.times)  # what ran is the beginning of the uninterrupted run
    np.testing.assert_allclose(r.states, ref.states[:n], rtol=0, atol=1e-9)


# -- 5. the fault and attack soak ----------------------------------------------------------------
def _invariants(run: Run) -> dict[str, Any] | None:
    """Results written (or the failure in one line, nothing published); no orphan; counters
    consistent; nothing forged; no key left."""
    out = run.out
    assert no_process_left(out, 5), "orphan processes"
    assert all(not (d / "private").exists() for d in fsio.live_folders(out))
    if run.proc.returncode != 0:
        lines = [x for x in run.err.strip().splitlines() if x.startswith("flotilla:")]
        assert len(lines) == 1, run.err[-2000:]
        assert not out.exists()
        return None
    m = json.loads((out / "metrics.json").read_text())
    r = Result.load(out)
    f = m["faults"]
    assert f["deadline_miss"] == f["updates_missed"] == int((r.statuses == "missed").sum())
    assert f["updates_down"] == int((r.statuses == "down").sum())
    assert all(isinstance(v, int) and v >= 0 for v in m["network"].values()), m["network"]
    assert not np.isclose(r.inputs, FORGED).any() and np.isfinite(r.states).all()
    assert fsio.live_folders(out) == []
    return dict(m)


def _attack(run: Run, spec: dict[str, Any], seconds: float) -> None:
    """Every forged message, from a peer without the run's certificate, for ``seconds``."""
    ports = [spec["plant_port"], *spec["ports"].values()]
    s = _foreign_session([f"tls/127.0.0.1:{p}" for p in ports], {"verify_name_on_connect": False})
    _put_for(run, seconds, [(s, _forgeries(spec["run"], 2, 10))])
    s.close()


@pytest.mark.slow
def test_fault_and_attack_soak(tmp_path: Path) -> None:
    """Random kills, stalls, losses and forgeries during runs; the invariants after each.

    Each fault comes a random time after the plant's readiness barrier (its ``ready``
    file): however long start-up takes, the fault hits the run proper.
    """
    rng = np.random.default_rng(16)
    faults = ["kill_agent", "stall_agent", "loss_and_forgeries", "kill_plant"]
    rounds = [*faults, *rng.choice(faults, size=2)]
    for i, fault in enumerate(rounds):
        out = tmp_path / f"round{i}-{fault}"
        victim = str(rng.choice(["1", "2", "3"]))
        args = ["--set", "duration=4.0", "--realtime", "--deadline", "0.5", "--respawn"]
        if fault == "loss_and_forgeries":
            args += ["--loss", "0.3"]
        with running(out, *args) as run:
            spec = run.spec()
            pid = run.pid(victim)
            run.ready(after=float(rng.uniform(0.3, 1.5)))
            if fault == "kill_agent":
                os.kill(pid, signal.SIGKILL)
            elif fault == "stall_agent":
                os.kill(pid, signal.SIGSTOP)
                time.sleep(float(rng.uniform(0.6, 1.2)))
                os.kill(pid, signal.SIGCONT)
            elif fault == "loss_and_forgeries":
                _attack(run, spec, 2.0)
            else:
                os.kill(run.plant_pid(), signal.SIGKILL)
        m = _invariants(run)
        if fault == "kill_plant":
            assert m is None  # the plant's death is a failure, reported in one line
        else:
            assert m is not None, (fault, run.err[-2000:])
        if fault == "kill_agent":
            assert m is not None and m["network"]["process_died"] == 1
        if fault == "loss_and_forgeries":
            ref = _reference("duration=4.0", "network.loss=0.3")
            np.testing.assert_allclose(Result.load(out).states, ref.states, rtol=0, atol=1e-9)


def test_ports_are_chosen_where_no_outgoing_connection_can_take_them() -> None:
    from flotilla.runtime.transport import free_ports, port_in_use

    lo = int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    ports = free_ports(20, seed=3)
    assert len(set(ports)) == 20 and all(1024 <= p < lo for p in ports)
    assert not any(port_in_use("127.0.0.1", p) for p in ports)
    with socket.socket() as s:
        s.bind(("127.0.0.1", ports[0]))
        s.listen()
        assert port_in_use("127.0.0.1", ports[0])


def test_a_port_taken_after_it_was_chosen_is_named_by_the_process_that_needed_it(
    workdir: Path,
) -> None:
    from flotilla.runtime.launcher import AgentOptions, prepare
    from flotilla.runtime.spec import PORT_IN_USE

    sc = scenario.load(BASE, ["duration=1.0", "controller.batch=never"])
    live = workdir.parent / "live"
    spec = prepare(sc, workdir, live, AgentOptions())
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", spec.ports["2"]))
        s.listen()
        cmd = [sys.executable, "-m", "flotilla.runtime.agent"]
        p = subprocess.run(
            [*cmd, str(live / "runtime.json"), "2", "0"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert p.returncode == PORT_IN_USE
    assert p.stderr.strip() == f"agent 2: port {spec.ports['2']} on 127.0.0.1 is in use (2)"
    security.remove_private(Path(spec.private))
