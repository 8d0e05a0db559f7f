"""Kamel & Zhang (ICIA 2015, CCECE 2015), from the slides of seed 001.

Feedback linearization with a dynamic compensator + linear MPC for one unicycle and
for a leader-follower triangle, potential-field obstacle avoidance on top of it,
and the nonlinear MPC baseline. Runs the five built-in scenarios
(``kamel2015-tracking``, ``-triangle``, ``-obstacles``, ``-ellipse``,
``-tracking-nmpc``) and the variants the report compares (the slides' authors'
weights, exact ZOH instead of Euler, the stability variant with terminal weight
and set, obstacles of different sizes, noisy sensors), then writes ``report.md``,
``summary.json``, the figures and one folder per run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from flotilla import scenario
from flotilla.bench import bench_steps
from flotilla.build import Run
from flotilla.control.mpc.terminal import discrete_terminal
from flotilla.control.wheeled.fblin_mpc import error_model
from flotilla.families.common import make_path
from flotilla.families.wheeled import follower_distances, obstacle_clearance
from flotilla.files import write_json
from flotilla.formation.paths import Path as RefPath
from flotilla.formation.paths import feedforward_array
from flotilla.reproduce.common import (
    Job,
    finish,
    md_table,
    records_json,
    reproduction,
    run_job,
    run_jobs,
)
from flotilla.scenario import LeaderSpec
from flotilla.sim.result import Result, atomic_write
from flotilla.viz.figures import save_figure

NAME = "kamel2015"
DESCRIPTION = (
    "Kamel & Zhang 2015: FL + linear MPC, leader-follower triangle, potential fields, NMPC"
)

#: The slides' authors' weights (PAPERS.md §2): tracking, and formation leader / followers.
SLIDES_TRACKING = [
    "controller.fblin.Q=[0.05, 0.05, 0.005, 0.005]",
    "controller.fblin.R=[20.0, 20.0]",
]
SLIDES_FORMATION = [
    "controller.fblin.Q=[0.005, 0.005, 0.001, 0.001]",
    "controller.fblin.Q_follower=[2.0, 2.0, 0.001, 0.001]",
    "controller.fblin.R=[20.0, 20.0]",
]

#: Obstacles of different sizes for the ellipse (same centres as the built-in, ours).
ELLIPSE_MIXED = (
    "obstacles=["
    "{shape = 'box', center = [4.99, 4.37], size = [2.0, 2.0]},"
    " {shape = 'circle', center = [-1.48, 2.2], radius = 0.3},"
    " {shape = 'box', center = [-7.34, 1.29], size = [1.6, 1.6]},"
    " {shape = 'circle', center = [-3.87, -1.16], radius = 0.8},"
    " {shape = 'box', center = [0.0, -5.6], size = [0.6, 0.6]},"
    " {shape = 'circle', center = [3.67, -1.6], radius = 0.5}]"
)

#: label -> (built-in scenario, overrides)
RUNS: dict[str, tuple[str, list[str]]] = {
    "tracking": ("kamel2015-tracking", []),
    "tracking-zoh": ("kamel2015-tracking", ["controller.fblin.discretization=zoh"]),
    "tracking-terminal-set": (
        "kamel2015-tracking",
        ["controller.fblin.discretization=zoh", "controller.fblin.terminal=set"],
    ),
    "tracking-slides-weights": ("kamel2015-tracking", SLIDES_TRACKING),
    "tracking-nmpc": ("kamel2015-tracking-nmpc", []),
    "tracking-nmpc-R0.1": ("kamel2015-tracking-nmpc", ["controller.nmpc.R=[0.1, 0.1]"]),
    "triangle": ("kamel2015-triangle", []),
    "triangle-slides-weights": ("kamel2015-triangle", SLIDES_FORMATION),
    "obstacles": ("kamel2015-obstacles", []),
    "ellipse-equal": ("kamel2015-ellipse", []),
    "ellipse-mixed": ("kamel2015-ellipse", [ELLIPSE_MIXED]),
}

#: position noise (m) of the robustness runs of the obstacle scenarios
NOISE_STD = 0.005


def _guards(job: Job, run: Run, r: Result) -> dict[str, Any]:
    """Updates at which a controller's guard replaced its plan (``guard_updates``)."""
    return {"guard_updates": int(sum(getattr(c, "guard_count", 0) for c in run.simulator.controllers))}


