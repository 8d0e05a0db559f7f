"""Start-to-goal transitions: flotilla's keep-out modes and deadlock rules beside ORCA (``flotilla reproduce transitions``).

Two kinds of transitions, each at N = 10, 100 and 1,000 at the same density: the straight
antipodal swap (``swap-circle`` with ``vehicles.route = "straight"``: neighbours 1 m apart on a
circle of radius 1/(2 sin(π/N)), each going straight to its antipode at 1 m/s) and random
transitions (``vehicles.transitions = "random"``: starts and goals uniform in a disc of radius
√N m, no two starts and no two goals closer than 1 m). Radius 0.25 m, a seeded 0.05 m jitter of
the swap's starts, DRHC with δ = 0.2 s, T = 2 s, |u| ≤ 1 m/s², keep-out margin 0.1 m. For
every geometry flotilla runs each of ``METHODS`` (keep-out modes and deadlock rules, each a
list of ``--set`` overrides; the first is the default, corridors with the priority rule), and ORCA (RVO2 through ``pyrvo``, :mod:`flotilla.reproduce.orca`)
runs the same starts and goals at the same speed cap (1 m/s): once with the settings that
match flotilla's (``ORCA_SAME``: radius 0.3 m = r + margin / 2, the step δ, τ = T) and once with
its best collision-free setting from a small tuning sweep (``ORCA_GRID``, at N = 100 or the
largest size below). All trajectories are scored by the same function
(:func:`flotilla.collisions.trajectory_metrics`) on the same 0.02 s log step: colliding pairs
(at r), minimum clearance, success, unfinished, makespan, makespan over the free-flight time of
the longest path (its length at 1 m/s), longest stop, deadlocks, livelocks, and compute per
agent per update.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from flotilla import scenario
from flotilla.build import Run
from flotilla.collisions import trajectory_metrics
from flotilla.reproduce.common import Job, finish, md_table, reproduction, run_job
from flotilla.reproduce.orca import OrcaSettings, run_orca
from flotilla.scenario import Scenario
from flotilla.sim.result import Result

NAME = "transitions"
DESCRIPTION = "Start-to-goal transitions (straight swap, random in a disc) at N = 10-1,000: flotilla's keep-out modes and deadlock rules beside ORCA"
#: fleet sizes of the full study
SIZES = (10, 100, 1000)
CASES = ("swap", "random")
#: seeds below ``LARGE`` (``--seeds``), and from ``LARGE`` on
SEEDS = 20
LARGE = 1000
LARGE_SEEDS = 3
#: flotilla's keep-out modes and deadlock rules: label -> ``--set`` overrides (a new mode or
#: rule is one line here)
METHODS: dict[str, tuple[str, ...]] = {
    # the default where keep-out is on: linear safe corridors with the priority rule
    "corridor, priority": ("controller.avoidance.mode=corridor", "controller.avoidance.deadlock=priority"),
    "corridor, right-hand": ("controller.avoidance.mode=corridor", "controller.avoidance.deadlock=right_hand"),
    "soft": ("controller.avoidance.mode=soft",),  # ℓ1-soft separating planes, the yield rule
    # priority by id (the straight swap's best rule for soft planes)
    "soft, priority": ("controller.avoidance.mode=soft", "controller.avoidance.priority_share=0.3"),
    "hard": ("controller.avoidance.mode=hard",),  # no slack; an infeasible update falls back
}
#: the speed cap of both, flotilla's ``model.v_max`` and ORCA's ``max_speed``, m/s
SPEED = 1.0
#: the methods run from ``LARGE`` vehicles on
LARGE_METHODS = ("corridor, priority",)
#: the overrides of every run, and from ``LARGE`` on
COMMON_SETS = (
    "vehicles.route=straight", "vehicles.jitter=0.05", "controller.avoidance.priority_share=0.0",
    f"model.v_max={SPEED:g}",  # ORCA's speed cap (its max_speed)
)
LARGE_SETS = ("controller.batch=always", "sim.keep_plans=none")
#: the study runs long enough to measure a makespan: this × the free-flight time + 30 s
#: (the default duration, 1.2 × + 20 s, ends jammed straight swaps too early to time them)
DURATION_FACTOR = 2.5
DURATION_MARGIN = 30.0
#: the log step of every trajectory (flotilla's plant step: δ / 10), s
LOG_STEP = 0.02
#: ORCA with flotilla's numbers: keep-out radius r + margin / 2, step δ, τ = T
ORCA_SAME = OrcaSettings(radius=0.3, max_speed=SPEED, time_step=0.2, time_horizon=2.0, neighbor_dist=10.0, max_neighbors=10)
#: ORCA's tuning sweep (every combination, on ``ORCA_SAME``'s other values; a first sweep at
#: N = 100 found τ = 2 s slower and the step δ = 0.2 s colliding on the swap, docs/avoidance.md)
ORCA_GRID: dict[str, tuple[float, ...]] = {
    "radius": (0.3, 0.35),
    "time_horizon": (0.5, 1.0),
    "time_step": (0.05, 0.1),
    "perturbation": (0.0, 0.05),
}
#: the sweep's fleet size (the largest study size up to this) and seeds (at most)
TUNE_SIZE = 100
TUNE_SEEDS = 3


def geometry_sets(case: str, n: int, seed: int) -> list[str]:
    """The ``swap-circle`` overrides of one geometry (without the duration)."""
    sets = [*COMMON_SETS, f"vehicles.count={n}", f"seed={seed}"]
    if case == "random":
        sets += ["vehicles.transitions=random", "vehicles.shape=disc"]
    elif case != "swap":
        raise ValueError(f"unknown case {case!r} (choose from {', '.join(CASES)})")
    return sets


def endpoints(sc: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Starts and goals of a scenario's vehicles, shape (V, 2) each."""
    starts = np.array([v.position for v in sc.vehicles], float)
    goals = np.array([v.goal for v in sc.vehicles], float)
    return starts, goals


