"""El Kamel, Beji & Abichou (CLAWAR 2009): consensus with target capturing and obstacle avoidance.

Runs the two built-in scenarios of the paper's Fig. 1 (four agents with and without one
obstacle), a few variants the paper does not have (a moving target, two obstacles, a speed
bound, a start layout that defeats the regulation term), and sweeps of random start layouts
that measure how often an agent touches an obstacle. Writes ``report.md``, ``summary.json``
(each run's metrics under its scenario name, and the sweeps) and the figures.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flotilla import scenario
from flotilla.control.consensus.controller import (
    ConsensusLaw,
    capture_time,
    lyapunov,
    lyapunov_increase_count,
    segment_clearance,
    side_switches,
)
from flotilla.families.consensus import make_law, obstacle_distances
from flotilla.formation.digraph import decay_rate, lyapunov_weights
from flotilla.models.base import Array
from flotilla.reproduce.common import Job, finish, md_table, reproduction, run_jobs
from flotilla.sim.result import Result
from flotilla.viz.figures import save_figure

NAME = "elkamel2009"
DESCRIPTION = (
    "El Kamel, Beji & Abichou 2009: consensus, target capturing, obstacle avoidance (Fig. 1)"
)

#: Seed of the random start layouts.
SWEEP_SEED = 2009

#: A start layout (ours) in which agent 4 starts north of D, follows its neighbours 2 and 3
#: (south of D) across D far behind the obstacle, and then meets the circle from the south
#: with a side sign still set for the north: the regulation term sweeps it into the circle.
COUNTEREXAMPLE = ((-14.5, -2.3), (-14.2, -3.5), (-14.2, -3.2), (-13.6, 3.6))

#: label -> (built-in scenario, overrides). The first two are the paper's Fig. 1.
RUNS: dict[str, tuple[str, list[str]]] = {
    "elkamel2009-free": ("elkamel2009-free", []),
    "elkamel2009-obstacle": ("elkamel2009-obstacle", []),
    "elkamel2009-obstacle-moving-target": (
        "elkamel2009-obstacle",
        ["target.velocity=[0.3, 0.1]"],
    ),
    "elkamel2009-two-obstacles": (
        "elkamel2009-obstacle",
        [
            "obstacles=[{shape = 'circle', center = [-6.0, 0.0], radius = 1.5},"
            " {shape = 'circle', center = [-9.5, -3.5], radius = 1.0}]"
        ],
    ),
    "elkamel2009-obstacle-saturated": (
        "elkamel2009-obstacle",
        ["controller.consensus.speed_max=3.0"],
    ),
    "elkamel2009-counterexample": (
        "elkamel2009-obstacle",
        [f"vehicles.{i}.position=[{x}, {y}]" for i, (x, y) in enumerate(COUNTEREXAMPLE)]
        # 1 ms: near the circle |h| e is huge and a 10 ms hold adds a jump of its own
        + ["controller.update_period=0.001", "sim.plant_step=0.001"],
    ),
}


# -- the Monte Carlo over random start layouts (the law rolled out in arrays, no simulator) ------------
@dataclass(frozen=True)
class SweepResult:
    """Outcome of :func:`sweep` over random start layouts.

    Attributes
    ----------
    starts : ndarray, shape (B, n, 2)
    min_clearance : ndarray, shape (B,)
        Smallest clearance of any agent to any obstacle along the held-input path, m.
    touched : ndarray of bool, shape (B,)
        ``min_clearance ≤ 0``.
    touched_fine : ndarray of bool, shape (B,)
        For touched layouts, whether it still touches with a 10× smaller step (else False).
    side_switches : ndarray of int, shape (B,)
    lyapunov_increases : ndarray of int, shape (B,)
    capture_time : ndarray, shape (B,)
        s, NaN if not captured within the duration.
    final_error : ndarray, shape (B,)
        Largest ‖e_i‖ at the end, m.
    bound_violations : ndarray of int, shape (B,)
        Samples where ``V(t) > V(0) e^{−μ t}`` (beyond the sample-and-hold allowance).
    """

    starts: Array
    min_clearance: Array
    touched: np.ndarray
    touched_fine: np.ndarray
    side_switches: np.ndarray
    lyapunov_increases: np.ndarray
    capture_time: Array
    final_error: Array
    bound_violations: np.ndarray


def random_starts(
    law: ConsensusLaw, rng: np.random.Generator, n_layouts: int, region: str = "behind"
) -> Array:
    """Random start layouts outside every obstacle, shape (n_layouts, n, 2).

    ``region="behind"``: agents uniform in the 6 m × 8 m box just beyond the first
    obstacle as seen from the target (its near side 1 m past the obstacle's far edge,
    centred on ``D``): the obstacle is between every agent and the target, as in Fig. 1.
    ``region="ring"``: uniform in the annulus 4–14 m around the target.
    """
    n = law.graph.n
    c0 = law.target.at(0.0)
    out = np.empty((n_layouts, n, 2))
    filled = 0
    while filled < n_layouts:
        m = 4 * (n_layouts - filled) * n
        if region == "behind":
            if law.centers.shape[0] == 0:
                raise ValueError("region 'behind' needs an obstacle")
            o, r = law.centers[0], float(law.radii[0])
            u = (o - c0) / np.linalg.norm(o - c0)
            perp = np.array([-u[1], u[0]])
            along = np.linalg.norm(o - c0) + r + 1.0 + 6.0 * rng.random(m)
            lat = -4.0 + 8.0 * rng.random(m)
            pts = c0 + along[:, None] * u + lat[:, None] * perp
        elif region == "ring":
            rad = np.sqrt(16.0 + (196.0 - 16.0) * rng.random(m))
            ang = 2 * np.pi * rng.random(m)
            pts = c0 + rad[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        else:
            raise ValueError(f"unknown region {region!r}")
        ok = np.ones(m, dtype=bool)
        for c, r in zip(law.centers, law.radii):
            ok &= np.linalg.norm(pts - c, axis=1) > r + 0.1
        pts = pts[ok]
        take = min(len(pts) // n, n_layouts - filled)
        out[filled : filled + take] = pts[: take * n].reshape(take, n, 2)
        filled += take
    return out


def sweep(
    law: ConsensusLaw,
    starts: Array,
    duration: float,
    dt: float,
    capture_radius: float = 0.05,
    chunk: int = 100,
) -> SweepResult:
    """Run the closed loop from many start layouts at once and measure each run.

    Parameters
    ----------
    law : ConsensusLaw
    starts : ndarray, shape (B, n, 2)
    duration, dt : float
        s; ``dt`` is the update period (input held, exact integration).
    capture_radius : float
        m.
    chunk : int
        Layouts simulated together.
    """
    p = lyapunov_weights(law.M)
    mu = decay_rate(law.M, p)
    B = starts.shape[0]
    res: dict[str, list[np.ndarray]] = {k: [] for k in ("clear", "sw", "ly", "cap", "fin", "bound")}
    for s0 in range(0, B, chunk):
        q0 = starts[s0 : s0 + chunk]
        traj = law.rollout(q0, duration, dt)  # (K+1, b, n, 2)
        times: Array = dt * np.arange(traj.shape[0], dtype=np.float64)
        e = traj - law.target.at(times)[:, None, None, :] - law.offsets
        if law.centers.shape[0]:
            res["clear"].append(segment_clearance(traj, law.centers, law.radii).min(axis=(0, 2, 3)))
            res["sw"].append(
                side_switches(traj, law.target.at(times), law.centers, law.radii).sum(axis=-1)
            )
        else:
            res["clear"].append(np.full(q0.shape[0], np.inf))
            res["sw"].append(np.zeros(q0.shape[0], dtype=int))
        res["ly"].append(lyapunov_increase_count(e, p))
        res["cap"].append(capture_time(times, e, capture_radius))
        res["fin"].append(np.sqrt((e[-1] ** 2).sum(axis=-1)).max(axis=-1))
        V = lyapunov(e, p)
        # allowance for the hold: the accumulated ½Σp‖Δe‖² terms
        hold = np.concatenate(
            [
                np.zeros((1, V.shape[1])),
                np.cumsum(
                    0.5 * np.einsum("kbid,kbid,i->kb", np.diff(e, axis=0), np.diff(e, axis=0), p),
                    axis=0,
                ),
            ]
        )
        res["bound"].append(
            (V > V[0] * np.exp(-mu * times)[:, None] + hold + 1e-9 * V[0]).sum(axis=0)
        )
    clear = np.concatenate(res["clear"])
    touched = clear <= 0.0
    fine = np.zeros(B, dtype=bool)
    idx = np.flatnonzero(touched)
    if idx.size:
        traj = law.rollout(starts[idx], duration, dt / 10)
        fine[idx] = segment_clearance(traj, law.centers, law.radii).min(axis=(0, 2, 3)) <= 0.0
    return SweepResult(
        starts=starts,
        min_clearance=clear,
        touched=touched,
        touched_fine=fine,
        side_switches=np.concatenate(res["sw"]),
        lyapunov_increases=np.concatenate(res["ly"]),
        capture_time=np.concatenate(res["cap"]),
        final_error=np.concatenate(res["fin"]),
        bound_violations=np.concatenate(res["bound"]),
    )


def sweep_summary(res: SweepResult) -> dict[str, Any]:
    """JSON-ready summary of a random-layout sweep."""
    cap = res.capture_time
    return {
        "layouts": int(res.touched.size),
        "touched": int(res.touched.sum()),
        "touched_with_10x_smaller_step": int(res.touched_fine.sum()),
        "touch_rate": float(res.touched.mean()),
        "layouts_with_side_switch": int(np.sum(res.side_switches > 0)),
        "lyapunov_increases": int(res.lyapunov_increases.sum()),
        "decay_bound_violations": int(res.bound_violations.sum()),
        "captured": int(np.sum(np.isfinite(cap))),
        "time_to_capture_median": float(np.nanmedian(cap)) if np.isfinite(cap).any() else None,
        "time_to_capture_max": float(np.nanmax(cap)) if np.isfinite(cap).any() else None,
        "min_clearance_min": float(res.min_clearance.min()),
        "min_clearance_median": float(np.median(res.min_clearance)),
        "final_error_max": float(res.final_error.max()),
        "touched_layouts": res.starts[res.touched].round(4).tolist(),
    }


def random_layout_sweeps(layouts: int = 300, seed: int = SWEEP_SEED) -> dict[str, SweepResult]:
    """The sweeps of the report: two start regions × the two side-sign rules.

    Parameters
    ----------
    layouts : int
        Random start layouts per region.
    seed : int

    Returns
    -------
    dict
        ``"<region>/<side_line>"`` -> :class:`SweepResult`, with
        ``region`` ``"behind"`` (the obstacle between the agents and the target, as in Fig. 1)
        or ``"ring"`` (anywhere 4-14 m from the target) and ``side_line`` ``"target"`` (the
        paper) or ``"goal"`` (ours).
    """
    out: dict[str, SweepResult] = {}
    for side_line in ("target", "goal"):
        sc = scenario.load("elkamel2009-obstacle", [f"controller.consensus.side_line={side_line}"])
        law = make_law(sc)
        for region in ("behind", "ring"):
            starts = random_starts(law, np.random.default_rng(seed), layouts, region)
            out[f"{region}/{side_line}"] = sweep(
                law,
                starts,
                sc.duration,
                sc.controller.update_period,
                sc.controller.consensus.capture_radius if sc.controller.consensus else 0.05,
            )
    return out


@reproduction
def reproduce(out: str | Path, progress: bool = True, seeds: int = 300) -> Path:
    """Run every experiment and write the report.

    Parameters
    ----------
    out : str or Path
        Output folder.
    progress : bool
        Show a progress bar.
    seeds : int
        Random start layouts per sweep (``flotilla reproduce elkamel2009 --seeds N``).

    Returns
    -------
    Path
        The report.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [Job(label, name, tuple(overrides), folder=label) for label, (name, overrides) in RUNS.items()]
    done = run_jobs(NAME, jobs, out, progress)
    results: dict[str, Result] = {k: o.result for k, o in done.items()}
    summary: dict[str, Any] = {k: o.metrics for k, o in done.items()}
    sweeps = random_layout_sweeps(seeds)
    summary["random_layouts"] = {k: sweep_summary(v) for k, v in sweeps.items()}
    figs = _figures(results, sweeps, out)
    return finish(out, summary, _report(summary, figs, seeds))


