"""The antipodal swap: routes and keep-out methods compared (``flotilla reproduce swap``).

Luis & Schoellig (RA-L 2019) benchmark multi-agent transitions with agents on a circle
swapping to antipodal points: success rate, collisions, time to finish and compute per
agent. We run ``swap-circle`` (2-D double integrators, DRHC, neighbours 1 m apart on the
circle, radius 0.25 m) for each fleet size, seed (a seeded 0.05 m jitter of the start
positions) and route of the references (``straight`` to the goal, or ``rotary``: half a
turn counter-clockwise about the centre, the built-in's) with ``controller.avoidance.mode``
= ``off`` (no keep-out), ``soft`` (ℓ1-softened separating planes, the convexified keep-out)
and ``exact`` (mixed-integer octagon disjunctions on the nearest neighbours' first steps, on
the Fukushima family's MIQP backend), and ``voronoi`` (soft rows on buffered Voronoi cells)
where this flotilla has ``controller.avoidance.planes``. Writes ``report.md``,
``summary.json`` and figures (paths, closest distance over time, a histogram of closest
approaches). Collisions are counted on the plant's log step. From N = 64 on the fleet runs
in one process (:class:`~flotilla.control.drhc.fleet.AvoidingFleet`) and solves its local
problems with rows in one batch (:mod:`flotilla.control.keepout.batch`).
"""

from __future__ import annotations

import json
import math
import resource
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from flotilla import scenario
from flotilla.build import build
from flotilla.collisions import avoidance_metrics, pair_contacts
from flotilla.control.drhc.fleet import AvoidingFleet
from flotilla.formation.generate import rotary_route, rotary_shrink_default
from flotilla.reproduce.common import md_table, reproduction
from flotilla.scenario import AvoidanceSpec

NAME = "swap"
DESCRIPTION = "Antipodal swap on a circle: straight vs rotary routes, no avoidance vs convexified vs mixed-integer keep-out"
#: fleet sizes of the full study (N = 1000 runs one seed, convexified only: see the report)
SIZES = (10, 25, 100, 1000)
MODES = ("off", "soft", "exact")
#: every mode, in the report's order (``voronoi``: soft rows on buffered Voronoi cells)
ALL_MODES = ("off", "soft", "exact", "voronoi")
#: from this size on: one seed, soft, the built-in's route, with ``LARGE_SETS``
LARGE = 1000
#: the overrides of a large run (the fleet in one batch; no plans kept)
LARGE_SETS = ("controller.batch=always", "sim.keep_plans=none")
#: the study's own sizes skip the memory estimate's check (N = 1,000 × 494 s: 3.7 GB measured);
#: a larger ``--sizes`` must pass it, so it is refused in one line before anything is allocated
ALLOW_LARGE_MAX = 1000
#: the mixed-integer keep-out is run up to this fleet size (its branch and bound per vehicle)
EXACT_MAX = 25
JITTER = 0.05
#: the route of the study's references (the built-in's); ``ROUTES`` are compared
ROUTE = "rotary"
ROUTES = ("straight", "rotary")
#: the built-in's keep-out margin, m
MARGIN = 0.1
#: the straight route's best deadlock rule (docs/avoidance.md): priority by id
STRAIGHT_PRIORITY = 0.3


def route_time(n: int, route: str, shrink: float | None = None) -> float:
    """Time the reference of an N-vehicle swap takes to its goal at 1 m/s (``route``), s."""
    radius = 1.0 / (2 * math.sin(math.pi / n))
    if route == "straight":
        return 2 * radius
    c = rotary_shrink_default(1.0, 2 * 0.25 + MARGIN) if shrink is None else shrink
    goal = np.array([[-radius, 0.0]])
    times, _ = rotary_route(-goal, goal, np.zeros(2), radius, c, 1.0)
    return float(times[-1])


def duration_for(n: int, route: str = "straight") -> float:
    """A run long enough to cross the circle at ~1 m/s (and, straight, for the jam to dissolve), s."""
    if route == "straight":
        return float(round(max(40.0, 2.5 * route_time(n, route) + 30.0)))
    return float(round(max(40.0, 1.1 * route_time(n, route) + 20.0)))