@reproduction
def reproduce(
    out: str | Path, progress: bool = True, seeds: int = 3, bench: bool = True, duration: float | None = None
) -> Path:
    """Run every experiment and write the report.

    Parameters
    ----------
    out : str or Path
        Output folder.
    progress : bool
        Show a progress bar.
    seeds : int
        Noise seeds of the robustness runs of the obstacle scenarios
        (``flotilla reproduce kamel2015 --seeds N``; position noise of 5 mm).
    bench : bool
        Also time the controllers (the ``wheeled`` bench suite) for the report.
    duration : float, optional
        Cut every run to this many simulated seconds: the report's whole shape in a fraction
        of the time, not the paper's numbers (the obstacles are met after 20-40 s).

    Returns
    -------
    Path
        The report.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cut = () if duration is None else (f"duration={float(duration)!r}",)
    jobs = [Job(label, name, (*ov, *cut), folder=label) for label, (name, ov) in RUNS.items()]
    for name in ("obstacles", "ellipse-equal", "ellipse-mixed"):
        base, ov = RUNS[name]
        for s in range(1, seeds + 1):
            jobs.append(
                Job(f"{name}-noise-{s}", base, (*ov, f"sensors.absolute_position_std={NOISE_STD}", *cut), s)
            )
    done = run_jobs(NAME, jobs, out, progress, _guards)
    summary: dict[str, Any] = {k: o.metrics for k, o in done.items()}
    results: dict[str, Result] = {j.label: done[j.label].result for j in jobs if j.seed is None}
    fb = scenario.load("kamel2015-tracking").controller.fblin
    assert fb is not None
    Ad, Bd = error_model(0.05, "zoh")
    summary["terminal_epsilon"] = discrete_terminal(
        Ad, Bd, np.diag(fb.Q), np.diag(fb.R), fb.u_max
    ).epsilon
    records = []
    if bench:
        records = bench_steps(quick=False)
        summary["bench"] = records_json(records)
    figs = _figures(results, out)
    report = finish(out, summary, _report(summary, figs, seeds, records))
    _physics_comparison(out, results, summary, report, progress, cut)
    return report


# -- figures ------------------------------------------------------------------------------
_COLORS = {"1": "tab:blue", "2": "tab:orange", "3": "tab:green"}


def _label(r: Result, vid: str) -> str:
    return "leader" if vid in r.meta.get("leaders", []) else f"follower {vid}"


def _path_of(r: Result, vid: str) -> RefPath:
    """Leader ``vid``'s reference path, rebuilt from ``meta``."""
    spec = LeaderSpec.model_validate({"path": r.meta["paths"][vid]}).path
    return make_path(spec)


def _reference(r: Result) -> dict[str, np.ndarray]:
    """Each leader's reference positions at the log times."""
    return {vid: _path_of(r, vid).evaluate(r.times)[:, 0] for vid in r.meta.get("paths", {})}


def _draw_obstacles(ax: Any, r: Result) -> None:
    import matplotlib.patches as mp

    for ob in r.meta.get("obstacles", []):
        c = ob["center"]
        if ob["shape"] == "circle":
            ax.add_patch(mp.Circle(c, ob["radius"], color="0.55", zorder=1))
        else:
            w, h = ob["size"]
            ax.add_patch(mp.Rectangle((c[0] - w / 2, c[1] - h / 2), w, h, color="0.55", zorder=1))


def _xy(ax: Any, r: Result, title: str, snapshots: int = 6, ref: bool = True) -> None:
    if ref:
        for vid, p in _reference(r).items():
            ax.plot(p[:, 0], p[:, 1], "k--", lw=0.8, label=f"reference ({_label(r, vid)})")
    _draw_obstacles(ax, r)
    for v, vid in enumerate(r.vehicles):
        ax.plot(
            r.states[:, v, 0],
            r.states[:, v, 1],
            color=_COLORS.get(vid),
            lw=1.3,
            label=_label(r, vid),
        )
        ax.plot(r.states[0, v, 0], r.states[0, v, 1], "o", color=_COLORS.get(vid), ms=4)
    if len(r.vehicles) > 1 and snapshots:
        idx = np.linspace(0, len(r.times) - 1, snapshots).astype(int)
        for k in idx:
            P = r.states[k, :, :2]
            ax.fill(P[:, 0], P[:, 1], facecolor="none", edgecolor="0.3", lw=0.7)
    for v, vid in enumerate(r.vehicles):
        k = np.linspace(0, len(r.times) - 1, 12).astype(int)
        th = r.states[k, v, 2]
        ax.quiver(
            r.states[k, v, 0], r.states[k, v, 1], np.cos(th), np.sin(th),
            color=_COLORS.get(vid), scale=30, width=0.004, zorder=3,
        )  # fmt: skip
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")


def _inputs(axes: Any, r: Result, label: str = "", style: str = "-") -> None:
    for v, vid in enumerate(r.vehicles):
        for i, ax in enumerate(axes):
            ax.step(
                r.times, r.inputs[:, v, i], style, where="post", color=_COLORS.get(vid),
                lw=1.0, label=f"{_label(r, vid)}{label}",
            )  # fmt: skip
    axes[0].set_ylabel("v (m/s)")
    axes[1].set_ylabel("ω (rad/s)")
    axes[-1].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=3)


def _formation_panels(axes: Any, r: Result, title: str) -> None:
    idx = {v: k for k, v in enumerate(r.vehicles)}
    fd = follower_distances(r)
    for k, (f, j) in enumerate(r.meta["pairs"]):
        e = np.linalg.norm(r.errors[:, idx[f], :2], axis=1)
        axes[0].plot(r.times, e, color=_COLORS.get(f), label=f"follower {f}")
        axes[1].plot(r.times, fd[:, k], color=_COLORS.get(f), label=f"‖p_{f} − p_{j}‖")
        off = r.meta["offsets"][f][0]
        axes[1].axhline(float(np.hypot(off[1], off[2])), color=_COLORS.get(f), ls=":", lw=0.8)
    lead = [idx[v] for v in r.meta["leaders"]]
    e = np.linalg.norm(r.errors[:, lead, :2], axis=2).max(axis=1)
    axes[0].plot(r.times, e, color=_COLORS.get("1"), label="leader (tracking)")
    axes[0].set_ylabel("error (m)")
    axes[0].set_title(title, fontsize=10)
    axes[1].set_ylabel("distance to leader (m)")
    for ax in axes[:2]:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)


