"""The live Foxglove server's cost: a 100-vehicle run without and with ``--live`` (``flotilla bench live``).

``python -m flotilla.bench.live URL`` is the headless client of the measurement (a separate
process, as Foxglove would be): it subscribes to every channel and reads until the server closes.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from typing import Any

from flotilla import scenario
from flotilla.bench.record import Record
from flotilla.build import build
from flotilla.live import LiveServer


def drain(url: str, timeout: float = 600.0) -> int:
    """A headless client: subscribe to every channel, read until the server closes; messages read.

    ``python -m flotilla.bench.live ws://127.0.0.1:PORT`` (needs the ``websockets`` package); what
    :func:`bench` connects as "one client".
    """
    from websockets.exceptions import ConnectionClosed  # the test extra's client
    from websockets.sync.client import connect

    until = time.monotonic() + timeout
    while True:
        try:
            ws = connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None)  # type: ignore[list-item]
            break
        except OSError:
            if time.monotonic() > until:
                raise
            time.sleep(0.05)
    n, next_id = 0, 1
    with ws:
        while time.monotonic() < until:
            try:
                frame = ws.recv(timeout=1.0)
            except TimeoutError:
                continue
            except ConnectionClosed:
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        subs.append({"id": next_id, "channelId": ch["id"]})
                        next_id += 1
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            else:
                n += 1
    return n


def live(quick: bool = False, vehicles: int = 100, duration: float | None = None) -> list[Record]:
    """Wall time of a ``vehicles``-vehicle run (``scale``) without and with the live server.

    Modes, interleaved over the repetitions (medians reported): ``off`` (no server),
    ``live`` (server, no client), ``live+client`` (one headless client in another
    process, subscribed to every channel), ``live+client,every`` (the same with
    ``budget=1``: every update published, the raw cost). The records of ``flotilla bench live``.
    """
    reps = 2 if quick else 5
    dur = duration if duration is not None else (20.0 if quick else 100.0)
    sc = scenario.load("scale", [f"vehicles.count={vehicles}", f"duration={dur!r}"])
    modes = ("off", "live", "live+client", "live+client,every")
    wall: dict[str, list[float]] = {m: [] for m in modes}
    extra: dict[str, list[dict[str, Any]]] = {m: [] for m in modes}
    build(sc).simulator.run()  # warm-up (and the imports of every mode)
    with LiveServer("127.0.0.1", 0) as server:
        server.advertise(build(sc).simulator)
    for _ in range(reps):
        for mode in modes:
            sim = build(sc).simulator
            if mode == "off":
                t = time.perf_counter()
                sim.run()
                wall[mode].append(time.perf_counter() - t)
                continue
            budget = 1.0 if mode.endswith("every") else 0.05
            with LiveServer("127.0.0.1", 0, budget=budget) as server:
                client = None
                server.advertise(sim)  # as the CLI does, before the run
                if "client" in mode:
                    client = subprocess.Popen(
                        [sys.executable, "-m", "flotilla.bench.live", server.url],
                        stdout=subprocess.DEVNULL,
                    )
                    if not server.wait_for_client(60.0):
                        client.kill()
                        raise RuntimeError("the bench client did not connect")
                    time.sleep(0.5)  # every subscription in
                t = time.perf_counter()
                r = sim.run(observer=server)
                wall[mode].append(time.perf_counter() - t)
            if client is not None:
                client.wait(60)
            extra[mode].append({**server.stats, "updates": len(r.update_times)})
    base = statistics.median(wall["off"])
    out = [Record(f"live.scale{vehicles}.off", "wall", base, "s")]
    for mode in modes[1:]:
        w = statistics.median(wall[mode])
        name = f"live.scale{vehicles}.{mode.replace('+', '_').replace(',', '_')}"
        out.append(Record(name, "wall", w, "s"))
        out.append(Record(name, "overhead", 100.0 * (w - base) / base, "%"))
        pub = statistics.median(e["publish_s"] for e in extra[mode])
        frames = statistics.median(e["frames"] for e in extra[mode])
        out.append(Record(name, "publish", pub, "s"))
        share = statistics.median(e["publish_s"] / w_ for e, w_ in zip(extra[mode], wall[mode]))
        out.append(Record(name, "publish_share", 100.0 * share, "%"))
        out.append(Record(name, "frames", float(frames), "frames"))
        if frames:
            out.append(Record(name, "per_frame", 1e3 * pub / frames, "ms"))
    return out


__all__ = ["drain", "live"]


if __name__ == "__main__":  # pragma: no cover
    print(drain(sys.argv[1]))