def overrides(n: int, mode: str, seed: int, route: str = ROUTE) -> list[str]:
    """The ``--set`` overrides of one run (``mode`` ``"voronoi"``: soft with Voronoi planes).

    The straight route runs with its best deadlock rule (priority by id, ``STRAIGHT_PRIORITY``).
    """
    sets = [
        f"vehicles.count={n}",
        f"vehicles.jitter={JITTER}",
        f"vehicles.route={route}",
        f"seed={seed}",
        f"duration={duration_for(n, route)}",
    ]
    if route == "straight":
        sets.append(f"controller.avoidance.priority_share={STRAIGHT_PRIORITY}")
    if mode == "voronoi":
        return [*sets, "controller.avoidance.mode=soft", "controller.avoidance.planes=voronoi"]
    return [*sets, f"controller.avoidance.mode={mode}"]


def run_one(
    n: int,
    mode: str,
    seed: int,
    route: str = ROUTE,
    extra: Sequence[str] = (),
    allow_large: bool = False,
    log: Callable[[str], None] | None = None,
) -> tuple[dict[str, Any], Any]:
    """One swap: its metrics (and compute per agent and per update) and its result.

    Parameters
    ----------
    n, mode, seed, route
        The fleet size, ``controller.avoidance.mode`` (or ``"voronoi"``), the seed, the route.
    extra : sequence of str
        More ``--set`` overrides (e.g. ``controller.batch=always``, ``sim.plant_step=0.05``).
    allow_large : bool
        Skip the memory estimate's check (``--allow-large``).
    log : callable, optional
        Told a progress line every 5 % of the updates (simulated time, wall time, peak RSS).
    """
    sc = scenario.load("swap-circle", [*overrides(n, mode, seed, route), *extra], allow_large=allow_large)
    run = build(sc)
    t0 = time.perf_counter()
    progress = None
    if log is not None:
        say = log

        def progress(k: int, total: int) -> None:
            if k == total or k % max(total // 20, 1) == 0:
                say(
                    f"N={n} {mode} {route} seed {seed}: update {k}/{total} (t = {k * sc.controller.update_period:.1f} s), "
                    f"wall {time.perf_counter() - t0:.0f} s, peak RSS {_peak_rss_mib():.0f} MiB"
                )

    r = run.simulator.run(progress=progress)
    wall = time.perf_counter() - t0
    m = avoidance_metrics(r)
    st = r.solve_times
    solves = max(int(r.meta["solves"]), 1)
    _, _, _, closest = pair_contacts(r.states[:, :, list(r.position_indices)], np.asarray(r.meta["radii"]))
    fleet_ms = 1e3 * st.sum(axis=1)[1:]  # update 0 solves nothing (the zero first plan)
    m.update(
        n=n,
        mode=mode,
        route=route,
        seed=seed,
        duration=sc.duration,
        wall_s=wall,
        fallbacks=int(r.fallbacks.sum()),
        compute_per_agent_ms=1e3 * float(st.sum()) / solves,
        fleet_update_ms_median=float(np.median(fleet_ms)) if fleet_ms.size else 0.0,
        fleet_update_ms_max=float(fleet_ms.max()) if fleet_ms.size else 0.0,
        peak_rss_mib=_peak_rss_mib(),
        closest=closest.tolist(),
    )
    ctrl = run.simulator.controllers
    if len(ctrl) == 1 and isinstance(ctrl[0], AvoidingFleet):
        cpu = 1e3 * np.asarray(ctrl[0].update_cpu[1:])
        if cpu.size:
            m.update(fleet_update_cpu_ms_median=float(np.median(cpu)), fleet_update_cpu_ms_max=float(cpu.max()))
    return m, r


def _peak_rss_mib() -> float:
    """This process's peak resident set size, MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def plan_runs(
    sizes: Sequence[int], modes: Sequence[str], routes: Sequence[str], seeds: int
) -> list[tuple[int, str, str, int]]:
    """The study's runs ``(n, route, mode, seed)``.

    The mixed-integer keep-out runs up to ``EXACT_MAX`` vehicles; from ``LARGE`` vehicles on,
    one seed of the convexified keep-out on the built-in's route (``ROUTE``) only.
    """
    plan = []
    for n in sizes:
        for route in routes:
            if n >= LARGE and route != ROUTE:
                continue
            for mode in modes:
                if (mode == "exact" and n > EXACT_MAX) or (n >= LARGE and mode != "soft"):
                    continue
                for seed in range(seeds if n < LARGE else 1):
                    plan.append((n, route, mode, seed))
    return plan


@reproduction
def reproduce(
    out: str | Path,
    seeds: int = 3,
    progress: bool = True,
    sizes: tuple[int, ...] = SIZES,
    modes: tuple[str, ...] | None = None,
    routes: tuple[str, ...] = ROUTES,
) -> Path:
    """Run the study and write ``report.md``, ``summary.json`` and the figures.

    Parameters
    ----------
    out : str or Path
    seeds : int
        Seeds per fleet size below ``LARGE`` (from ``LARGE`` on, seed 0 only).
    progress : bool
    sizes : tuple of int
        Fleet sizes (``flotilla reproduce swap --sizes 10,25``).
    modes : tuple of str, optional
        Default ``MODES``, and ``"voronoi"`` when ``controller.avoidance.planes`` exists.
    routes : tuple of str

    Returns
    -------
    Path
        The report.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    modes = available_modes() if modes is None else modes
    plan = plan_runs(sizes, modes, routes, seeds)
    runs: list[dict[str, Any]] = []
    shown: dict[tuple[str, str], Any] = {}
    walls: dict[int, float] = {}
    for n, route, mode, seed in tqdm(plan, desc="swap", disable=not progress):
        t0 = time.perf_counter()
        m, r = run_one(n, mode, seed, route, extra=LARGE_SETS if n >= LARGE else (), allow_large=n <= ALLOW_LARGE_MAX)
        walls[n] = walls.get(n, 0.0) + time.perf_counter() - t0
        runs.append(m)
        if seed == 0 and n == min(sizes):
            shown[(route, mode)] = r
        del r
    summary = {"runs": [{k: v for k, v in m.items() if k != "closest"} for m in runs], "wall_s": walls}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    _figures(runs, shown, out, modes)
    report = out / "report.md"
    report.write_text(_report(runs, seeds, walls, modes))
    return report


def available_modes() -> tuple[str, ...]:
    """``MODES``, and ``"voronoi"`` if this flotilla has ``controller.avoidance.planes``."""
    return (*MODES, "voronoi") if "planes" in AvoidanceSpec.model_fields else MODES


def _order(mode: str) -> int:
    return ALL_MODES.index(mode) if mode in ALL_MODES else len(ALL_MODES)


def _figures(
    runs: list[dict[str, Any]], shown: dict[tuple[str, str], Any], out: Path, modes: Sequence[str]
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    key = lambda kv: (ROUTES.index(kv[0][0]) if kv[0][0] in ROUTES else 9, _order(kv[0][1]))  # noqa: E731
    if shown:
        items = sorted(shown.items(), key=key)
        cols = len({mode for _, mode in shown})
        rows_ = len({route for route, _ in shown})
        fig, axes = plt.subplots(rows_, cols, figsize=(3.8 * cols, 3.8 * rows_), squeeze=False)
        route_row = {r: i for i, r in enumerate(sorted({r for r, _ in shown}, key=lambda r: ROUTES.index(r) if r in ROUTES else 9))}
        mode_col = {m: i for i, m in enumerate(sorted({m for _, m in shown}, key=_order))}
        for ax in axes.flat:
            ax.set_visible(False)
        for (route, mode), r in items:
            ax = axes[route_row[route], mode_col[mode]]
            ax.set_visible(True)
            P = r.states[:, :, list(r.position_indices)]
            for v in range(P.shape[1]):
                ax.plot(P[:, v, 0], P[:, v, 1], lw=0.8)
                ax.plot(*P[0, v], "o", ms=3, color="k")
            ax.set_aspect("equal")
            ax.set_title(f"N = {P.shape[1]}, {route}, avoidance {mode}", fontsize=9)
            ax.set_xlabel("x, m")
            ax.set_ylabel("y, m")
        fig.tight_layout()
        fig.savefig(out / "swap_paths.png", dpi=110)
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(6.5, 4))
        for (route, mode), r in items:
            P = r.states[:, :, list(r.position_indices)]
            dmin = [float(cKDTree(P[k]).query(P[k], k=2)[0][:, 1].min()) for k in range(P.shape[0])]
            ax.plot(r.times, dmin, label=f"{route}, {mode}", lw=1.0, ls="-" if route == ROUTE else "--")
        ax.axhline(0.5, color="r", ls=":", lw=0.8, label="2 radii")
        ax.set_xlabel("t, s")
        ax.set_ylabel("closest pair distance, m")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / "swap_distance.png", dpi=110)
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for route in ROUTES:
        for mode in modes:
            vals = [c for m in runs if m["mode"] == mode and m["route"] == route for c in m["closest"]]
            if vals:
                ax.hist(vals, bins=40, alpha=0.45, label=f"{route}, {mode}", histtype="stepfilled")
    ax.axvline(0.5, color="r", ls="--", lw=0.8)
    ax.set_xlabel("closest approach of a vehicle to any other (centres), m")
    ax.set_ylabel("vehicles")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "swap_closest.png", dpi=110)
    plt.close(fig)


