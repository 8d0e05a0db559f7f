"""The antipodal swap: no avoidance vs convexified vs mixed-integer keep-out (``flotilla reproduce swap``).

Luis & Schoellig (RA-L 2019) benchmark multi-agent transitions with agents on a circle
swapping to antipodal points: success rate, collisions, time to finish and compute per
agent. We run ``swap-circle`` (2-D double integrators, DRHC, neighbours 1 m apart on the
circle, radius 0.25 m) for each fleet size and seed (a seeded 0.05 m jitter of the
start positions) with ``controller.avoidance.mode`` = ``off`` (no keep-out),
``soft`` (ℓ1-softened separating planes, the convexified keep-out) and ``exact``
(mixed-integer octagon disjunctions on the nearest neighbours' first steps, on the
Fukushima family's MIQP backend), and write ``report.md``, ``summary.json`` and figures
(paths, closest distance over time, a histogram of closest approaches).
Collisions are counted on the plant's log step. Buffered Voronoi cells are not included.
From N = 64 on the fleet runs in one process (:class:`~flotilla.control.avoid_fleet.AvoidingFleet`)
and solves its local problems with rows in one batch (:mod:`flotilla.control.avoid_batch`).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from flotilla import scenario
from flotilla.build import build
from flotilla.collisions import avoidance_metrics, pair_contacts
from flotilla.reproduce.common import md_table, reproduction

NAME = "swap"
DESCRIPTION = "Antipodal swap on a circle: no avoidance vs convexified vs mixed-integer keep-out"
#: fleet sizes of the full study (N = 1000 runs one seed, convexified only: see the report)
SIZES = (10, 25, 100, 1000)
MODES = ("off", "soft", "exact")
#: the mixed-integer keep-out is run up to this fleet size (its branch and bound per vehicle)
EXACT_MAX = 25
JITTER = 0.05


def duration_for(n: int) -> float:
    """A run long enough to cross the circle (its diameter at ~1 m/s, deadlock resolution), s."""
    radius = 1.0 / (2 * math.sin(math.pi / n))
    return float(round(max(40.0, 2.5 * 2 * radius + 30.0)))


def overrides(n: int, mode: str, seed: int) -> list[str]:
    """The ``--set`` overrides of one run."""
    return [
        f"vehicles.count={n}",
        f"vehicles.jitter={JITTER}",
        f"seed={seed}",
        f"duration={duration_for(n)}",
        f"controller.avoidance.mode={mode}",
    ]


def run_one(n: int, mode: str, seed: int) -> tuple[dict[str, Any], Any]:
    """One swap: its metrics (and compute per agent and per update) and its result."""
    sc = scenario.load("swap-circle", overrides(n, mode, seed))
    run = build(sc)
    t0 = time.perf_counter()
    r = run.simulator.run()
    wall = time.perf_counter() - t0
    m = avoidance_metrics(r)
    st = r.solve_times
    solves = max(int(r.meta["solves"]), 1)
    _, _, _, closest = pair_contacts(r.states[:, :, list(r.position_indices)], np.asarray(r.meta["radii"]))
    m.update(
        n=n,
        mode=mode,
        seed=seed,
        wall_s=wall,
        fallbacks=int(r.fallbacks.sum()),
        compute_per_agent_ms=1e3 * float(st.sum()) / solves,
        fleet_update_ms_median=1e3 * float(np.median(st.sum(axis=1))),
        closest=closest.tolist(),
    )
    return m, r


@reproduction
def reproduce(
    out: str | Path,
    seeds: int = 3,
    progress: bool = True,
    sizes: tuple[int, ...] = SIZES,
    modes: tuple[str, ...] = MODES,
) -> Path:
    """Run the study and write ``report.md``, ``summary.json`` and the figures.

    Parameters
    ----------
    out : str or Path
    seeds : int
        Seeds per fleet size up to 100 (N = 1000 runs seed 0 only).
    progress : bool
    sizes : tuple of int
    modes : tuple of str

    Returns
    -------
    Path
        The report.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plan = []
    for n in sizes:
        for mode in modes:
            if mode == "exact" and n > EXACT_MAX:
                continue
            if n >= 1000 and mode != "soft":
                continue
            for seed in range(seeds if n < 1000 else 1):
                plan.append((n, mode, seed))
    runs: list[dict[str, Any]] = []
    shown: dict[tuple[int, str], Any] = {}
    for n, mode, seed in tqdm(plan, desc="swap", disable=not progress):
        m, r = run_one(n, mode, seed)
        runs.append(m)
        if seed == 0 and n == min(sizes):
            shown[(n, mode)] = r
    summary = {"runs": [{k: v for k, v in m.items() if k != "closest"} for m in runs]}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    _figures(runs, shown, out)
    report = out / "report.md"
    report.write_text(_report(runs, seeds))
    return report