def free_flight(sc: Scenario) -> float:
    """The longest start-to-goal distance at the reference speed, s."""
    starts, goals = endpoints(sc)
    speed = sc.fleet.speed if sc.fleet is not None else 1.0
    return float(np.linalg.norm(goals - starts, axis=1).max()) / speed


def geometry(case: str, n: int, seed: int) -> tuple[Scenario, float, list[str]]:
    """A geometry's scenario (with the study's duration), its free-flight time and overrides."""
    sets = geometry_sets(case, n, seed)
    sc = scenario.load("swap-circle", [*sets, "duration=1.0"], allow_large=n >= LARGE)
    t_free = free_flight(sc)
    duration = round(DURATION_FACTOR * t_free + DURATION_MARGIN, 1)
    return sc, t_free, [*sets, f"duration={duration}"]


def _row(m: dict[str, Any], t_free: float) -> dict[str, Any]:
    """The study's columns of a trajectory's metrics."""
    finish_t = m["time_to_finish"]
    return {
        "colliding_pairs": m["vehicle_collisions"],
        "min_clearance": m["min_vehicle_clearance"],
        "success_rate": m["success_rate"],
        "unfinished": m["unfinished"],
        "makespan": finish_t,
        "makespan_ratio": None if finish_t is None else finish_t / t_free,
        "longest_stop": m["longest_stop"],
        "deadlocks": m["deadlocks"],
        "livelocks": m["livelocks"],
        "free_flight": t_free,
    }


def run_flotilla(case: str, n: int, seed: int, method: str, sets: Sequence[str], t_free: float) -> dict[str, Any]:
    """One flotilla run of a geometry: the study's columns."""
    extra = METHODS[method] + (LARGE_SETS if n >= LARGE else ())
    job = Job(f"{case}-{n}-{seed}-{method}", "swap-circle", (*sets, *extra), allow_large=n >= LARGE)

    def measure(job: Job, run: Run, r: Result) -> dict[str, Any]:
        st = r.solve_times
        solves = max(int(r.meta["solves"]), 1)
        vel = r.states[:, :, list(r.velocity_indices)]
        return {
            "compute_per_agent_ms": 1e3 * float(st.sum()) / solves,
            "max_speed": float(np.sqrt((vel * vel).sum(axis=-1)).max()),
        }

    t0 = time.perf_counter()
    out = run_job(job, None, measure)
    row = _row(out.metrics, t_free)
    row.update(
        case=case, n=n, seed=seed, method=f"flotilla {method}", wall_s=time.perf_counter() - t0,
        compute_per_agent_ms=out.metrics["compute_per_agent_ms"], fallbacks=out.metrics["fallbacks"],
        max_speed=out.metrics["max_speed"],
    )
    return row


