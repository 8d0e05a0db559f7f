"""The live Foxglove server's cost: a 100-vehicle run without and with ``--live`` (``flotilla bench live``).

The headless client of the measurement is :mod:`flotilla.bench.live_client` (a separate
process, as Foxglove would be).
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from typing import Any

from flotilla import scenario
from flotilla.bench.record import Record
from flotilla.build import build
from flotilla.live import LiveServer


def live(quick: bool = False, vehicles: int = 100, duration: float | None = None) -> list[Record]:
    """Wall time of a ``vehicles``-vehicle run (``scale``) without and with the live server.

    Wall and CPU time (of this process, every thread: the SDK's sending threads too) of
    ``Simulator.run``. Modes, interleaved over the repetitions (medians reported): ``off`` (no server),
    ``live`` (server, no client), ``live+client`` (one headless client in another
    process, subscribed to every channel), ``live+client,every`` (the same with
    ``budget=1``: every update published, the raw cost). The records of ``flotilla bench live``.
    """
    reps = 2 if quick else 5
    dur = duration if duration is not None else (8.0 if quick else 100.0)  # quick: 40 updates
    sc = scenario.load("scale", [f"vehicles.count={vehicles}", f"duration={dur!r}"])
    modes = ("off", "live", "live+client", "live+client,every")
    wall: dict[str, list[float]] = {m: [] for m in modes}
    cpu: dict[str, list[float]] = {
        m: [] for m in modes
    }  # this process, every thread (the SDK's too)
    extra: dict[str, list[dict[str, Any]]] = {m: [] for m in modes}
    build(sc).simulator.run()  # warm-up (and the imports of every mode)
    with LiveServer("127.0.0.1", 0) as server:
        server.advertise(build(sc).simulator)
    for _ in range(reps):
        for mode in modes:
            sim = build(sc).simulator
            if mode == "off":
                c, t = time.process_time(), time.perf_counter()
                sim.run()
                wall[mode].append(time.perf_counter() - t)
                cpu[mode].append(time.process_time() - c)
                continue
            budget = 1.0 if mode.endswith("every") else 0.05
            with LiveServer("127.0.0.1", 0, budget=budget) as server:
                client = None
                server.advertise(sim)  # as the CLI does, before the run
                if "client" in mode:
                    client = subprocess.Popen(
                        [sys.executable, "-m", "flotilla.bench.live_client", server.url],
                        stdout=subprocess.DEVNULL,
                    )
                    if not server.wait_for_client(60.0):
                        client.kill()
                        raise RuntimeError("the bench client did not connect")
                    time.sleep(0.5)  # every subscription in
                c, t = time.process_time(), time.perf_counter()
                r = sim.run(observer=server)
                wall[mode].append(time.perf_counter() - t)
                cpu[mode].append(time.process_time() - c)
            if client is not None:
                client.wait(60)
            extra[mode].append({**server.stats, "updates": len(r.update_times)})
    base = statistics.median(wall["off"])
    base_cpu = statistics.median(cpu["off"])
    out = [
        Record(f"live.scale{vehicles}.off", "wall", base, "s"),
        Record(f"live.scale{vehicles}.off", "cpu", base_cpu, "s"),
    ]
    for mode in modes[1:]:
        w = statistics.median(wall[mode])
        name = f"live.scale{vehicles}.{mode.replace('+', '_').replace(',', '_')}"
        out.append(Record(name, "wall", w, "s"))
        out.append(Record(name, "overhead", 100.0 * (w - base) / base, "%"))
        c_ = statistics.median(cpu[mode])
        out.append(Record(name, "cpu", c_, "s"))
        out.append(Record(name, "cpu_overhead", 100.0 * (c_ - base_cpu) / base_cpu, "%"))
        pub = statistics.median(e["publish_s"] for e in extra[mode])
        frames = statistics.median(e["frames"] for e in extra[mode])
        out.append(Record(name, "publish", pub, "s"))
        share = statistics.median(e["publish_s"] / w_ for e, w_ in zip(extra[mode], wall[mode]))
        out.append(Record(name, "publish_share", 100.0 * share, "%"))
        cpu_share = statistics.median(
            e["publish_cpu_s"] / c_ for e, c_ in zip(extra[mode], cpu[mode])
        )
        out.append(Record(name, "publish_cpu_share", 100.0 * cpu_share, "%"))
        out.append(Record(name, "frames", float(frames), "frames"))
        if frames:
            out.append(Record(name, "per_frame", 1e3 * pub / frames, "ms"))
    return out


__all__ = ["live"]
