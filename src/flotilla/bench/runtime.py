"""Benchmarks of the runtime: message latency on loopback, time per update with N processes.

``python -m flotilla.bench.runtime receive ENDPOINT KEY N`` is the receiving end of
the latency benchmark (a separate process, as an agent would be).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from flotilla import scenario
from flotilla.bench.record import Record
from flotilla.models.base import Array
from flotilla.runtime import schema
from flotilla.runtime.launcher import AgentOptions, AgentsFailed, run_agents
from flotilla.runtime.schema import SCHEMA_VERSION, PlanMessage, WireAssumed
from flotilla.runtime.transport import Bus, endpoint, free_ports

_RUN = "bench"


def _message(stamp: float, k: int) -> bytes:
    # a realistic message: an assumed control over a 10-step horizon, stamped in `t`
    wire = WireAssumed("1", 0.2, 0.2, [[0.1 * i] for i in range(10)], k)
    return schema.encode(PlanMessage(SCHEMA_VERSION, _RUN, "1", 0, k, stamp, wire))


def latency(n: int = 2000, gap: float = 0.001, warmup: int = 200) -> Array:
    """One-way latency of ``n`` plan messages from this process to another, ms.

    The receiver decodes and validates each message (:func:`flotilla.runtime.schema.decode`)
    and reads the monotonic clock (system-wide on Linux); the sender stamps the
    message just before encoding and publishing it. ``warmup`` messages are sent
    first and not counted.
    """
    ports = free_ports(2)
    recv_ep, send_ep = endpoint("127.0.0.1", ports[0]), endpoint("127.0.0.1", ports[1])
    key = f"flotilla/{_RUN}/1/plan"
    total = n + warmup
    proc = subprocess.Popen(
        # (not ``-m flotilla.bench.runtime``: the bench package imports this module, and runpy
        # warns when a module it is asked to run as __main__ is already imported)
        [sys.executable, "-c", "import sys; from flotilla.bench.runtime import _receive; _receive(sys.argv[1], sys.argv[2], int(sys.argv[3]))",
         recv_ep, key, str(total)],
        stdout=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    bus = Bus([send_ep], [recv_ep], schema.MAX_MESSAGE_BYTES)
    try:
        assert proc.stdout is not None
        if proc.stdout.readline().strip() != "ready":
            raise RuntimeError("the latency receiver did not start")
        # until the route exists, probes are lost: send them until the receiver acknowledges
        bus.subscribe(f"flotilla/{_RUN}/ack")
        for _ in range(500):
            bus.put(key, _message(-1.0, 0))
            if bus.recv(0.02) is not None:
                break
        for k in range(total):
            bus.put(key, _message(time.monotonic(), k + 1))
            time.sleep(gap)
        out, _ = proc.communicate(timeout=60)
    finally:
        bus.close()
        if proc.poll() is None:
            proc.kill()
    lat = np.asarray(json.loads(out.strip().splitlines()[-1]), float)
    return lat[warmup:] * 1e3


def _receive(ep: str, key: str, n: int) -> None:
    """The receiving end: print ``ready``, then the latencies (s) of ``n`` stamped messages as JSON."""
    bus = Bus([ep], [], schema.MAX_MESSAGE_BYTES)
    bus.subscribe(key)
    exp = schema.Expectations(_RUN, frozenset({"1"}), 2, 1)
    print("ready", flush=True)
    lat: list[float] = []
    acked = False
    until = time.monotonic() + 120
    while len(lat) < n and time.monotonic() < until:
        item = bus.recv(1.0)
        if item is None:
            continue
        msg = schema.decode(item[1], exp, "1")
        now = time.monotonic()
        if not isinstance(msg, PlanMessage):
            continue
        if msg.t < 0:
            if not acked:
                bus.put(f"flotilla/{_RUN}/ack", b"ok")
                acked = True
            continue
        lat.append(now - msg.t)
    print(json.dumps(lat), flush=True)
    bus.close()


def chain_scenario(n: int, duration: float) -> scenario.Scenario:
    """A chain of ``n`` 1-D double integrators under relative DRHC (Wang et al.'s settings)."""
    vehicles: list[dict[str, Any]] = [{"id": "0", "position": [0.0], "velocity": [0.0]}]
    offsets: dict[str, list[float]] = {}
    for i in range(1, n):
        vehicles.append(
            {"id": str(i), "position": [-1.3 * i], "velocity": [0.0], "leader": str(i - 1)}
        )
        offsets[str(i)] = [-1.0]
    return scenario.from_dict(
        {
            "name": f"chain{n}",
            "duration": duration,
            "model": {"type": "double_integrator", "dimension": 1},
            "vehicles": vehicles,
            "formation": {
                "phases": [{"start": 0.0, "offsets": offsets, "leader_velocity": {"0": [1.0]}}]
            },
            "controller": {"update_period": 0.2, "horizon": 2.0, "kappa": 50.0},
            "sim": {"plant_step": 0.2},
        }
    )


def update_time(n: int, duration: float = 4.0) -> dict[str, Any]:
    """Run a chain of ``n`` vehicles as ``n`` agent processes (+ the plant); its runtime metrics.

    The time per update is measured by the plant: from publishing the observations
    to having every plan (the controllers' work plus the network, on this machine's cores).
    """
    sc = chain_scenario(n, duration)
    with tempfile.TemporaryDirectory(prefix="flotilla-bench-") as d:
        options = AgentOptions(
            figures=False, progress=False, deadline=30.0, start_timeout=120.0 + 3.0 * n
        )
        try:
            code = run_agents(sc, Path(d) / "run", options)
        except AgentsFailed as e:
            tail = "".join(
                f.read_text(errors="replace")[-1500:] for f in sorted(e.logs.glob("plant*.log"))
            )
            raise RuntimeError(f"flotilla agents with {n} vehicles failed (status {e.status}):\n{tail}") from None
        if code != 0:
            raise RuntimeError(f"flotilla agents with {n} vehicles stopped (status {code})")
        m = json.loads((Path(d) / "run" / "metrics.json").read_text())
    return dict(m["runtime"])


if __name__ == "__main__":  # pragma: no cover
    if len(sys.argv) == 5 and sys.argv[1] == "receive":
        _receive(sys.argv[2], sys.argv[3], int(sys.argv[4]))
    else:
        print("usage: python -m flotilla.bench.runtime receive ENDPOINT KEY N", file=sys.stderr)
        sys.exit(2)


def suite(quick: bool) -> list[Record]:
    """The ``runtime`` suite of ``flotilla bench``: ``runtime.latency`` and ``runtime.n<N>.update``.

    ``--quick``: 500 messages and 3 and 10 vehicle processes (each process's start-up,
    about a second of CPU, is most of a quick suite's time); otherwise 2000 messages and
    3, 30 and 100 processes.
    """
    lat = latency(500 if quick else 2000)
    out = [
        Record("runtime.latency", "median", float(np.median(lat)), "ms"),
        Record("runtime.latency", "p99", float(np.percentile(lat, 99)), "ms"),
    ]
    for n in (3, 10) if quick else (3, 30, 100):
        r = update_time(n, duration=2.0 if quick else 4.0)
        out.append(Record(f"runtime.n{n}.update", "median", float(r["update_ms"]["median"]), "ms"))
    return out