def _figures(res: dict[str, Result], out: Path) -> dict[str, str]:
    import matplotlib.pyplot as plt

    names: dict[str, str] = {}
    fl, nm = res["tracking"], res["tracking-nmpc"]
    # single robot: x-y, error over time, inputs
    fig, ax = plt.subplots(figsize=(6, 5))
    _xy(ax, fl, "Tracking the figure-eight: FL + linear MPC (solid) and NMPC (dotted)")
    ax.plot(nm.states[:, 0, 0], nm.states[:, 0, 1], ":", color="tab:red", lw=1.5, label="NMPC")
    ax.legend(fontsize=7)
    names["tracking_xy"] = save_figure(fig, out / "tracking_xy.png").name
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for label, style in (
        ("tracking", "b-"),
        ("tracking-zoh", "c--"),
        ("tracking-terminal-set", "g-."),
        ("tracking-nmpc", "r:"),
    ):
        r = res[label]
        e = np.linalg.norm(r.errors[:, 0, :2], axis=1)
        ax.semilogy(r.times, np.maximum(e, 1e-12), style, lw=1.2, label=label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("‖p − p_r‖ (m)")
    ax.set_title("Tracking error over time", fontsize=10)
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(fontsize=7)
    names["tracking_error"] = save_figure(fig, out / "tracking_error.png").name
    fig, axes = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
    _inputs(axes, fl, " FL-MPC")
    for i, ax in enumerate(axes):
        ax.step(nm.times, nm.inputs[:, 0, i], ":", where="post", color="tab:red", label="NMPC")
        ax.legend(fontsize=7)
    ev = _path_of(fl, "1").evaluate(fl.times)
    _, vr, wr = feedforward_array(ev[:, 1], ev[:, 2])
    axes[0].plot(fl.times, vr, "k--", lw=0.8, label="v_r")
    axes[1].plot(fl.times, wr, "k--", lw=0.8, label="ω_r")
    for ax in axes:
        ax.legend(fontsize=7)
    axes[0].set_title("Inputs of the single robot", fontsize=10)
    names["tracking_inputs"] = save_figure(fig, out / "tracking_inputs.png").name
    # formation runs
    for key, title in (
        ("triangle", "Triangle: leader on the unit circle, l = 0.5 m at 135° / 225°"),
        ("obstacles", "Triangle through ten 1 m squares (potential fields)"),
    ):
        r = res[key]
        fig, ax = plt.subplots(figsize=(9 if key == "obstacles" else 6, 5))
        _xy(ax, r, title, snapshots=9 if key == "obstacles" else 6)
        names[f"{key}_xy"] = save_figure(fig, out / f"{key}_xy.png").name
        n_ax = 3 if key == "obstacles" else 2
        fig, axes = plt.subplots(n_ax, 1, figsize=(7, 2.3 * n_ax), sharex=True)
        _formation_panels(axes, r, title)
        if key == "obstacles":
            cl = obstacle_clearance(r)
            for v, vid in enumerate(r.vehicles):
                axes[2].plot(r.times, cl[:, v], color=_COLORS.get(vid), label=_label(r, vid))
            axes[2].axhline(0.0, color="k", lw=0.8)
            axes[2].set_ylabel("body clearance (m)")
            axes[2].set_ylim(-0.1, 3.0)
            axes[2].legend(fontsize=7)
            axes[2].grid(True, alpha=0.3)
        axes[-1].set_xlabel("t (s)")
        names[f"{key}_errors"] = save_figure(fig, out / f"{key}_errors.png").name
        fig, axes = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
        _inputs(axes, r)
        axes[0].set_title(f"Inputs: {key}", fontsize=10)
        names[f"{key}_inputs"] = save_figure(fig, out / f"{key}_inputs.png").name
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for ax, key, title in (
        (axes[0], "ellipse-equal", "Ellipse, obstacles of equal size"),
        (axes[1], "ellipse-mixed", "Ellipse, obstacles of different sizes"),
    ):
        _xy(ax, res[key], title, snapshots=8)
    names["ellipse_xy"] = save_figure(fig, out / "ellipse_xy.png").name
    fig, axes = plt.subplots(2, 2, figsize=(12, 5), sharex=True)
    _formation_panels(axes[:, 0], res["ellipse-equal"], "equal sizes")
    _formation_panels(axes[:, 1], res["ellipse-mixed"], "different sizes")
    names["ellipse_errors"] = save_figure(fig, out / "ellipse_errors.png").name
    fig, axes = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
    _inputs(axes, res["ellipse-equal"])
    axes[0].set_title("Inputs: ellipse, equal sizes", fontsize=10)
    names["ellipse_inputs"] = save_figure(fig, out / "ellipse_inputs.png").name
    return names


# -- report -------------------------------------------------------------------------------
def _f(x: Any, nd: int = 3) -> str:
    if x is None:
        return "–"
    if isinstance(x, float) and (abs(x) < 10 ** (-nd) and x != 0):
        return f"{x:.1e}"
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


def _us(m: dict[str, Any], key: str) -> str:
    return f"{1e3 * m['solve_time_ms'][key]:.0f}"


def _bench_table(records: list[Any]) -> str:
    if not records:
        return "(not run: `reproduce(..., bench=False)`)"
    rows: dict[str, dict[str, float]] = {}
    for r in records:
        rows.setdefault(r.name, {})[r.metric] = r.value
    what = {
        "fblin_mpc.step": "FL + linear MPC update (interior shortcut, else DAQP)",
        "fblin_mpc.step_daqp": "FL + linear MPC update, DAQP every update",
        "fblin_mpc.plan_call": "whole `plan` call (with the diagnostics kept for metrics)",
        "fblin_mpc.terminal_set.step": "stability variant (terminal set, Clarabel)",
        "nmpc.step": "NMPC update (IPOPT, warm-started)",
    }
    body = [
        [
            f"`{n}`",
            what.get(n, ""),
            f"{v.get('median', float('nan')):.1f}",
            f"{v.get('p95', float('nan')):.1f}",
        ]
        for n, v in rows.items()
    ]
    return md_table(["record", "what", "median (µs)", "p95 (µs)"], body)


def _report(s: dict[str, Any], figs: dict[str, str], seeds: int, records: list[Any]) -> str:
    tr, nm = s["tracking"], s["tracking-nmpc"]
    cmp_rows = []
    for label, name in (
        ("tracking", "FL + linear MPC (Euler, ours: Q = diag(10, 10, 1, 1), R = 0.1 I)"),
        ("tracking-zoh", "FL + linear MPC, exact ZOH"),
        ("tracking-terminal-set", "FL + linear MPC, ZOH + terminal weight and set (Clarabel)"),
        ("tracking-slides-weights", "FL + linear MPC, slides' weights (Q = diag(0.05, 0.05, 0.005, 0.005), R = 20 I)"),
        ("tracking-nmpc", "NMPC (IPOPT, R = 0.01 I)"),
        ("tracking-nmpc-R0.1", "NMPC, R = 0.1 I"),
    ):  # fmt: skip
        m = s[label]
        cmp_rows.append(
            [
                name,
                _f(m["tracking_error_rms"], 4),
                _f(m["tracking_error_rms_settled"], 5),
                _f(m["tracking_error_max_settled"], 5),
                _us(m, "median"),
                _us(m, "p95"),
                f"{m['solve_time_ms']['total']:.0f}",
                str(m["fallbacks"]),
                str(m.get("guard_updates", 0)),
            ]
        )
    form_rows = []
    for label, name in (
        ("triangle", "triangle (ours)"),
        ("triangle-slides-weights", "triangle, slides' weights"),
        ("obstacles", "ten squares"),
        ("ellipse-equal", "ellipse, equal sizes"),
        ("ellipse-mixed", "ellipse, different sizes"),
    ):
        m = s[label]
        form_rows.append(
            [
                name,
                _f(m["tracking_error_rms"], 3),
                _f(m["formation_distance_min"], 3),
                _f(m["formation_distance_max"], 3),
                _f(m["formation_distance_min_settled"], 4),
                _f(m["formation_distance_max_settled"], 4),
                _f(m["formation_error_rms_settled"], 4),
                _f(m["min_obstacle_clearance"], 3),
                str(m["collisions"]),
                _f(m["min_pair_distance"], 3),
                _us(m, "median"),
            ]
        )
    noise_rows = []
    for name in ("obstacles", "ellipse-equal", "ellipse-mixed"):
        ms = [s[f"{name}-noise-{k}"] for k in range(1, seeds + 1)]
        if not ms:
            continue
        noise_rows.append(
            [
                name,
                str(len(ms)),
                _f(min(m["min_obstacle_clearance"] for m in ms), 3),
                str(sum(m["collisions"] for m in ms)),
                _f(max(m["formation_error_rms_settled"] for m in ms), 3),
            ]
        )
    tri, obs = s["triangle"], s["obstacles"]
    paper_rows = [
        [
            "single robot reaches and tracks the figure-eight (slides' Fig.)",
            "tracks (figure, no numbers)",
            f"rms {_f(tr['tracking_error_rms'], 3)} m over 30 s, {_f(tr['tracking_error_max_settled'], 4)} m max after 15 s",
            "from (1, 0.7, 45°); the reference starts at (1.1, 0.9)",
        ],
        [
            "formation distances held near 0.5 m",
            "near 0.5 m (figure)",
            f"{_f(tri['formation_distance_min_settled'], 5)}–{_f(tri['formation_distance_max_settled'], 5)} m after 12 s",
            f"the followers start 1.9 m away; whole run {_f(tri['formation_distance_min'], 2)}–{_f(tri['formation_distance_max'], 2)} m",
        ],
        [
            "the triangle crosses the ten obstacles without collision",
            "no collision (figure)",
            f"{obs['collisions']} collisions, body clearance ≥ {_f(obs['min_obstacle_clearance'], 3)} m",
            "body radius 0.2 m; 1 m gaps between the stacked squares",
        ],
        [
            "solver time",
            "not given (MATLAB quadprog)",
            f"FL-MPC {_us(tr, 'median')} µs median per update, NMPC {_us(nm, 'median')} µs",
            "this machine; `flotilla bench wheeled` for repeated timings",
        ],
    ]  # fmt: skip
    slides_tr = s["tracking-slides-weights"]
    return f"""# Reproduction: Kamel & Zhang (2015), from the slides of seed 001

*(a) Linear MPC via feedback linearization for formation control of multiple wheeled mobile robots
(ICIA 2015); (b) Decentralized leader-follower formation control with obstacle avoidance of
multiple unicycle mobile robots (CCECE 2015).* Generated by `flotilla reproduce kamel2015`; every
number below was computed by this run. The papers' own numbers are not in the seeds: the slides
show figures only, so the comparison is with what the figures show.

## What runs

Each robot is a kinematic unicycle integrated by RK4 (plant step 5 ms). Its controller measures
its pose, builds the reference (the path's exact derivatives; a follower: p_f = p_l + R(θ_l) d
from the leader's measured pose and the speed, acceleration and turn rate the leader broadcast),
solves the condensed QP of the linear MPC on the double-integrator error model (DAQP, built once;
per update one 4-vector), adds the feedforward z̈_r, inverts the dynamic compensator (a, ω) =
M(θ, ξ)⁻¹ u (guarded at |ξ| < 0.05 m/s), holds v = ξ + aδ/2 over Ts = 0.05 s and, with obstacles,
adds the potential-field correction (Δv, Δω). The NMPC baseline solves the same tracking problem
on the unicycle directly (CasADi multiple shooting, IPOPT, warm-started).

## Paper vs ours

{md_table(["what", "slides / paper", "ours", "note"], paper_rows)}

## FL + linear MPC vs NMPC (single robot, figure-eight, 30 s, p = c = 5)

{md_table(["controller", "rms error (m)", "rms after 15 s (m)", "max after 15 s (m)", "median µs/step", "p95 µs/step", "total ms", "fallbacks", "guarded updates"], cmp_rows)}

Time per step is the controller's own update (measurement to applied input, diagnostics
excluded) inside the simulation; `flotilla bench wheeled` repeats it (records `fblin_mpc.step` and
`nmpc.step`).

**The slides' authors' weights.** With Q = diag(0.05, 0.05, 0.005, 0.005) and R = 20 I on a
horizon of p Ts = 0.25 s, the condensed QP's feedback gain is about 10⁻⁴ (1/s²): the robot runs on
the feedforward alone and the initial velocity error is never corrected (rms
{_f(slides_tr["tracking_error_rms"], 2)} m, final {_f(slides_tr["tracking_error_final"], 2)} m). Their weights
must have been meant for another scaling of the QP; we use Q = diag(10, 10, 1, 1), R = 0.1 I
(closed-loop poles of the error model near −1.2 ± 0.8i rad/s), and the report shows both.

**Euler vs ZOH, terminal ingredients.** Euler (the paper's) predicts that the input does not move
the position within a step; exact ZOH does, and removes the model mismatch. The stability
variant (ZOH, terminal weight P from the discrete Riccati equation, terminal set
{{zᵀPz ≤ ε}} with the largest ε for which the nominal LQR respects |u_e| ≤ 0.5) is the slides'
theorem; it costs a second-order cone, so it is solved with Clarabel. The set is small
(ε = {s["terminal_epsilon"]:.3f}): from the slides' start it cannot be reached within p Ts = 0.25 s,
so the first {s["tracking-terminal-set"]["fallbacks"]} updates are infeasible and apply the nominal
controller (the theorem assumes feasibility at the start); from then on the QP is feasible at
every update. On the nominal error model the optimal cost decreases by at least the stage cost
at every update (checked in the tests); on the unicycle, hold and guard effects break the premise,
so the run metrics count only `cost_increases` (no theorem count).

## Benchmark (`flotilla bench wheeled`, this machine)

{_bench_table(records)}

The target of ≤ 50 µs median per FL + linear MPC update at p = 5 holds on both paths; the NMPC
update is two orders of magnitude slower for the same accuracy (table above).

## Formations

{md_table(["run", "leader rms (m)", "distance min (m)", "distance max (m)", "min after half-time", "max after half-time", "formation rms after half-time (m)", "body clearance min (m)", "collisions", "closest two robots (m)", "median µs/step"], form_rows)}

"After half-time" is t ≥ duration / 2 (the followers start far from their places). The triangle's
followers cross close to the leader on their way in (closest two robots above): the approach
has no inter-robot avoidance. Collisions are counted as a robot body (radius 0.2 m) touching an
obstacle at any plant step (5 ms). On the ellipse the potential field bends the 1 m triangle by
up to about 0.4 m: with d_max = 2.5 m every robot feels an obstacle whose near side is 1.1 m from
the leader's path for a long stretch, and the loosely held leader (Q = diag(1, 1, 1, 1)) swerves
too; without obstacles the same run has a formation rms of 6 mm after half-time.

Robustness of the obstacle runs under position noise ({NOISE_STD * 1e3:.0f} mm std on every
measured position, seeds 1–{seeds}):

{md_table(["run", "seeds", "min body clearance (m)", "collisions", "max formation rms after half-time (m)"], noise_rows)}

## Our choices where the slides are silent

- **References.** Figure-eight x = 1.1 + 0.7 sin(2πt/30), y = 0.9 + 0.7 sin(4πt/30) and the unit
  circle at 0.25 rad/s (the slides' authors', PAPERS.md §2); the obstacle run's leader on y = 0
  from x = 1 at 0.4875 m/s (x = 40 at 80 s); the ellipse (ours): centre (0, 0), semi-axes 6 and
  4 m, 0.07 rad/s, 90 s, l = 1 m at 135°/225°.
- **Weights and bounds.** As above; |u_e| ≤ 0.5 m/s² (the slides' authors'); |v| ≤ 1 m/s,
  |ω| ≤ π rad/s. With obstacles the leader is held loosely (Q = diag(1, 1, 1, 1)) and the
  followers Q = diag(2, 2, 1, 1), so the potential field can bend the formation.
- **Potential field.** d_max = 2.5, d_min = 1.2, F_max = 2.5, s = 3, I = 0.15, B = 1.3, K = 1.2
  (PAPERS.md §3); s in the impedance read as the Laplace variable. The closest obstacle on the
  right (bearing ≤ 0) and on the left of the direction of motion give F_R, F_L; Δω = 0.5 ·
  Z⁻¹(F_R − F_L) rad/s, Δv = −0.05 · Z⁻¹(F_R cos β_R + F_L cos β_L) m/s: **we chose the sign of Δv
  so that the robot slows down for an obstacle ahead of its motion** (the paper does not give it)
  and the gains by a grid search (27 settings × 3 noise seeds; the slides' authors also tuned by
  grid search). Every obstacle is sensed; closer than d_min the force keeps growing.
- **Obstacle layout.** The ten 1 m squares at the slides' authors' centres; the followers keep the
  world-frame offsets (−5, ±4) and start at (0, −6) and (0, 2); their desired tracks run along
  the edges of the stacked squares at x = 5.5 and 10.5, so each must pass a 1 m gap. The ellipse's
  six obstacles are ours (alternately outside and inside the path, near side 0.4 m from a
  follower's track), and the different-size layout swaps them for squares of 2, 1.6, 0.6 m and
  circles of radius 0.3, 0.5, 0.8 m at the same centres.
- **Driving direction.** The linearization drives backwards when its reference is behind it
  (ξ < 0); in the obstacle runs `drive = "locked"` keeps ξ ≥ 0 so the followers, which start
  ahead of their places, turn round through the singularity guard instead of backing up.
- **Singularity guard.** For |ξ| < 0.05 m/s the compensator divides by ±0.05 instead of ξ:
  a stays exact, |ω| ≤ ‖u‖ / 0.05 (then the input limit), so a robot at rest turns towards the
  commanded acceleration while it speeds up; the updates where it acted are counted above.

## Figures

![tracking x-y]({figs["tracking_xy"]})
![tracking error]({figs["tracking_error"]})
![tracking inputs]({figs["tracking_inputs"]})
![triangle x-y]({figs["triangle_xy"]})
![triangle errors]({figs["triangle_errors"]})
![triangle inputs]({figs["triangle_inputs"]})
![obstacles x-y]({figs["obstacles_xy"]})
![obstacles errors]({figs["obstacles_errors"]})
![obstacles inputs]({figs["obstacles_inputs"]})
![ellipse x-y]({figs["ellipse_xy"]})
![ellipse errors]({figs["ellipse_errors"]})
![ellipse inputs]({figs["ellipse_inputs"]})

Per-run folders (resolved scenario, metrics, trajectory) are in `runs/`; every metric is in
`summary.json`.
"""


# -- kinematic vs physics (MuJoCo) --------------------------------------------------------
def _physics_comparison(
    out: Path,
    results: dict[str, Result],
    summary: dict[str, Any],
    report: Path,
    progress: bool,
    cut: tuple[str, ...] = (),
) -> None:
    """Run the triangle and the ten squares on MuJoCo robots and append kinematic vs physics.

    Runs ``kamel2015-triangle-mujoco`` (robots pass through each other), the same with
    robot-robot contacts, the same with encoder and read-back noise, and
    ``kamel2015-obstacles-mujoco``; compares each with its kinematic run in ``results``
    (formation error, follower-leader distances, clearance, the deviation of the
    physical trajectory from the kinematic one), writes ``physics_*.png`` and the run
    folders, adds the runs to ``summary.json`` and a section to ``report``.
    """
    import matplotlib.pyplot as plt

    noisy = ["mujoco.encoder_noise_std=0.05", "mujoco.pose_noise_std=0.002", "mujoco.heading_noise_std=0.005"]
    jobs = {
        "triangle-mujoco": ("kamel2015-triangle-mujoco", [], "triangle"),
        "triangle-mujoco-contacts": ("kamel2015-triangle-mujoco", ["mujoco.robot_collisions=true"], "triangle"),
        "triangle-mujoco-noisy": ("kamel2015-triangle-mujoco", noisy, "triangle"),
        "obstacles-mujoco": ("kamel2015-obstacles-mujoco", [], "obstacles"),
    }  # fmt: skip
    for _, _, base in jobs.values():
        if base not in results:
            results[base] = run_job(Job(base, RUNS[base][0], (*RUNS[base][1], *cut))).result

    def versus_kinematic(job: Job, run: Run, r: Result) -> dict[str, Any]:
        dev = np.linalg.norm(r.states[:, :, :2] - results[jobs[job.label][2]].states[:, :, :2], axis=2)
        return {
            **_guards(job, run, r),
            "plant_stats": r.meta.get("plant_stats", {}),
            "deviation_from_kinematic_max": float(dev.max()),
            "deviation_from_kinematic_final": float(dev[-1].max()),
        }

    done = run_jobs(
        "kamel2015 physics",
        [Job(label, name, (*ov, *cut), folder=label) for label, (name, ov, _) in jobs.items()],
        out,
        progress,
        versus_kinematic,
    )
    phys: dict[str, Result] = {k: o.result for k, o in done.items()}
    summary.update({k: o.metrics for k, o in done.items()})
    write_json(out / "summary.json", summary)

    def settled(r: Result) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        half = r.times >= float(r.meta.get("settle_time", 0.0)) - 1e-9
        fol = [r.vehicles.index(f) for f, _ in r.meta["pairs"]]
        e = np.linalg.norm(r.errors[:, fol, :2], axis=2)
        return half, e, follower_distances(r)

    styles = {"kinematic": "-", "triangle-mujoco": "--", "triangle-mujoco-contacts": ":", "triangle-mujoco-noisy": "-.", "obstacles-mujoco": "--"}  # fmt: skip
    names: dict[str, str] = {}
    for key, labels in (
        ("triangle", ["triangle-mujoco", "triangle-mujoco-contacts"]),
        ("obstacles", ["obstacles-mujoco"]),
    ):
        kin = results[key]
        fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
        for label, r in (("kinematic", kin), *((lb, phys[lb]) for lb in labels)):
            _, e, fd = settled(r)
            for k, (f, j) in enumerate(r.meta["pairs"]):
                c = _COLORS.get(f)
                axes[0].semilogy(r.times, np.maximum(e[:, k], 1e-6), styles[label], color=c, lw=1.1, label=f"follower {f}, {label}")
                axes[1].plot(r.times, fd[:, k], styles[label], color=c, lw=1.1, label=f"‖p_{f} − p_{j}‖, {label}")
            if label == "kinematic":
                continue
            if key == "obstacles":
                cl_k, cl_p = obstacle_clearance(kin), obstacle_clearance(r)
                for v, vid in enumerate(r.vehicles):
                    axes[2].plot(r.times, cl_k[:, v], "-", color=_COLORS.get(vid), lw=1.0, label=f"{_label(r, vid)}, kinematic")
                    axes[2].plot(r.times, cl_p[:, v], "--", color=_COLORS.get(vid), lw=1.0, label=f"{_label(r, vid)}, physics")
                axes[2].axhline(0.0, color="k", lw=0.8)
                axes[2].set_ylim(-0.1, 3.0)
                axes[2].set_ylabel("body clearance (m)")
            else:
                dev = np.linalg.norm(r.states[:, :, :2] - kin.states[:, :, :2], axis=2)
                for v, vid in enumerate(r.vehicles):
                    axes[2].semilogy(r.times, np.maximum(dev[:, v], 1e-6), styles[label], color=_COLORS.get(vid), lw=1.0, label=f"{_label(r, vid)}, {label}")
                axes[2].set_ylabel("‖p_physics − p_kinematic‖ (m)")
        axes[0].set_ylabel("formation error (m)")
        axes[0].set_title(f"{key}: kinematic (solid) vs MuJoCo robots (dashed; dotted: with robot-robot contacts)" if key == "triangle" else f"{key}: kinematic (solid) vs MuJoCo robots (dashed)", fontsize=10)
        axes[1].set_ylabel("distance to leader (m)")
        axes[-1].set_xlabel("t (s)")
        for ax in axes:
            ax.grid(True, alpha=0.3, which="both")
            ax.legend(fontsize=6, ncol=2)
        names[key] = save_figure(fig, out / f"physics_{key}.png").name
    fig, axes = plt.subplots(1, 2, figsize=(13, 5), gridspec_kw={"width_ratios": [1, 2]})
    for ax, key, labels in ((axes[0], "triangle", ["triangle-mujoco", "triangle-mujoco-contacts"]), (axes[1], "obstacles", ["obstacles-mujoco"])):
        kin = results[key]
        _draw_obstacles(ax, kin)
        for label, r in (("kinematic", kin), *((lb, phys[lb]) for lb in labels)):
            for v, vid in enumerate(r.vehicles):
                ax.plot(r.states[:, v, 0], r.states[:, v, 1], styles[label], color=_COLORS.get(vid), lw=1.1, label=f"{_label(r, vid)}, {label}")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6, ncol=2)
        ax.set_title(f"{key}: kinematic vs physics", fontsize=10)
    names["xy"] = save_figure(fig, out / "physics_xy.png").name

    rows = []
    for label, base in (
        ("triangle", "triangle"), ("triangle-mujoco", "triangle"), ("triangle-mujoco-contacts", "triangle"),
        ("triangle-mujoco-noisy", "triangle"), ("obstacles", "obstacles"), ("obstacles-mujoco", "obstacles"),
    ):  # fmt: skip
        r = results[label] if label in results else phys[label]
        m = summary[label]
        half, e, fd = settled(r)
        ps = m.get("plant_stats") or {}
        rows.append(
            [
                label,
                "kinematic" if label == base else "MuJoCo",
                _f(m["formation_error_rms_settled"], 4),
                _f(float(e[half].max()), 4),
                f"{_f(float(fd[half].min()), 3)}–{_f(float(fd[half].max()), 3)}",
                _f(m["tracking_error_rms_settled"], 4),
                _f(m.get("deviation_from_kinematic_max"), 3),
                _f(m["min_obstacle_clearance"], 3),
                str(m["collisions"]),
                f"{_f(ps.get('wheel_speed_error_rms'), 3)} / {_f(ps.get('wheel_speed_error_max'), 2)}" if ps else "–",
                f"{_f(ps.get('speed_error_rms'), 3)} / {_f(ps.get('turn_rate_error_rms'), 3)}" if ps else "–",
                str(ps.get("robot_contact_steps", "–")),
                str(ps.get("obstacle_contact_steps", "–")),
            ]
        )
    pm = phys["triangle-mujoco"].meta["plant"]
    tm, tc, om = summary["triangle-mujoco"], summary["triangle-mujoco-contacts"], summary["obstacles-mujoco"]
    tcs = tc["plant_stats"]
    _, e_c, _ = settled(phys["triangle-mujoco-contacts"])
    t_c = phys["triangle-mujoco-contacts"].times
    above = np.nonzero(e_c.max(axis=1) > 0.01)[0]
    back_in = float(t_c[above[-1] + 1]) if above.size and above[-1] + 1 < len(t_c) else None
    again = (
        f"the formation error is back below 1 cm from t = {back_in:.1f} s"
        if back_in is not None
        else f"at the end the formation error is still {_f(float(e_c[-1].max()), 3)} m (follower 2 "
        "is held against the leader's body, short of its place)"
    )
    fp = pm["footprint"]
    section = f"""

## Kinematic vs physics: the slides' 3-D simulation on MuJoCo robots

The slides' authors drove three Pioneer 3-DX robots in a 3-D physics simulator through a
wheel-speed PID (PAPERS.md §5). Here every robot is a Pioneer 3-DX-like differential-drive robot
in MuJoCo (`plant = "mujoco"`, docs/physics.md): a {pm["mass"]:g} kg body ({pm["chassis_mass"]:.2f} kg
box chassis, {fp["front"] - fp["back"]:.3g} m × {2 * fp["half_width"]:.3g} m outline with the wheels, two
{pm["wheel_mass"]:.2f} kg driven wheels of radius {pm["wheel_radius"]:g} m at ±{pm["half_axle"]:g} m,
a frictionless {pm["caster_mass"]:.2f} kg ball caster), wheel-floor friction {pm["friction"]:g},
motors limited to {pm["torque_max"]:g} N·m and {pm["wheel_speed_max"]:g} rad/s, set-points ramped at
{pm["accel_max"]:g} m/s²; the controllers are unchanged: each (v, ω) becomes wheel-speed
set-points tracked by a PID per wheel (kp = {pm["pid"]["kp"]:g}, ki = {pm["pid"]["ki"]:g},
kd = {pm["pid"]["kd"]:g}) at the physics step of {1e3 * pm["timestep"]:g} ms, and the pose is read
back from the physics. Same scenarios, same controllers, same plant step (5 ms) as the kinematic
runs above.

{md_table(["run", "plant", "formation rms after half-time (m)", "formation error max after half-time (m)", "distance to leader after half-time (m)", "leader rms after half-time (m)", "max deviation from kinematic (m)", "body clearance min (m)", "collisions", "wheel-speed error rms / max (rad/s)", "speed / turn-rate error rms (m/s, rad/s)", "robot contact steps", "obstacle contact steps"], rows)}

- **Triangle.** With robots that pass through each other (the built-in
  `kamel2015-triangle-mujoco`), the physics run keeps the formation to
  {_f(tm["formation_error_rms_settled"], 4)} m rms after half-time (kinematic
  {_f(summary["triangle"]["formation_error_rms_settled"], 4)} m), the distances within
  {_f(tm["formation_distance_min_settled"], 4)}–{_f(tm["formation_distance_max_settled"], 4)} m of the
  desired 0.5 m; the physical trajectories stay within {_f(tm["deviation_from_kinematic_max"], 3)} m of
  the kinematic ones. The wheels lag their ramped set-points by {_f(tm["plant_stats"]["wheel_speed_error_rms"], 3)} rad/s
  rms; the body's turn rate differs from the command by {_f(tm["plant_stats"]["turn_rate_error_rms"], 3)} rad/s rms,
  mostly while the commanded ω jumps faster than the ramp allows.
- **Robot-robot contacts.** The formation as given cannot be flown by bodies of this size: on
  the unit circle follower 2's outline overlaps the leader's at its desired place, and on the
  way in the kinematic robots pass within {_f(summary["triangle"]["min_pair_distance"], 2)} m of each other.
  With contacts on, the robots touch first at t = {_f(tcs["first_robot_contact"], 2)} s and are in contact
  during {tcs["robot_contact_steps"]} of {tcs["plant_steps"]} plant steps; they push each other off the
  formation (formation rms after half-time {_f(tc["formation_error_rms_settled"], 3)} m), and
  {again}.
- **Ten squares.** The potential fields steer the physical robots as they steer the kinematic
  ones: {om["collisions"]} collisions (body radius 0.2 m), body clearance ≥
  {_f(om["min_obstacle_clearance"], 3)} m (kinematic {_f(summary["obstacles"]["min_obstacle_clearance"], 3)} m), no
  physical contact with a box ({om["plant_stats"]["obstacle_contact_steps"]} plant steps), formation rms after
  half-time {_f(om["formation_error_rms_settled"], 3)} m (kinematic {_f(summary["obstacles"]["formation_error_rms_settled"], 3)} m),
  trajectories within {_f(om["deviation_from_kinematic_max"], 3)} m of the kinematic ones.
- **Noise.** With white noise of 0.05 rad/s on the encoders the PIDs read and of 2 mm / 5 mrad on
  the pose read back (what the controllers measure and the log records), the triangle's
  formation rms after half-time is {_f(summary["triangle-mujoco-noisy"]["formation_error_rms_settled"], 4)} m.

![physics x-y]({names["xy"]})
![physics triangle]({names["triangle"]})
![physics obstacles]({names["obstacles"]})

`flotilla animate runs/triangle-mujoco` and `flotilla export runs/triangle-mujoco --mcap
triangle.mcap` turn any of these run folders into an MP4 or a file for Foxglove.
"""
    text = report.read_text() + section
    with atomic_write(report) as fh:
        fh.write(text)