def run_peer(
    sc: Scenario, duration: float, t_free: float, settings: OrcaSettings, seed: int
) -> tuple[dict[str, Any], dict[str, Any]]:
    """ORCA on a scenario's geometry: the study's columns, and the metrics at ORCA's own radius."""
    starts, goals = endpoints(sc)
    t0 = time.perf_counter()
    run = run_orca(starts, goals, settings, duration, LOG_STEP, seed)
    radii = np.asarray(sc.radii, float)
    m = trajectory_metrics(run.times, run.positions, run.velocities, radii, goals)
    row = _row(m, t_free)
    # how far inside its own keep-out (2 × its radius) ORCA let two agents come, m (≤ 0: never)
    closest = m["min_vehicle_clearance"] + 2 * float(radii.max())
    row.update(
        seed=sc.seed, wall_s=time.perf_counter() - t0, compute_per_agent_ms=1e3 * float(run.step_times.mean()) / len(radii),
        orca_keepout_depth=2 * settings.radius - closest,
        max_speed=float(np.sqrt((run.velocities**2).sum(axis=-1)).max()),
    )
    return row, {"times": run.times, "positions": run.positions}


def grid(spec: dict[str, tuple[float, ...]]) -> list[OrcaSettings]:
    """Every combination of a sweep on ``ORCA_SAME``."""
    keys = list(spec)
    return [
        OrcaSettings(**{**ORCA_SAME.as_dict(), **dict(zip(keys, values))})
        for values in itertools.product(*(spec[k] for k in keys))
    ]


def tune_orca(
    case: str, n: int, seeds: int, spec: dict[str, tuple[float, ...]], progress: bool = False
) -> tuple[OrcaSettings, list[dict[str, Any]]]:
    """ORCA's best collision-free setting on ``seeds`` geometries of a case.

    The best is the setting with no colliding pair (at the vehicles' radius) and every
    vehicle at its goal in every run that has the smallest mean makespan; if none is, the
    one with the fewest colliding pairs. Returns it and one row per setting.
    """
    geos = [geometry(case, n, s) for s in range(seeds)]
    rows = []
    for st in tqdm(grid(spec), desc=f"ORCA sweep {case} N={n}", disable=not progress):
        runs = []
        for s, (sc, t_free, sets) in enumerate(geos):
            duration = float(sets[-1].split("=")[1])
            runs.append(run_peer(sc, duration, t_free, st, s)[0])
        done = [r["makespan"] for r in runs if r["makespan"] is not None]
        rows.append(
            {
                **st.as_dict(),
                "colliding_pairs": sum(r["colliding_pairs"] for r in runs),
                "min_clearance": min(r["min_clearance"] for r in runs),
                "success_rate": float(np.mean([r["success_rate"] for r in runs])),
                "makespan": float(np.mean(done)) if len(done) == len(runs) else None,
                "orca_keepout_depth": max(r["orca_keepout_depth"] for r in runs),
            }
        )
    clean = [r for r in rows if r["colliding_pairs"] == 0 and r["makespan"] is not None]
    best = min(clean, key=lambda r: r["makespan"]) if clean else min(rows, key=lambda r: r["colliding_pairs"])
    keys = set(ORCA_SAME.as_dict())
    return OrcaSettings(**{k: v for k, v in best.items() if k in keys}), rows


def plan(sizes: Sequence[int], seeds: int, methods: Sequence[str]) -> list[tuple[str, int, int]]:
    """The study's geometries ``(case, n, seed)``: ``seeds`` below ``LARGE``, ``LARGE_SEEDS`` from it on."""
    return [
        (case, n, seed)
        for n in sizes
        for case in CASES
        for seed in range(seeds if n < LARGE else min(seeds, LARGE_SEEDS))
    ]


