"""One transition of the study, measured and explained: where the last vehicles lost their time.

Runs one geometry of ``flotilla reproduce transitions`` (``swap`` or ``random``, N, seed) with one of
its flotilla methods (default: the default, corridors with the priority rule), prints the study's
metrics, the median of each vehicle's arrival after its free flight (its arrival time minus its
start-to-goal distance at 1 m/s), and for the last vehicles to arrive their path length and how long
they were slow; ``--stops`` lists every stop longer than the deadlock time (where and when);
``--livelocks`` the first 5 s window without 0.1 m of progress of every vehicle in a livelock
(when, how far from the centre and from its goal, its mean speed in it).

Usage::

    python scripts/transition_diag.py swap 100 0 [--method "corridor, priority"] [--stops] [--livelocks] [--set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from flotilla.collisions import (
    DEADLOCK_TIME,
    GOAL_TOLERANCE,
    LIVELOCK_PROGRESS,
    LIVELOCK_TIME,
    STOP_SPEED,
    livelocks,
)
from flotilla.reproduce import transitions as tr
from flotilla.reproduce.common import Job, run_job


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("case", choices=tr.CASES)
    ap.add_argument("n", type=int)
    ap.add_argument("seed", type=int)
    ap.add_argument("--method", default="corridor, priority", choices=list(tr.METHODS))
    ap.add_argument("--set", dest="sets", action="append", default=[], help="extra override KEY=VALUE")
    ap.add_argument("--stops", action="store_true", help="list the stops longer than the deadlock time")
    ap.add_argument("--livelocks", action="store_true", help="list the first livelock window of each vehicle in one")
    ap.add_argument("--last", type=int, default=8, help="how many of the last vehicles to show")
    a = ap.parse_args()
    _, t_free, sets = tr.geometry(a.case, a.n, a.seed)
    large = a.n >= tr.LARGE
    job = Job("diag", "swap-circle", (*sets, *tr.METHODS[a.method], *(tr.LARGE_SETS if large else ()), *a.sets), allow_large=large)
    t0 = time.perf_counter()
    out = run_job(job)
    wall = time.perf_counter() - t0
    r, m = out.result, out.metrics
    P = r.states[:, :, list(r.position_indices)]
    V = r.states[:, :, list(r.velocity_indices)]
    G = np.asarray(r.meta["goals"], float)
    T = r.times
    speed = np.sqrt((V * V).sum(axis=-1))
    keys = ("vehicle_collisions", "min_vehicle_clearance", "success_rate", "unfinished", "time_to_finish",
            "longest_stop", "deadlocks", "livelocks", "fallbacks")
    print(json.dumps({k: m.get(k) for k in keys}), f"free flight {t_free:.1f} s, wall {wall:.0f} s, max speed {speed.max():.4f} m/s")
    err = np.sqrt(((P - G[None]) ** 2).sum(axis=-1))
    inside = err <= GOAL_TOLERANCE
    arrive = np.full(P.shape[1], np.nan)
    for v in range(P.shape[1]):
        out_k = np.flatnonzero(~inside[:, v])
        if inside[-1, v]:
            arrive[v] = T[min(out_k[-1] + 1, len(T) - 1)] if out_k.size else 0.0
    d0 = np.linalg.norm(G - P[0], axis=1)
    late = arrive - d0
    path = np.sqrt((np.diff(P, axis=0) ** 2).sum(axis=-1)).sum(axis=0)
    ll = livelocks(P, G, T)
    print(f"arrival after free flight: median {np.nanmedian(late):.2f} s, mean {np.nanmean(late):.2f} s")
    for v in np.argsort(-np.nan_to_num(arrive, nan=1e9))[: a.last]:
        slow = (speed[:, v] < 0.5) & ~inside[:, v]
        print(f"vehicle {v}: {d0[v]:.1f} m, arrived {arrive[v]:.1f} s ({late[v]:.1f} s after its free flight), "
              f"path {path[v]:.1f} m, slower than 0.5 m/s for {slow.sum() * (T[1] - T[0]):.1f} s, livelock {bool(ll[v])}")
    if a.stops:
        dt = float(T[1] - T[0])
        stuck = ~inside & (speed < STOP_SPEED)
        for v in range(P.shape[1]):
            best, cur, start, at = 0, 0, 0, 0
            for k in range(len(T)):
                if stuck[k, v]:
                    start = k if cur == 0 else start
                    cur += 1
                    if cur > best:
                        best, at = cur, start
                else:
                    cur = 0
            if (best - 1) * dt > DEADLOCK_TIME:
                print(f"vehicle {v}: stopped {(best - 1) * dt:.1f} s from t = {T[at]:.1f} s, "
                      f"{np.linalg.norm(P[at, v]):.2f} m from the centre, {err[at, v]:.2f} m from its goal")

    if a.livelocks:
        dt = float(T[1] - T[0])
        w = int(np.ceil(LIVELOCK_TIME / dt - 1e-9))
        for v in np.flatnonzero(ll):
            for k in range(len(T) - w):
                seg = err[k : k + w + 1, v]
                if (seg > GOAL_TOLERANCE).all() and seg.min() > seg[0] - LIVELOCK_PROGRESS:
                    print(f"vehicle {v}: livelock from t = {T[k]:.1f} s, {np.linalg.norm(P[k, v]):.2f} m from the centre, "
                          f"{err[k, v]:.2f} m from its goal, mean speed {speed[k : k + w + 1, v].mean():.2f} m/s")
                    break


if __name__ == "__main__":
    main()
