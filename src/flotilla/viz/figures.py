"""Figures of a run. Reads a :class:`~flotilla.sim.result.Result`; never runs a simulation."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from flotilla.metrics import formation_errors
from flotilla.sim.result import Result


def save_figure(fig: Figure, path: str | Path, dpi: int = 120) -> Path:
    """Save ``fig`` as PNG under a temporary name, then rename (never a half-written file)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".png", dir=p.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight")
        os.replace(tmp, p)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
        plt.close(fig)
    return p


def positions(
    r: Result, ax: plt.Axes | None = None, style: str = "-", label_suffix: str = ""
) -> Figure:
    """Positions against time (1-D) or the x-y paths (2-D and 3-D, top view)."""
    fig = ax.figure if ax is not None else plt.figure(figsize=(7, 4))
    ax = ax or fig.add_subplot()
    pos = list(r.position_indices)
    for v, vid in enumerate(r.vehicles):
        if len(pos) == 1:
            ax.plot(r.times, r.states[:, v, pos[0]], style, label=f"vehicle {vid}{label_suffix}")
        else:
            ax.plot(
                r.states[:, v, pos[0]],
                r.states[:, v, pos[1]],
                style,
                label=f"vehicle {vid}{label_suffix}",
            )
    if len(pos) == 1:
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"{r.state_names[pos[0]]} (m)")
    else:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return fig  # type: ignore[return-value]


def formation_error(r: Result) -> Figure:
    """‖actual − desired relative position‖ of each leader-follower pair over time."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    pairs = r.meta.get("pairs", [])
    if pairs:
        fe = formation_errors(r)
        for k, (f, j) in enumerate(pairs):
            ax.plot(r.times, fe[:, k], label=f"{f}–{j}")
    else:  # no leader-follower pairs (e.g. consensus): each vehicle's own position error
        pos = list(r.position_indices)
        for v, vid in enumerate(r.vehicles):
            ax.plot(r.times, np.sqrt((r.errors[:, v, pos] ** 2).sum(axis=1)), label=vid)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("formation error (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def inputs(r: Result) -> Figure:
    """Applied inputs over time."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for v, vid in enumerate(r.vehicles):
        for i, name in enumerate(r.input_names):
            ax.step(r.times, r.inputs[:, v, i], where="post", label=f"{vid}: {name}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("input")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    return fig


def costs(r: Result) -> Figure:
    """Optimal cost J* of each controller, and their sum, at each update."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for c, vs in enumerate(r.controllers):
        ax.plot(r.update_times, r.costs[:, c], ".-", ms=3, label="J* " + "+".join(vs))
    if len(r.controllers) > 1:
        ax.plot(r.update_times, np.nansum(r.costs, axis=1), "k-", lw=1.5, label="Σ J*")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("optimal cost")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def run_figures(r: Result, directory: str | Path) -> list[Path]:
    """The standard figures of ``flotilla run``; returns the written paths."""
    d = Path(directory)
    return [
        save_figure(positions(r), d / "positions.png"),
        save_figure(formation_error(r), d / "formation_error.png"),
        save_figure(inputs(r), d / "inputs.png"),
        save_figure(costs(r), d / "cost.png"),
    ]