@reproduction
def reproduce(
    out: Path,
    seeds: int = SEEDS,
    progress: bool = True,
    sizes: tuple[int, ...] = SIZES,
    methods: tuple[str, ...] | None = None,
    orca_grid: dict[str, tuple[float, ...]] | None = None,
) -> Path:
    """Run the study; write ``report.md``, ``summary.json`` and figures.

    Parameters
    ----------
    out : Path
    seeds : int
        Geometries per case below ``LARGE`` vehicles (from ``LARGE`` on at most ``LARGE_SEEDS``).
    progress : bool
    sizes : tuple of int
        Fleet sizes (``--sizes 10,100``).
    methods : tuple of str, optional
        Keys of ``METHODS`` (default all; from ``LARGE`` on only ``LARGE_METHODS``).
    orca_grid : dict, optional
        ORCA's sweep (default ``ORCA_GRID``), run on ``min(seeds, TUNE_SEEDS)`` geometries at
        the largest study size up to ``TUNE_SIZE`` (at ``TUNE_SIZE`` when all are larger).

    Returns
    -------
    Path
        The report.
    """
    methods = tuple(METHODS) if methods is None else methods
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"unknown method {m!r} (choose from {', '.join(METHODS)})")
    spec = ORCA_GRID if orca_grid is None else orca_grid
    tune_n = max([n for n in sizes if n <= TUNE_SIZE] or [TUNE_SIZE])
    walls: dict[str, float] = {}
    t0 = time.perf_counter()
    best: dict[str, OrcaSettings] = {}
    sweeps: dict[str, list[dict[str, Any]]] = {}
    for case in CASES:
        best[case], sweeps[case] = tune_orca(case, tune_n, min(seeds, TUNE_SEEDS), spec, progress)
    walls["ORCA sweep"] = time.perf_counter() - t0
    runs: list[dict[str, Any]] = []
    shown: dict[tuple[str, str], Any] = {}
    geos = plan(sizes, seeds, methods)
    for case, n, seed in tqdm(geos, desc=NAME, unit="geometry", disable=not progress):
        t1 = time.perf_counter()
        sc, t_free, sets = geometry(case, n, seed)
        duration = float(sets[-1].split("=")[1])
        for label, st in (("ORCA, flotilla's numbers", ORCA_SAME), ("ORCA, best", best[case])):
            row, traj = run_peer(sc, duration, t_free, st, seed)
            row.update(case=case, n=n, method=label)
            runs.append(row)
            if n == min(sizes) and seed == 0 and label == "ORCA, best":
                shown[(case, label)] = traj
        for method in methods:
            if n >= LARGE and method not in LARGE_METHODS:
                continue
            runs.append(run_flotilla(case, n, seed, method, sets, t_free))
        walls[str(n)] = walls.get(str(n), 0.0) + time.perf_counter() - t1
    summary = {
        "runs": runs,
        "orca_best": {c: s.as_dict() for c, s in best.items()},
        "orca_same": ORCA_SAME.as_dict(),
        "orca_sweep": sweeps,
        "orca_sweep_size": tune_n,
        "wall_s": walls,
        "methods": {m: list(METHODS[m]) for m in methods},
    }
    _figures(runs, shown, sizes, seeds, out)
    return finish(out, summary, _report(summary, seeds, sizes))


