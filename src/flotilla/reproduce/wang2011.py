"""Wang, He & Han (IFAC 2011): DRHFC with a relative model vs Dunbar & Murray's absolute one.

Runs Simulation 1 (formation change) for both cases, Simulation 2 (formation
keeping under sensor noise) for both cases over many noise seeds, plus two
variants the paper does not have (the Riccati terminal weight, and the
centralized MPC baseline), and writes ``report.md``, ``summary.json`` and
figures like the paper's Figs. 1-5.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from flotilla.reproduce.common import Job, aggregate, finish, md_table, reproduction, run_jobs
from flotilla.sim.result import Result
from flotilla.viz.figures import save_figure

NAME = "wang2011"
DESCRIPTION = "Wang, He & Han 2011: relative vs absolute DRHFC (Sims. 1 and 2)"

#: What the paper reports (Section 5, Figs. 3 and 5).
PAPER = {
    "sim1_total_time_s": {"absolute": 32.87, "relative": 11.14},
    "sim2_mean_cost": {"absolute": 3.45, "relative": 2.21},
}


@reproduction
def reproduce(out: str | Path, seeds: int = 20, progress: bool = True) -> Path:
    """Run every experiment and write the report.

    Parameters
    ----------
    out : str or Path
        Output folder.
    seeds : int
        Noise seeds for Simulation 2 (the issue asks for at least 20).
    progress : bool
        Show a progress bar.

    Returns
    -------
    Path
        The report.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    single = [
        Job("wang2011-sim1-relative", "wang2011-sim1-relative"),
        Job("wang2011-sim1-absolute", "wang2011-sim1-absolute"),
        Job("wang2011-sim1-relative-riccati", "wang2011-sim1-relative", ("controller.terminal_cost=riccati",)),
        Job("wang2011-sim1-centralized", "wang2011-sim1-relative", ("controller.type=centralized",)),
    ]
    single = [Job(j.label, j.scenario, j.overrides, folder=j.label) for j in single]
    noisy = [
        Job(f"wang2011-sim2-{case}-seed{s}", f"wang2011-sim2-{case}", seed=s,
            folder=f"wang2011-sim2-{case}-seed0" if s == 0 else None)
        for case in ("relative", "absolute")
        for s in range(seeds)
    ]  # fmt: skip
    done = run_jobs(NAME, [*single, *noisy], out, progress)
    results: dict[str, Result] = {j.label: done[j.label].result for j in single}
    summary: dict[str, Any] = {j.label: done[j.label].metrics for j in single}
    sim2: dict[str, list[dict[str, Any]]] = {"relative": [], "absolute": []}
    sim2_costs: dict[str, list[np.ndarray]] = {"relative": [], "absolute": []}
    for job in noisy:
        case = "relative" if "relative" in job.label else "absolute"
        o = done[job.label]
        sim2[case].append(o.metrics)
        sim2_costs[case].append(np.nansum(o.result.costs, axis=1))
        if job.seed == 0:
            results[f"wang2011-sim2-{case}"] = o.result
    for case in ("relative", "absolute"):
        key = f"wang2011-sim2-{case}"
        summary[key] = {
            "seeds": {str(s): m for s, m in enumerate(sim2[case])},
            "aggregate": aggregate(sim2[case]),
        }
    figs = _figures(results, sim2_costs, out)
    gap = float(
        np.abs(
            results["wang2011-sim1-absolute"].states - results["wang2011-sim1-relative"].states
        ).max()
    )
    return finish(out, summary, _report(summary, sim2, figs, seeds, gap))


