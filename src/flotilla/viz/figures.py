"""Figures of a run. Reads a :class:`~flotilla.sim.result.Result`; never runs a simulation."""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from flotilla.metrics import formation_errors
from flotilla.sim.result import Result

#: at most this many series get their own line and legend entry; larger fleets are drawn
#: as percentile bands over the fleet and a subsample of trajectories
MAX_SERIES = 10
#: trajectories drawn for a large fleet (evenly spaced through the vehicle order, leaders first)
SUBSAMPLE = 40
#: size of every run figure, inches at :data:`RUN_DPI` (fixed pixels: 840 × 420)
RUN_SIZE = (7.0, 3.5)
RUN_DPI = 120


def save_figure(fig: Figure, path: str | Path, dpi: int = 120, fixed: bool = False) -> Path:
    """Save ``fig`` as PNG under a temporary name, then rename (never a half-written file).

    ``fixed=True`` keeps the figure's own pixel size (no tight bounding box), so that a
    figure's size does not depend on its contents.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".png", dir=p.parent)
    os.close(fd)
    try:
        if fixed:
            fig.savefig(tmp, dpi=dpi)
        else:
            fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
        os.replace(tmp, p)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
        plt.close(fig)
    return p


def subsample(n: int, k: int = SUBSAMPLE) -> np.ndarray:
    """``min(n, k)`` indices spread evenly over ``range(n)``, first and last included."""
    if n <= k:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, k).round().astype(int))


def bands(
    ax: plt.Axes, t: np.ndarray, Y: np.ndarray, label: str, color: str = "C0", step: bool = False
) -> None:
    """Percentile bands of ``Y`` (T, M) over its M series: 5-95 %, 25-75 %, median and max.

    Four legend entries; NaN series (e.g. idle controllers) are ignored.
    """
    if not np.isnan(Y).any():  # nanpercentile is several times slower
        q = np.percentile(Y, [5, 25, 50, 75, 95], axis=1)
        top = Y.max(axis=1)
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows
            q = np.nanpercentile(Y, [5, 25, 50, 75, 95], axis=1)
            top = np.nanmax(Y, axis=1)
    kw = {"step": "post"} if step else {}
    ax.fill_between(t, q[0], q[4], color=color, alpha=0.18, lw=0, label=f"{label}: 5–95 %", **kw)  # type: ignore[arg-type]
    ax.fill_between(t, q[1], q[3], color=color, alpha=0.35, lw=0, label=f"{label}: 25–75 %", **kw)  # type: ignore[arg-type]
    if step:
        ax.step(t, q[2], where="post", color=color, lw=1.2, label=f"{label}: median")
        ax.step(t, top, where="post", color=color, lw=0.8, ls="--", label=f"{label}: max")
    else:
        ax.plot(t, q[2], color=color, lw=1.2, label=f"{label}: median")
        ax.plot(t, top, color=color, lw=0.8, ls="--", label=f"{label}: max")


def _figure(ax: plt.Axes | None = None) -> tuple[Figure, plt.Axes]:
    if ax is not None:
        return ax.figure, ax  # type: ignore[return-value]
    fig = plt.figure(figsize=RUN_SIZE, layout="constrained")
    return fig, fig.add_subplot()


def positions(
    r: Result, ax: plt.Axes | None = None, style: str = "-", label_suffix: str = ""
) -> Figure:
    """Positions against time (1-D) or the x-y paths (2-D and 3-D, top view).

    Up to :data:`MAX_SERIES` vehicles, one labelled line each; a larger fleet: the
    leaders and an even subsample of the followers (:data:`SUBSAMPLE`), unlabelled, and
    (2-D, 3-D) the whole fleet's positions at the end as points.
    """
    fig, ax = _figure(ax)
    pos = list(r.position_indices)
    V = len(r.vehicles)
    oned = len(pos) == 1

    def line(v: int, **kw: object) -> None:
        if oned:
            ax.plot(r.times, r.states[:, v, pos[0]], style, **kw)  # type: ignore[arg-type]
        else:
            ax.plot(r.states[:, v, pos[0]], r.states[:, v, pos[1]], style, **kw)  # type: ignore[arg-type]

    if V <= MAX_SERIES:
        for v, vid in enumerate(r.vehicles):
            line(v, label=f"vehicle {vid}{label_suffix}")
    else:
        leaders = set(r.meta.get("leaders", []))
        lead = [v for v, vid in enumerate(r.vehicles) if vid in leaders]
        rest = np.array([v for v in range(V) if v not in set(lead)], dtype=int)
        shown = rest[subsample(rest.size)] if rest.size else rest
        for i, v in enumerate(shown.tolist()):
            kw: dict[str, object] = {"color": "C0", "lw": 0.6, "alpha": 0.6}
            if i == 0:
                kw["label"] = f"followers ({shown.size} of {rest.size} shown){label_suffix}"
            line(v, **kw)
        for i, v in enumerate(lead[:MAX_SERIES]):
            line(
                v,
                color="k",
                lw=1.4,
                label=(f"leaders ({min(len(lead), MAX_SERIES)} of {len(lead)} shown){label_suffix}" if i == 0 else None),
            )
        if not oned:  # the whole fleet at the end, as points
            last = r.states[-1]
            ax.plot(
                last[:, pos[0]],
                last[:, pos[1]],
                ".",
                color="C1",
                ms=1,
                label="all vehicles at the end",
            )
    if not oned:
        _starts_and_goals(r, ax, pos, label_suffix)
    if oned:
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"{r.state_names[pos[0]]} (m)")
    else:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def _starts_and_goals(r: Result, ax: plt.Axes, pos: list[int], label_suffix: str) -> None:
    """Every vehicle's start (open circle) and, where the run has goals, its goal (cross), top view."""
    first = r.states[0]
    ax.plot(first[:, pos[0]], first[:, pos[1]], "o", mfc="none", mec="0.3", ms=3, lw=0,
            label=f"starts{label_suffix}")  # fmt: skip
    goals = r.meta.get("goals")
    if goals is not None:
        G = np.asarray(goals, float)
        if G.ndim == 2 and G.shape[1] >= 2:
            ax.plot(G[:, 0], G[:, 1], "x", color="C3", ms=4, lw=0, label=f"goals{label_suffix}")