# -- figures -----------------------------------------------------------------------------------------
_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _draw_world(ax: Any, r: Result, line: bool = True) -> None:
    import matplotlib.pyplot as plt

    m = r.meta["consensus"]
    c0 = np.asarray(m["target"]["position"], float)
    v = np.asarray(m["target"]["velocity"], float)
    t1 = float(r.times[-1])
    for o in m["obstacles"]:
        ax.add_patch(plt.Circle(o["center"], o["radius"], color="0.6", alpha=0.6, zorder=1))
        if line:
            oc = np.asarray(o["center"], float)
            u = (oc - c0) / np.linalg.norm(oc - c0)
            pts = np.array([c0 - 2.0 * u, c0 + (np.linalg.norm(oc - c0) + 9.0) * u])
            ax.plot(pts[:, 0], pts[:, 1], ":", color="0.4", lw=1, zorder=1)
    ax.plot(*c0, "k*", ms=12, zorder=5, label="target")
    if np.any(v != 0):
        ax.plot(*(c0 + v * t1), "k*", ms=8, alpha=0.5, zorder=5)
        ax.plot([c0[0], c0[0] + v[0] * t1], [c0[1], c0[1] + v[1] * t1], "k-", lw=0.8, alpha=0.5)
    k = np.asarray(m["configuration"], float)
    ct = c0 + v * t1
    ax.plot(ct[0] + k[:, 0], ct[1] + k[:, 1], "kx", ms=7, zorder=5, label="desired places")


