"""``--live``: a Foxglove WebSocket server while a run goes, checked with an independent client.

The client (``flotilla.bench.live_client``, the bench's: the ``websockets`` package speaking the
Foxglove WebSocket protocol, protobuf decoded with ``foxglove-schemas-protobuf``)
connects, sees the channels advertised, subscribes, and every pose it receives must
equal the run's saved trajectory at that message's time.
"""

from __future__ import annotations

import json
import math
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flotilla import scenario
from flotilla.build import build
from flotilla.sim.result import Result

pytest.importorskip("foxglove")
pytest.importorskip("websockets")
pytest.importorskip("foxglove_schemas_protobuf")

from flotilla.bench import live_client as fc
from flotilla.live import LiveServer

TIMEOUT = 240


def _start(cmd: list[str]) -> tuple[subprocess.Popen[str], str]:
    """Start a flotilla command; the live server's URL it prints on stderr."""
    p = subprocess.Popen(
        [sys.executable, "-m", "flotilla", *cmd],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stderr is not None
    line = p.stderr.readline()
    m = re.search(r"ws://127\.0\.0\.1:(\d+)", line)
    assert m, line
    assert int(m.group(1)) > 0
    return p, m.group(0)


def _finish(p: subprocess.Popen[str]) -> str:
    _, err = p.communicate(timeout=TIMEOUT)
    assert p.returncode == 0, err[-3000:]
    return err


def check_poses(got: fc.Received, r: Result) -> int:
    """Every received pose equals the trajectory at its log time; the number checked."""
    pos = list(r.position_indices)
    row_of = {round(float(t) * 1e9): k for k, t in enumerate(r.times)}
    n = 0
    for v, vid in enumerate(r.vehicles):
        for t_ns, msg in got.messages.get(f"/vehicles/{vid}/pose", []):
            k = row_of[t_ns]  # a log time of the run
            assert msg.timestamp.seconds * 10**9 + msg.timestamp.nanos == t_ns
            assert msg.frame_id == "world"
            assert msg.pose.position.x == r.states[k, v, pos[0]]
            assert msg.pose.position.y == (r.states[k, v, pos[1]] if len(pos) > 1 else 0.0)
            if "theta" in r.state_names:
                q = msg.pose.orientation
                th = r.states[k, v, r.state_names.index("theta")]
                assert math.remainder(2 * math.atan2(q.z, q.w) - th, 2 * math.pi) == pytest.approx(
                    0, abs=1e-9
                )
            n += 1
    return n


def test_run_streams_to_a_client(tmp_path: Path) -> None:
    out = tmp_path / "run"
    p, url = _start(
        ["run", "kamel2015-obstacles", "--live", "0", "--live-wait", "120", "--set", "duration=2.0",
         "--out", str(out), "--no-figures", "-q"]
    )  # fmt: skip
    try:
        got = fc.watch(url, lambda topic: True, lambda g: False, timeout=TIMEOUT)
    finally:
        err = _finish(p)
    r = Result.load(out)
    # the advertised channels are the MCAP export's topics and schemas
    from flotilla.export import export_mcap

    e = export_mcap(out, tmp_path / "run.mcap")
    assert got.topics() == e.schemas
    assert got.server["name"] == "flotilla"
    # what arrived is the run: poses, the last state, stats, plans, the obstacles
    assert check_poses(got, r) >= 2 * len(r.vehicles)
    last = got.messages["/vehicles/1/pose"][-1][0]
    assert last == round(r.times[-1] * 1e9)
    pos = list(r.position_indices)
    for t_ns, s in got.messages["/vehicles/2/stats"]:
        k = int(np.flatnonzero(np.round(r.update_times * 1e9) == t_ns)[0])
        row = int(np.searchsorted(r.times, r.update_times[k] - 1e-9))
        assert s["position_error"] == pytest.approx(
            np.linalg.norm(r.errors[row, 1, pos]), rel=1e-12
        )
        assert s["solve_time_ms"] == pytest.approx(1e3 * r.solve_times[k, 1], rel=1e-12)
        assert s["status"] == r.statuses[k, 1]
    t_ns, plan = got.messages["/vehicles/3/plan"][0]
    row = int(np.searchsorted(r.times, t_ns / 1e9 - 1e-9))
    assert len(plan.poses) == r.plans.shape[2] + 1
    assert plan.poses[0].position.x == r.states[row, 2, 0]
    obstacles = got.messages["/obstacles"][0][1]
    assert len(obstacles.entities) == 10
    assert "frames" not in err  # -q: no summary


def test_agents_stream_to_a_client(tmp_path: Path) -> None:
    out = tmp_path / "agents"
    p, url = _start(
        ["agents", "wang2011-sim1-relative", "--live", "0", "--live-wait", "120",
         "--set", "duration=1.0", "--out", str(out), "--no-figures", "-q"]
    )  # fmt: skip
    try:
        got = fc.watch(
            url, lambda topic: topic.endswith("/pose") or topic == "/tf", lambda g: False,
            timeout=TIMEOUT, connect_timeout=TIMEOUT,
        )  # fmt: skip
    finally:
        _finish(p)
    r = Result.load(out)
    assert {f"/vehicles/{v}/pose" for v in r.vehicles} <= set(got.topics())
    assert check_poses(got, r) >= 2 * len(r.vehicles)
    tf = got.messages["/tf"][-1][1]
    assert [x.child_frame_id for x in tf.transforms] == [f"vehicle/{v}" for v in r.vehicles]


def test_no_client_costs_no_messages() -> None:
    sim = build(scenario.load("wang2011-sim1-relative", ["duration=2.0"])).simulator
    with LiveServer("127.0.0.1", 0) as live:
        r = sim.run(observer=live)
    assert live.stats["messages"] == 0 and live.stats["peak_clients"] == 0
    assert live.stats["updates"] == len(r.update_times)


def test_a_slow_client_does_not_hold_the_run_back() -> None:
    """A client that never reads: the SDK's backlog fills, is reported, and the run goes on."""
    from websockets.sync.client import connect

    sim = build(scenario.load("scale", ["vehicles.count=100", "duration=20.0"])).simulator
    with LiveServer("127.0.0.1", 0, backlog=16, budget=1.0, max_rate=1e6) as live:
        live.advertise(sim)
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", live.port))
        with connect(
            f"ws://127.0.0.1:{live.port}", sock=sock, subprotocols=[fc.SUBPROTOCOL], max_queue=1
        ) as ws:
            channels: list[dict] = []
            until = time.monotonic() + 2.0
            while time.monotonic() < until:
                try:
                    msg = json.loads(ws.recv(timeout=0.2))
                except TimeoutError:
                    continue
                if msg["op"] == "advertise":
                    channels += msg["channels"]
            subs = [{"id": i + 1, "channelId": c["id"]} for i, c in enumerate(channels)]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            assert live.wait_for_client(10.0)
            t = time.perf_counter()
            r = sim.run(observer=live)
            wall = time.perf_counter() - t
    assert live.stats["frames"] == len(r.update_times) + 1  # every update, then the last state
    assert live.stats["client_backlog_full"] >= 1
    assert wall < 60


def test_realtime_publishes_every_log_time_when_due() -> None:
    import threading

    sim = build(scenario.load("wang2011-sim1-relative", ["duration=1.0"])).simulator
    got: list[fc.Received] = []
    with LiveServer("127.0.0.1", 0, realtime=True, max_rate=1e6) as live:
        live.advertise(sim)
        client = threading.Thread(
            target=lambda: got.append(fc.watch(live.url, lambda t: t == "/tf", lambda g: False)),
            daemon=True,
        )
        client.start()
        assert live.wait_for_client(30.0)
        t = time.perf_counter()
        r = sim.run(observer=live)
        wall = time.perf_counter() - t
    client.join(30)
    assert wall >= 1.0
    # every log time is published or (had the loaded machine held the run back) skipped
    assert live.stats["frames"] + live.stats["skipped"] == len(r.times)
    assert live.stats["frames"] >= 0.9 * len(r.times)
    stamps = [t for t, _ in got[0].messages["/tf"]]
    assert stamps == sorted(stamps) and len(stamps) >= 0.9 * len(r.times)


def test_realtime_paces_the_run(tmp_path: Path) -> None:
    t = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-m", "flotilla", "run", "wang2011-sim1-relative", "--realtime",
         "--set", "duration=1.5", "--out", str(tmp_path / "rt"), "--no-figures", "-q"],
        capture_output=True, text=True, timeout=TIMEOUT,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert time.perf_counter() - t >= 1.5


def test_live_options(capsys) -> None:
    from flotilla.cli import main

    with pytest.raises(SystemExit):
        main(["run", "wang2011-sim1-relative", "--live", "70000"])
    assert "port must be in 0..65535" in capsys.readouterr().err
    for cmd in (["run"], ["agents"]):
        with pytest.raises(SystemExit) as exc:
            main([*cmd, "--help"])
        assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.count("--live [PORT]") >= 2 and "--realtime" in out