def formation_error(r: Result) -> Figure:
    """‖actual − desired relative position‖ of each leader-follower pair over time.

    More than :data:`MAX_SERIES` pairs: percentile bands over the fleet.
    """
    fig, ax = _figure()
    pairs = r.meta.get("pairs", [])
    if pairs:
        fe = formation_errors(r)
        labels = [f"{f}–{j}" for f, j in pairs]
    else:  # no leader-follower pairs (e.g. consensus): each vehicle's own position error
        pos = list(r.position_indices)
        fe = np.sqrt((r.errors[:, :, pos] ** 2).sum(axis=2))
        labels = list(r.vehicles)
    if fe.shape[1] <= MAX_SERIES:
        for k, lab in enumerate(labels):
            ax.plot(r.times, fe[:, k], label=lab)
    else:
        bands(ax, r.times, fe, f"{fe.shape[1]} {'pairs' if pairs else 'vehicles'}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("formation error (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def inputs(r: Result) -> Figure:
    """Applied inputs over time (more than :data:`MAX_SERIES` series: bands over the fleet)."""
    fig, ax = _figure()
    V, m = len(r.vehicles), len(r.input_names)
    if V * m <= MAX_SERIES:
        for v, vid in enumerate(r.vehicles):
            for i, name in enumerate(r.input_names):
                ax.step(r.times, r.inputs[:, v, i], where="post", label=f"{vid}: {name}")
        ax.legend(fontsize=8, ncol=2)
    else:
        for i, name in enumerate(r.input_names[:2]):
            bands(ax, r.times, r.inputs[:, :, i], name, color=f"C{i}", step=True)
        ax.legend(fontsize=7, ncol=2 if m > 1 else 1)
    u_max = r.meta.get("u_max")
    if u_max is not None:  # the bound every input component keeps
        for sign in (1.0, -1.0):
            ax.axhline(sign * u_max, color="k", ls="--", lw=0.8, label="±u_max" if sign > 0 else None)
        ax.legend(fontsize=7, ncol=2)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("input")
    ax.grid(True, alpha=0.3)
    return fig


def _controller_label(vs: tuple[str, ...] | list[str]) -> str:
    if len(vs) <= 3:
        return "+".join(vs)
    return f"{vs[0]}+…+{vs[-1]} ({len(vs)} vehicles)"


def costs(r: Result) -> Figure:
    """Optimal cost J* of each controller, and their sum, at each update.

    More than :data:`MAX_SERIES` controllers: percentile bands over the controllers.
    """
    fig, ax = _figure()
    C = len(r.controllers)
    if C <= MAX_SERIES - 1:
        for c, vs in enumerate(r.controllers):
            ax.plot(r.update_times, r.costs[:, c], ".-", ms=3, label="J* " + _controller_label(vs))
    else:
        bands(ax, r.update_times, r.costs, f"J* of {C} controllers")
    if C > 1:
        ax.plot(r.update_times, np.nansum(r.costs, axis=1), "k-", lw=1.5, label="Σ J*")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("optimal cost")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def run_figures(r: Result, directory: str | Path) -> list[Path]:
    """The standard figures of ``flotilla run``, each 840 × 420 px; returns the written paths."""
    d = Path(directory)
    return [
        save_figure(positions(r), d / "positions.png", RUN_DPI, fixed=True),
        save_figure(formation_error(r), d / "formation_error.png", RUN_DPI, fixed=True),
        save_figure(inputs(r), d / "inputs.png", RUN_DPI, fixed=True),
        save_figure(costs(r), d / "cost.png", RUN_DPI, fixed=True),
    ]