def _report(runs: list[dict[str, Any]], seeds: int, walls: dict[int, float], modes: Sequence[str]) -> str:
    rows = []
    keys = sorted(
        {(m["n"], m["route"], m["mode"]) for m in runs},
        key=lambda k: (k[0], ROUTES.index(k[1]) if k[1] in ROUTES else 9, _order(k[2])),
    )
    for n, route, mode in keys:
        ms = [m for m in runs if m["n"] == n and m["mode"] == mode and m["route"] == route]
        finish = [m["time_to_finish"] for m in ms if m["time_to_finish"] is not None]
        rows.append(
            [
                n,
                route,
                mode,
                len(ms),
                f"{np.mean([m['success_rate'] for m in ms]) * 100:.1f} %",
                sum(m["vehicle_collisions"] for m in ms),
                f"{min(m['min_vehicle_clearance'] for m in ms):.3f}",
                f"{np.mean(finish):.1f}" if len(finish) == len(ms) else f"{len(ms) - len(finish)} unfinished",
                sum(m["deadlocks"] for m in ms),
                f"{max(m.get('longest_stop', 0.0) for m in ms):.1f}",
                f"{np.mean([m['compute_per_agent_ms'] for m in ms]):.2f}",
                f"{np.mean([m['fleet_update_ms_median'] for m in ms]):.1f}",
                f"{max(m['fleet_update_ms_max'] for m in ms):.0f}",
            ]
        )
    header = [
        "N", "route", "avoidance", "runs", "success", "colliding pairs", "min clearance (m)",
        "time to finish (s)", "deadlocks", "longest stop (s)", "compute per agent (ms)",
        "fleet update, median (ms)", "fleet update, max (ms)",
    ]
    wall_rows = [[n, f"{w:.0f}"] for n, w in sorted(walls.items())]
    exact = f"the mixed-integer keep-out (`exact`) up to N = {EXACT_MAX}"
    vor = (
        "; `voronoi`: the soft rows on buffered Voronoi cells (`controller.avoidance.planes = \"voronoi\"`)"
        if "voronoi" in modes else ""
    )
    return "\n".join(
        [
            "# Antipodal swap on a circle",
            "",
            "`swap-circle`: N 2-D double integrators on a circle sized so neighbours start 1 m apart,",
            "each driving to its antipodal point with DRHC (δ = 0.2 s, T = 2 s, |u| ≤ 1 m/s²);",
            f"radius 0.25 m, keep-out margin {MARGIN} m; start positions jittered by {JITTER} m (seeded).",
            "Routes of the references: `straight` to the goal at 1 m/s (all meet in the centre; with its",
            "best deadlock rule, priority by id, `priority_share = 0.3`) and `rotary` (the built-in's:",
            "half a turn counter-clockwise about the centre on a ring that shrinks by c = 0.25 at mid",
            "route, so the references alone keep neighbours 0.75 m apart; docs/avoidance.md).",
            "Both keep the yield rule (a vehicle stopped short of its goal yields to its right for 2 s).",
            "Avoidance: `off` (none), `soft` (ℓ1-softened separating planes, the convexified keep-out),",
            f"{exact}{vor}. From N = 64 on the fleet runs in one process with its row problems in one",
            "batch. Collisions (pairs closer than 2 radii) are counted on the plant's log step (δ/10).",
            "Success: every vehicle within 0.1 m of its goal at the end; time to finish: when the",
            "last one arrived; deadlocks: vehicles stopped (< 0.05 m/s) farther than 0.1 m from their",
            "goal for more than 5 s; longest stop: the longest such stop of any vehicle.",
            "Compute per agent is the wall time of one local update, measured in one process on a",
            "shared machine (see the note on load); the fleet update is the sum over all vehicles",
            "(what one process needs; distributed, each vehicle computes only its own).",
            f"{seeds} seed(s) per size below {LARGE}; from N = {LARGE} on one seed, convexified keep-out on",
            "the rotary route only.",
            "",
            md_table(header, rows),
            "",
            "Wall time of each size (all its runs, this machine):",
            "",
            md_table(["N", "wall (s)"], wall_rows),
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


__all__ = ["DESCRIPTION", "NAME", "available_modes", "plan_runs", "reproduce", "route_time", "run_one"]