def table(runs: list[dict[str, Any]]) -> tuple[list[str], list[list[Any]]]:
    """The study's table: one row per case, size and method (over its seeds)."""
    order = {m: k for k, m in enumerate(["ORCA, flotilla's numbers", "ORCA, best", *(f"flotilla {m}" for m in METHODS)])}
    keys = sorted({(r["case"], r["n"], r["method"]) for r in runs}, key=lambda k: (CASES.index(k[0]), k[1], order.get(k[2], 99)))
    rows = []
    for case, n, method in keys:
        rs = [r for r in runs if (r["case"], r["n"], r["method"]) == (case, n, method)]
        done = [r for r in rs if r["makespan"] is not None]
        clear = [r["min_clearance"] for r in rs if r["min_clearance"] is not None]
        rows.append(
            [
                case, n, method, len(rs),
                sum(r["colliding_pairs"] for r in rs),
                f"{min(clear):.3f}" if clear else "",
                f"{100 * np.mean([r['success_rate'] for r in rs]):.1f} %",
                sum(r["unfinished"] for r in rs),
                f"{np.mean([r['makespan'] for r in done]):.1f}" if len(done) == len(rs) else f"{len(rs) - len(done)} runs unfinished",
                f"{np.mean([r['makespan_ratio'] for r in done]):.2f}" if len(done) == len(rs) else "",
                f"{max(r['longest_stop'] for r in rs):.1f}",
                sum(r["deadlocks"] for r in rs),
                sum(r["livelocks"] for r in rs),
                f"{np.mean([r['compute_per_agent_ms'] for r in rs]):.3f}",
                f"{max(r.get('max_speed', math.nan) for r in rs):.3f}",
            ]
        )
    header = [
        "case", "N", "method", "runs", "colliding pairs", "min clearance (m)", "success", "unfinished",
        "makespan (s)", "makespan / free flight", "longest stop (s)", "deadlocks", "livelocks",
        "compute per agent per update (ms)", "max speed (m/s)",
    ]
    return header, rows


def _sweep_table(rows: list[dict[str, Any]], chosen: dict[str, Any]) -> str:
    keys = ("radius", "time_horizon", "time_step", "perturbation")
    out = []
    for r in sorted(rows, key=lambda r: (r["colliding_pairs"], r["makespan"] if r["makespan"] is not None else math.inf)):
        mark = " **(best)**" if all(r[k] == chosen[k] for k in keys) else ""
        out.append(
            [
                f"{r['radius']:g}{mark}", f"{r['time_horizon']:g}", f"{r['time_step']:g}", f"{r['perturbation']:g}",
                r["colliding_pairs"], f"{r['min_clearance']:.3f}", f"{1e3 * r['orca_keepout_depth']:.1f}",
                f"{100 * r['success_rate']:.1f} %", "" if r["makespan"] is None else f"{r['makespan']:.1f}",
            ]
        )
    header = ["radius (m)", "τ (s)", "step (s)", "perturbation (m/s)", "colliding pairs (at r)", "min clearance (m)",
              "deepest inside 2 × ORCA radius (mm)", "success", "makespan (s)"]
    return md_table(header, out)