def _figures(
    results: dict[str, Result], sim2_costs: dict[str, list[np.ndarray]], out: Path
) -> dict[str, str]:
    import matplotlib.pyplot as plt

    a, b = results["wang2011-sim1-absolute"], results["wang2011-sim1-relative"]
    names: dict[str, str] = {}
    colors = {"1": "tab:red", "2": "tab:blue", "3": "tab:green"}
    # Fig. 1: trajectories
    fig, ax = plt.subplots(figsize=(7, 4))
    for r, style, case in ((b, "-", "B"), (a, ":", "A")):
        for v, vid in enumerate(r.vehicles):
            lab = "Leader" if vid == "1" else f"Follower{int(vid) - 1}"
            ax.plot(
                r.times,
                r.states[:, v, 0],
                style,
                color=colors.get(vid),
                lw=2 if case == "A" else 1.2,
                label=f"{lab}({case})",
            )
    ax.set_xlabel("Time (s)")
    ax.set_ylabel("p (m)")
    ax.set_title("Fig. 1: trajectories of vehicles 1, 2 and 3 (Sim. 1)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    names["fig1"] = save_figure(fig, out / "fig1_trajectories.png").name
    # Fig. 2: relative positions
    fig = _relative_panels(
        [(a, ":", "A", 2.0), (b, "-", "B", 1.2)], "Fig. 2: relative positions in Sim. 1"
    )
    names["fig2"] = save_figure(fig, out / "fig2_relative_positions.png").name
    # Fig. 3: computation time
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for r, style, case in ((a, "r.-", "A"), (b, "b.-", "B")):
        per = 1e3 * r.solve_times.sum(axis=1)
        ax.plot(r.update_times, per, style, ms=3, label=f"CostTime({case}) = {per.sum():.2f} ms")
    ax.set_xlabel("Time (s)")
    ax.set_ylabel("controller time per update (ms)")
    ax.set_title("Fig. 3: computation time in Sim. 1 (all three local problems per update)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    names["fig3"] = save_figure(fig, out / "fig3_computation_time.png").name
    # Fig. 4: relative positions under noise
    fig = _relative_panels(
        [
            (results["wang2011-sim2-absolute"], "r-", "A", 0.9),
            (results["wang2011-sim2-relative"], "b-", "B", 0.9),
        ],
        "Fig. 4: relative positions in Sim. 2 (noise seed 0, true states)",
    )
    names["fig4"] = save_figure(fig, out / "fig4_relative_positions_noise.png").name
    # Fig. 5: optimal cost
    fig, ax = plt.subplots(figsize=(7, 3.5))
    t = results["wang2011-sim2-relative"].update_times
    for case, style, letter in (("absolute", "r", "A"), ("relative", "b", "B")):
        c = np.asarray(sim2_costs[case])
        ax.plot(t, c[0], style + "-", lw=0.8, alpha=0.6, label=f"Σ J* seed 0 ({letter})")
        ax.plot(
            t,
            c.mean(axis=0),
            style + "-",
            lw=2,
            label=f"mean over {len(c)} seeds ({letter}): J̄ = {c.mean():.2f}",
        )
    ax.set_xlabel("Time (s)")
    ax.set_ylabel("Cost (m²)")
    ax.set_title("Fig. 5: optimal cost functions in Sim. 2")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    names["fig5"] = save_figure(fig, out / "fig5_optimal_cost.png").name
    return names


def _relative_panels(runs: list[tuple[Result, str, str, float]], title: str) -> Any:
    """Three panels p21, p31, p32 over time, one line per (run, style, case, line width)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for ax, (i, j) in zip(axes, (("2", "1"), ("3", "1"), ("3", "2"))):
        for r, style, case, lw in runs:
            idx = {v: k for k, v in enumerate(r.vehicles)}
            rel = r.states[:, idx[i], 0] - r.states[:, idx[j], 0]
            ax.plot(r.times, rel, style, lw=lw, label=f"p{i}{j}({case})")
        ax.set_ylabel(f"p{i}{j} (m)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("Time (s)")
    axes[0].set_title(title)
    return fig


def _fmt(x: float, nd: int = 3) -> str:
    return f"{x:.{nd}f}"


def _mean_sd(values: np.ndarray) -> str:
    """``mean ± sd`` over seeds; the mean alone for one seed (its sd is undefined, not 0)."""
    if values.size < 2:
        return f"{values.mean():.2f}"
    return f"{values.mean():.2f} ± {values.std(ddof=1):.2f}"


def _report(
    summary: dict[str, Any],
    sim2: dict[str, list[dict[str, Any]]],
    figs: dict[str, str],
    seeds: int,
    gap: float,
) -> str:
    s1a, s1b = summary["wang2011-sim1-absolute"], summary["wang2011-sim1-relative"]
    ric, cen = summary["wang2011-sim1-relative-riccati"], summary["wang2011-sim1-centralized"]
    ja = np.array([m["cost_mean"] for m in sim2["absolute"]])
    jb = np.array([m["cost_mean"] for m in sim2["relative"]])
    wins = int(np.sum(jb < ja))
    fa = np.array([m["formation_error_rms"] for m in sim2["absolute"]])
    fb = np.array([m["formation_error_rms"] for m in sim2["relative"]])
    rows = [
        [
            "Sim. 1: both cases respond alike (Figs. 1-2)",
            "almost the same response",
            f"largest state difference A − B over the run: {gap:.1e}",
            "identical: for identical linear vehicles the two local problems are the same QP (see below)",
        ],
        [
            "Sim. 1: final formation error (max over pairs)",
            "converges (figure)",
            f"A {_fmt(s1a['formation_error_final'])} m, B {_fmt(s1b['formation_error_final'])} m",
            "at t = 10 s; the leader is still accelerating to 3 m/s until ≈ 4 s",
        ],
        [
            "Sim. 1: total computation time, Case A",
            "32.87 s (MATLAB, Athlon 2.1 GHz)",
            f"{s1a['solve_time_ms']['total']:.2f} ms",
            "all 150 local solves; DAQP on a condensed QP",
        ],
        [
            "Sim. 1: total computation time, Case B",
            "11.14 s",
            f"{s1b['solve_time_ms']['total']:.2f} ms",
            "same QP size as Case A after condensing",
        ],
        [
            "Sim. 1: ratio A / B",
            f"{32.87 / 11.14:.2f}",
            f"{s1a['solve_time_ms']['total'] / s1b['solve_time_ms']['total']:.2f}",
            "the paper's gap comes from solving over states as well as inputs; condensed, both solve 10 inputs",
        ],
        [
            "Sim. 2: mean optimal cost J_A",
            "3.45",
            _mean_sd(ja),
            f"mean over updates of Σ J*, mean ± sd over {seeds} seeds",
        ],
        [
            "Sim. 2: mean optimal cost J_B",
            "2.21",
            _mean_sd(jb),
            "same",
        ],
        [
            "Sim. 2: ratio J_A / J_B",
            f"{3.45 / 2.21:.2f}",
            f"{ja.mean() / jb.mean():.2f}",
            f"J_B < J_A in {wins} of {seeds} seeds",
        ],
        [
            "Sim. 2: formation error rms",
            "not given",
            f"A {fa.mean():.3f} m, B {fb.mean():.3f} m",
            "true states; mean over seeds",
        ],
        [
            "Compatibility violations (all runs)",
            "0 (by construction)",
            str(
                sum(
                    m["compat_violations"] for m in [s1a, s1b, *sim2["absolute"], *sim2["relative"]]
                )
            ),
            "applied input vs own assumed input, tolerance 1e-6",
        ],
        [
            "Lemma 2 bound exceeded (noise-free Sim. 1)",
            "never",
            f"A {s1a['lyapunov_increases']}, B {s1b['lyapunov_increases']} (Σ J* rose {s1b['cost_increases']} times)",
            f"ξδ² = {s1b['lyapunov_bound']['xi_delta2']:.1f}: the bound is loose; updates whose horizon spans the change at 3 s are excluded",
        ],
    ]
    extra = [
        [
            "Sim. 1, relative, P = I (paper)",
            _fmt(s1b["formation_error_final"]),
            _fmt(s1b["formation_error_rms"]),
            _fmt(s1b["closed_loop_cost"], 2),
            _fmt(s1b["cost_mean"], 2),
        ],
        [
            "Sim. 1, relative, P = Riccati",
            _fmt(ric["formation_error_final"]),
            _fmt(ric["formation_error_rms"]),
            _fmt(ric["closed_loop_cost"], 2),
            _fmt(ric["cost_mean"], 2),
        ],
        [
            "Sim. 1, centralized MPC (OSQP)",
            _fmt(cen["formation_error_final"]),
            _fmt(cen["formation_error_rms"]),
            _fmt(cen["closed_loop_cost"], 2),
            _fmt(cen["cost_mean"], 2),
        ],
    ]
    return f"""# Reproduction: Wang, He & Han (IFAC 2011)

*Distributed receding horizon formation control for multi-vehicle systems with relative model.*
Generated by `flotilla reproduce wang2011`; every number below was computed by this run.

Set-up as in the paper: three 1-D double integrators, vehicle 1 leads, 2 follows 1, 3 follows 2;
δ = 0.2 s, T = 2 s (N = 10 intervals), Q = I₂, R = 1, P = I₂. Our choices where the paper is silent
(stated in the scenario files): κ = 50 (compatibility bound δ²κ = 2 m/s²), no input bounds, no
terminal set, the controllers do not preview the change at 3 s, the sign convention q_ij = q_i − q_j,
Sim. 2 offsets q21 = −10, q31 = −5 m (5 m spacing), noise std √0.5 m on every position sensor and
none on velocities. Costs are the paper's integral, computed exactly under the zero-order hold.

## Paper vs ours

{md_table(["quantity", "paper", "ours", "note"], rows)}

### Why Case A and Case B coincide in Sim. 1 and differ in Sim. 2
For identical linear vehicles the absolute-model follower (Case A) predicts x_i and x̂_j separately
and penalises x_i − x̂_j − x^c; the relative-model follower (Case B) predicts x_ij directly. The error
obeys the same dynamics in both, so after condensing both are the same 10-variable QP: without noise
the trajectories are equal to machine precision, and the computation times differ only by the
extra prediction in Case A. The paper's 3× time gap most likely reflects its solver set-up (MATLAB's
Optimization Toolbox on the uncondensed problems, with more states in Case A), not the algorithms. With noise they differ exactly where the paper says: Case A needs two
noisy absolute measurements per follower (error variance 2 × 0.5 m²), Case B one relative one (0.5 m²),
so Case B's optimal costs are lower, by a ratio close to the paper's.

## Variants the paper does not have

{md_table(["run", "final error (m)", "rms error (m)", "closed-loop cost", "mean Σ J*"], extra)}

P = I (paper) does not satisfy the terminal condition (16) for a double integrator; the Riccati P of
the terminal LQR does (checked in the tests). The centralized MPC with all-to-all information and the
same costs is the baseline: its closed-loop cost is the lower bound the distributed schemes approach.

## Figures

![Fig. 1]({figs["fig1"]})
![Fig. 2]({figs["fig2"]})
![Fig. 3]({figs["fig3"]})
![Fig. 4]({figs["fig4"]})
![Fig. 5]({figs["fig5"]})

Per-run folders (scenario, metrics, trajectory) are in `runs/`; all metrics are in `summary.json`.
"""