def _paths(ax: Any, r: Result, style: str, label: str, lw: float = 1.6) -> None:
    pos = r.states[:, :, list(r.position_indices)]
    for i, vid in enumerate(r.vehicles):
        col = _COLORS[i % len(_COLORS)]
        ax.plot(pos[:, i, 0], pos[:, i, 1], style, color=col, lw=lw, label=f"agent {vid} {label}")
        ax.plot(*pos[0, i], "o", color=col, ms=5)


def _figures(
    results: dict[str, Result], sweeps: dict[str, SweepResult], out: Path
) -> dict[str, str]:
    import matplotlib.pyplot as plt

    names: dict[str, str] = {}
    free, obs = results["elkamel2009-free"], results["elkamel2009-obstacle"]
    # Fig. 1: both runs in one picture
    fig, ax = plt.subplots(figsize=(9, 5))
    _draw_world(ax, obs)
    _paths(ax, free, "--", "(no obstacle)", lw=1.1)
    _paths(ax, obs, "-", "(obstacle)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Fig. 1: navigation of 4 agents with (solid) and without (dashed) obstacle")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    names["fig1"] = save_figure(fig, out / "fig1_trajectories.png").name
    # V(t) with the guaranteed bound
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for label, style in (("elkamel2009-free", "--"), ("elkamel2009-obstacle", "-")):
        r = results[label]
        p = np.asarray(r.meta["consensus"]["weights"], float)
        e = r.errors[:, :, list(r.position_indices)]
        V = 0.5 * np.einsum("tid,tid,i->t", e, e, p)
        ax.semilogy(r.times, V, style, label=f"V(t), {label}")
    mu = float(obs.meta["consensus"]["decay_rate"])
    V0 = float(0.5 * np.sum(obs.errors[0] ** 2))
    ax.semilogy(
        obs.times, V0 * np.exp(-mu * obs.times), "k:", label=f"V(0) e^(-μt), μ = {mu:.3f} 1/s"
    )
    ax.set_ylim(bottom=1e-8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("V (m²)")
    ax.set_title("Lyapunov function V = ½ Σ ‖q_i − c − k_i‖²")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=8)
    names["lyapunov"] = save_figure(fig, out / "fig2_lyapunov.png").name
    # distance to each obstacle
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for label, style in (("elkamel2009-obstacle", "-"), ("elkamel2009-two-obstacles", ":")):
        r = results[label]
        d = obstacle_distances(r)
        for i, vid in enumerate(r.vehicles):
            for o in range(d.shape[2]):
                ax.plot(
                    r.times,
                    d[:, i, o],
                    style,
                    color=_COLORS[i],
                    lw=1.4 if o == 0 else 1.0,
                    label=f"agent {vid}, obstacle {o}"
                    + (" (two-obstacle run)" if style == ":" else ""),
                )
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("distance to the circle (m)")
    ax.set_title("Distance of each agent to each obstacle")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=6, ncol=2)
    names["distance"] = save_figure(fig, out / "fig3_obstacle_distance.png").name
    # variants
    variants = [
        "elkamel2009-obstacle-moving-target",
        "elkamel2009-two-obstacles",
        "elkamel2009-obstacle-saturated",
        "elkamel2009-counterexample",
    ]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    for ax, label in zip(axes.ravel(), variants):
        r = results[label]
        _draw_world(ax, r)
        _paths(ax, r, "-", "")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(label.replace("elkamel2009-", ""), fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=6, loc="lower right")
    names["variants"] = save_figure(fig, out / "fig4_variants.png").name
    # sweep: clearance histogram
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    for ax, region in zip(axes, ("behind", "ring")):
        for side_line, col in (("target", "tab:blue"), ("goal", "tab:orange")):
            s = sweeps[f"{region}/{side_line}"]
            ax.hist(
                np.clip(s.min_clearance, -2.0, None),
                bins=40,
                alpha=0.55,
                color=col,
                label=f"side line: {side_line} ({int(s.touched.sum())}/{s.touched.size} touch)",
            )
        ax.axvline(0.0, color="k", lw=0.8)
        ax.set_title(f"start region: {region}")
        ax.set_xlabel("smallest clearance of the run (m)")
        ax.legend(fontsize=8)
    axes[0].set_ylabel("layouts")
    names["sweep"] = save_figure(fig, out / "fig5_random_layouts.png").name
    return names