def _report(summary: dict[str, Any], seeds: int, sizes: Sequence[int]) -> str:
    header, rows = table(summary["runs"])
    same = summary["orca_same"]
    lines = [
        "# Start-to-goal transitions: flotilla beside ORCA",
        "",
        (__doc__ or "").split("\n\n", 1)[1].strip(),
        "",
        f"Sizes {', '.join(map(str, sizes))}; {seeds} seed(s) per case below N = {LARGE}, at most {LARGE_SEEDS} from it on;",
        f"each run lasts {DURATION_FACTOR:g} × the free-flight time of its longest path + {DURATION_MARGIN:g} s.",
        "flotilla's methods (`--set` overrides on `swap-circle`'s keep-out): "
        + "; ".join(f"`{m}`: {', '.join(f'`{s}`' for s in v) or 'the built-in'}" for m, v in summary["methods"].items())
        + f" (from N = {LARGE} on: {', '.join(LARGE_METHODS)}, batched).",
        "",
        md_table(header, rows),
        "",
        "Colliding pairs: distinct pairs closer than 2 r = 0.5 m at any 0.02 s log time; success: the",
        "share of vehicles within 0.1 m of their goals at the end (unfinished: how many are not);",
        "makespan: when the last arrived (mean over the runs; only when all finished); free flight:",
        "the longest start-to-goal distance at 1 m/s; deadlocks: vehicles stopped (< 0.05 m/s) short",
        "of their goal for more than 5 s; livelocks: vehicles that in some 5 s window away from their",
        "goal got no 0.1 m closer to it, at any speed. Compute per agent per update: flotilla's local",
        "update (mean wall time per vehicle and update); ORCA's `doStep` for all agents divided by N",
        "(mean). Wall times on a shared 2-core machine.",
        "",
        "## How ORCA was tuned",
        "",
        "ORCA (RVO2 via `pyrvo`) moves each agent at a velocity it picks every `time_step` from the",
        "half-planes of its neighbours' velocity obstacles over the horizon τ, capped at `max_speed`",
        "= 1 m/s (flotilla's reference speed); its preferred velocity points at the goal at the cap",
        "(landing on it in the last step), plus a seeded random vector of norm ≤ `perturbation`.",
        f"ORCA with flotilla's numbers: radius {same['radius']:g} m (r + margin / 2: ORCA keeps 2 × radius",
        f"= 0.6 m, flotilla's keep-out distance), step {same['time_step']:g} s (δ), τ = {same['time_horizon']:g} s (T),",
        f"neighbour distance {same['neighbor_dist']:g} m, {same['max_neighbors']} neighbours, no perturbation.",
        f"The sweep (N = {summary['orca_sweep_size']}, {min(seeds, TUNE_SEEDS)} seeds per case) varies radius,",
        "τ, step and perturbation; the best setting has no colliding pair at r and every vehicle",
        "at its goal in every run, with the smallest mean makespan.",
        "",
    ]
    for case in CASES:
        chosen = summary["orca_best"][case]
        lines += [
            f"### {case}: best {', '.join(f'{k} = {v:g}' for k, v in chosen.items() if k != 'max_neighbors')}",
            "",
            _sweep_table(summary["orca_sweep"][case], chosen),
            "",
        ]
    lines += [
        "Wall time (s) of each part:",
        "",
        md_table(["part", "wall (s)"], [[k, f"{v:.0f}"] for k, v in summary["wall_s"].items()]),
        "",
        "![paths](transitions_paths.png)",
        "",
        "![makespan](transitions_makespan.png)",
        "",
        "Generated by `flotilla reproduce transitions`.",
        "",
    ]
    return "\n".join(lines)


def _figures(runs: list[dict[str, Any]], shown: dict[tuple[str, str], Any], sizes: Sequence[int], seeds: int, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n0 = min(sizes)
    fig, axes = plt.subplots(1, len(CASES), figsize=(4.2 * len(CASES), 4.2), squeeze=False)
    for ax, case in zip(axes[0], CASES):
        sc, _, _ = geometry(case, n0, 0)
        starts, goals = endpoints(sc)
        traj = shown.get((case, "ORCA, best"))
        if traj is not None:
            P = traj["positions"]
            for v in range(P.shape[1]):
                ax.plot(P[:, v, 0], P[:, v, 1], lw=0.8)
        ax.plot(starts[:, 0], starts[:, 1], "o", ms=3, color="k", label="start")
        ax.plot(goals[:, 0], goals[:, 1], "x", ms=4, color="r", label="goal")
        ax.set_aspect("equal")
        ax.set_title(f"{case}, N = {n0}, seed 0: ORCA (best) paths", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "transitions_paths.png", dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(1, len(CASES), figsize=(5.0 * len(CASES), 3.8), squeeze=False)
    for ax, case in zip(axes[0], CASES):
        for method in sorted({r["method"] for r in runs}):
            xs, ys = [], []
            for n in sorted(sizes):
                rs = [r for r in runs if r["case"] == case and r["n"] == n and r["method"] == method]
                if rs and all(r["makespan_ratio"] is not None for r in rs):
                    xs.append(n)
                    ys.append(float(np.mean([r["makespan_ratio"] for r in rs])))
            if xs:
                ax.plot(xs, ys, "o-", label=method)
        ax.set_xscale("log")
        ax.set_xlabel("N")
        ax.set_ylabel("makespan / free flight (all finished)")
        ax.set_title(case, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "transitions_makespan.png", dpi=110)
    plt.close(fig)


__all__ = ["CASES", "DESCRIPTION", "METHODS", "NAME", "ORCA_SAME", "reproduce", "run_flotilla", "run_peer", "tune_orca"]