def _figures(runs: list[dict[str, Any]], shown: dict[tuple[int, str], Any], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if shown:
        fig, axes = plt.subplots(1, len(shown), figsize=(4.2 * len(shown), 4.2), squeeze=False)
        for ax, ((n, mode), r) in zip(axes[0], sorted(shown.items(), key=lambda kv: MODES.index(kv[0][1]))):
            P = r.states[:, :, list(r.position_indices)]
            for v in range(P.shape[1]):
                ax.plot(P[:, v, 0], P[:, v, 1], lw=0.8)
                ax.plot(*P[0, v], "o", ms=3, color="k")
            ax.set_aspect("equal")
            ax.set_title(f"N = {n}, avoidance {mode}")
            ax.set_xlabel("x, m")
            ax.set_ylabel("y, m")
        fig.tight_layout()
        fig.savefig(out / "swap_paths.png", dpi=110)
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(6.5, 4))
        for (_, mode), r in sorted(shown.items(), key=lambda kv: MODES.index(kv[0][1])):
            P = r.states[:, :, list(r.position_indices)]
            dmin = [float(cKDTree(P[k]).query(P[k], k=2)[0][:, 1].min()) for k in range(P.shape[0])]
            ax.plot(r.times, dmin, label=f"{mode}")
        ax.axhline(0.5, color="r", ls="--", lw=0.8, label="2 radii")
        ax.set_xlabel("t, s")
        ax.set_ylabel("closest pair distance, m")
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / "swap_distance.png", dpi=110)
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for mode in MODES:
        vals = [c for m in runs if m["mode"] == mode for c in m["closest"]]
        if vals:
            ax.hist(vals, bins=40, alpha=0.5, label=mode)
    ax.axvline(0.5, color="r", ls="--", lw=0.8)
    ax.set_xlabel("closest approach of a vehicle to any other (centres), m")
    ax.set_ylabel("vehicles")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "swap_closest.png", dpi=110)
    plt.close(fig)


def _report(runs: list[dict[str, Any]], seeds: int) -> str:
    rows = []
    keys = sorted({(m["n"], m["mode"]) for m in runs}, key=lambda k: (k[0], MODES.index(k[1])))
    for n, mode in keys:
        ms = [m for m in runs if m["n"] == n and m["mode"] == mode]
        finish = [m["time_to_finish"] for m in ms if m["time_to_finish"] is not None]
        rows.append(
            [
                n,
                mode,
                len(ms),
                f"{np.mean([m['success_rate'] for m in ms]) * 100:.1f} %",
                sum(m["vehicle_collisions"] for m in ms),
                f"{min(m['min_vehicle_clearance'] for m in ms):.3f}",
                f"{np.mean(finish):.1f}" if finish else "-",
                sum(m["deadlocks"] for m in ms),
                f"{np.mean([m['compute_per_agent_ms'] for m in ms]):.2f}",
                f"{np.mean([m['fleet_update_ms_median'] for m in ms]):.1f}",
            ]
        )
    header = [
        "N", "avoidance", "runs", "success", "colliding pairs", "min clearance (m)",
        "time to finish (s)", "deadlocks", "compute per agent (ms)", "fleet update, median (ms)",
    ]
    return "\n".join(
        [
            "# Antipodal swap on a circle",
            "",
            "`swap-circle`: N 2-D double integrators on a circle sized so neighbours start 1 m apart,",
            "each driving to its antipodal point with DRHC (δ = 0.2 s, T = 2 s, |u| ≤ 1 m/s²);",
            f"radius 0.25 m, keep-out margin 0.1 m; start positions jittered by {JITTER} m (seeded).",
            "Deadlock rules: a vehicle stopped short of its goal yields to its right for 2 s, and",
            "the free gap between two predictions is split 0.8 / 0.2 by id (priority_share = 0.3).",
            "From N = 64 on the fleet runs in one process with its row problems in one batch.",
            "Collisions (pairs closer than 2 radii) are counted on the plant's log step (δ/10).",
            "Success: every vehicle within 0.1 m of its goal at the end; time to finish: when the",
            "last one arrived; deadlocks: vehicles stopped short of their goal for more than 5 s.",
            "Compute per agent is the wall time of one local update, measured in one process on a",
            "shared machine (see the note on load); the fleet update is the sum over all vehicles",
            "(what one process needs; distributed, each vehicle computes only its own).",
            f"{seeds} seeds per size up to 100; N = 1000 one seed, convexified only; the",
            f"mixed-integer keep-out up to N = {EXACT_MAX}.",
            "",
            md_table(header, rows),
            "",
            "![paths](swap_paths.png)",
            "",
            "![distance](swap_distance.png)",
            "",
            "![closest](swap_closest.png)",
            "",
            "Generated by `flotilla reproduce swap`.",
            "",
        ]
    )


__all__ = ["DESCRIPTION", "NAME", "reproduce", "run_one"]