# -- report ------------------------------------------------------------------------------------------
def _f(x: float | None, nd: int = 3, none: str = "never") -> str:
    return none if x is None else f"{x:.{nd}f}"


def _report(summary: dict[str, Any], figs: dict[str, str], layouts: int) -> str:
    free, obs = summary["elkamel2009-free"], summary["elkamel2009-obstacle"]
    sw = summary["random_layouts"]
    bt, rt = sw["behind/target"], sw["ring/target"]
    ce = summary["elkamel2009-counterexample"]
    rows = [
        [
            "agents end in the configuration around the target",
            "yes (Fig. 1)",
            f"final error {free['formation_error_final']:.1e} m (free), {obs['formation_error_final']:.1e} m (obstacle)",
            "largest distance of an agent to its place at t = 20 s",
        ],
        [
            "time to capture (all within 5 cm)",
            "not given",
            f"{_f(free['time_to_capture'], 2)} s (free), {_f(obs['time_to_capture'], 2)} s (obstacle)",
            "",
        ],
        [
            "the obstacle is avoided",
            "yes (Fig. 1)",
            f"min clearance {obs['min_obstacle_clearance']:.3f} m",
            "distance to the circle along the sampled path",
        ],
        [
            "each agent keeps its side of D",
            "yes (“the two half-planes are invariant”)",
            f"{obs['side_switches']} side switches",
            "crossings of D beyond the obstacle's near edge",
        ],
        [
            "V non-increasing (Theorem 3.1)",
            "yes",
            f"{free['lyapunov_increases']} (free), {obs['lyapunov_increases']} (obstacle) rises of ∇V·u > 0",
            f"V itself rose {obs['lyapunov_raw_increases']} times (sample-and-hold term ½δ²Σ‖u‖²)",
        ],
        [
            "decay rate of V",
            "not given",
            f"guaranteed μ = {obs['decay_rate']:.3f} 1/s",
            "V(t) ≤ V(0) e^(−μt) whatever the obstacles (fig. 2)",
        ],
        [
            f"random layouts, obstacle between agents and target ({bt['layouts']})",
            "never touches (claimed)",
            f"{bt['touched']} touch ({100 * bt['touch_rate']:.1f} %); {bt['touched_with_10x_smaller_step']} still touch with a 10× smaller step",
            f"all captured: {bt['captured']}/{bt['layouts']}, max capture time {_f(bt['time_to_capture_max'], 2)} s",
        ],
        [
            f"random layouts, anywhere 4–14 m from the target ({rt['layouts']})",
            "never touches (claimed)",
            f"{rt['touched']} touch ({100 * rt['touch_rate']:.1f} %); {rt['touched_with_10x_smaller_step']} with a 10× smaller step",
            f"all captured: {rt['captured']}/{rt['layouts']}",
        ],
    ]
    variants = []
    for label in RUNS:
        m = summary[label]
        variants.append(
            [
                label,
                f"{m['formation_error_final']:.1e}",
                _f(m["time_to_capture"], 2),
                _f(m["min_obstacle_clearance"], none="no obstacle"),
                str(m["obstacle_touches"]),
                str(m["side_switches"]),
                str(m["lyapunov_increases"]),
                f"{m['max_speed']:.2f}",
            ]
        )
    sweep_rows = []
    for key, s in sw.items():
        sweep_rows.append(
            [
                key,
                f"{s['touched']}/{s['layouts']}",
                str(s["touched_with_10x_smaller_step"]),
                str(s["layouts_with_side_switch"]),
                str(s["lyapunov_increases"]),
                str(s["decay_bound_violations"]),
                f"{s['captured']}/{s['layouts']}",
                _f(s["time_to_capture_max"], 2),
                f"{s['min_clearance_median']:.2f}",
            ]
        )
    return f"""# Reproduction: El Kamel, Beji & Abichou (CLAWAR 2009)

*Multi-vehicle consensus with target capturing and collision avoidance.*
Generated by `flotilla reproduce elkamel2009`; every number below was computed by this run.

The paper gives no numbers (no positions, graph, configuration, obstacle or gains): every number in
the scenarios `elkamel2009-free` and `elkamel2009-obstacle` is ours, chosen to show what Fig. 1
shows. Four single integrators start 13–14 m from a fixed target at the origin, two on each side
of the target–obstacle line D (y = 0), the two inner ones heading straight for a circle of radius
1.5 m centred at (−6, 0); desired places on a 2 m square around the target; graph target → 1 → 2,
target → 3, and agent 4 uses 2 and 3; regulation gain 1 m/s (h_i = s_i / d_i as in eq. (7)); the
law is sampled every 10 ms and held, the plant integrated exactly.

## How we read the garbled equations (PAPERS.md §6)
- Attractive law: u_a,i = −Σ_j a_ij ((q_i − k_i) − (q_j − k_j)) − a_i,target (q_i − k_i − c), i.e.
  ė = −(L̃ ⊗ I₂) e with e_i = q_i − c − k_i and L̃ the agents' block of L (a nonsingular M-matrix when
  the spanning tree rooted at the target exists).
- Regulation: u_i = u_a,i + h_i J e_i with J the +90° rotation: the paper's −h_i (q_i − k_i)^⊥ with ⊥
  read as the *clockwise* rotation. With the printed sign and ⊥ counter-clockwise the term turns an
  agent towards D instead of away from it (it crosses D behind the obstacle and passes on the other
  side; tested). h_i = g s_i / ‖q_i − O_q‖ with s_i = sign((O − c) × (q_i(0) − c)),
  which equals the paper's sign([y_i0 − D(x_i0)][O_x − c_x]) and is also defined when D is vertical.
- V = ½ Σ_i p_i ‖e_i‖². For this graph (and any graph whose L̃ has a positive definite symmetric part)
  p_i = 1, the paper's V = ½‖q̄ − k‖². For directed graphs where one agent is listened to by many the
  paper's V can rise (its bound via "LᵀL" does not hold for directed graphs); we then use the
  M-matrix weights p = (L̃⁻ᵀ1)/(L̃⁻¹1), for which PL̃ + L̃ᵀP is positive definite. Because P is diagonal,
  ∂V/∂q_i = p_i e_i stays parallel to e_i and the regulation term is orthogonal to it either way.

## Paper vs ours

{md_table(["claim", "paper", "ours", "note"], rows)}

## What the theory guarantees, and what it does not
Theorem 3.1 holds: the regulation term is orthogonal to ∂V/∂q_i, so V̇ = −eᵀ(PL̃ ⊗ I)e exactly as
without obstacles, and V(t) ≤ V(0) e^(−μt) with μ = λ_min(PL̃ + L̃ᵀP)/p_max = {obs["decay_rate"]:.3f} 1/s
for every start layout, obstacle or not. That is what the tests check (orthogonality as a property
over random configurations, no rise of ∇V·u along simulated trajectories, the decay bound on every
random layout, the obstacle-free closed loop against the matrix exponential).

Collision avoidance is *not* guaranteed. The term h_i J e_i rotates e_i about the agent's own goal
c + k_i at the rate h_i; it repels from the circle only if that rotation points away from it when
the agent arrives. The sign is fixed at t = 0 from the side of D; an agent that has changed sides
since (pulled across D far behind the obstacle by neighbours on the other side, or heading for a
place across D) meets the circle with the wrong sign, and since |h_i| → ∞ at the circle it is swept
*into* it. `elkamel2009-counterexample` is such a layout: agent 4 starts north of D, follows agents 2
and 3 (south of D) and crosses the circle (min clearance {ce["min_obstacle_clearance"]:.2f} m, run with a
1 ms update period so that the sample-and-hold does not add a jump of its own; the depth converges as
the step shrinks). Our Fig. 1 layout has no agent in that situation.

Taking the sign from the line through the agent's own goal and the obstacle centre
(`controller.consensus.side_line = "goal"`, ours) removed, in our sweeps, the touches of agents whose
goal lies across D, but not those of agents pulled across D by their neighbours (table below).

## Variants the paper does not have

{md_table(["run", "final error (m)", "capture (s)", "min clearance (m)", "touches", "side switches", "∇V·u > 0", "max speed (m/s)"], variants)}

- Moving target (0.3, 0.1) m/s: every agent knows ċ and adds it (feed-forward), so the error
  dynamics are those of the fixed target and V still decays; the side sign is taken at t = 0.
- Two obstacles: every agent reacts to every obstacle (h_i is the sum of the per-obstacle terms, each
  with its own fixed side; no switching). `influence` would limit this to the circles within a radius.
- Speed bound 3 m/s: the velocity is scaled, keeping its direction, but agents are scaled by different
  factors, so V̇ ≤ 0 is no longer guaranteed (the column "∇V·u > 0" counts the sampled rises).

## Random start layouts ({layouts} per row, seed {SWEEP_SEED})

{md_table(["region / side line", "touched", "still with 10× smaller step", "side switch", "∇V·u > 0", "decay-bound violations", "captured", "max capture (s)", "median min clearance (m)"], sweep_rows)}

"behind": the four agents uniform in the 6 m × 8 m box just beyond the obstacle as seen from the
target (the obstacle between them and the target, as in Fig. 1); "ring": uniform 4–14 m from the
target (outside the circle). A touch is a sampled path segment that reaches the circle; touches that
disappear with a 10× smaller step are sample-and-hold artefacts of the unbounded term near the circle
(speeds ‖e‖/d), the others happen in continuous time too. "Side switch" counts layouts in which an
agent crossed D beyond the obstacle's near edge: most are agents whose place lies across D.

## Figures

![Fig. 1]({figs["fig1"]})
![V(t)]({figs["lyapunov"]})
![distance to obstacles]({figs["distance"]})
![variants]({figs["variants"]})
![random layouts]({figs["sweep"]})

Per-run folders (scenario, metrics, trajectory) are in `runs/`; all metrics are in `summary.json`.
"""
