"""Figures of a run. Reads a :class:`~flotilla.sim.result.Result`; never runs a simulation."""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.artist import Artist
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from flotilla.collisions import GOAL_TOLERANCE, Approach, approaches
from flotilla.metrics import formation_errors, speeds
from flotilla.pairs import ALL_PAIRS_MAX
from flotilla.sim.result import Result

#: at most this many series get their own line and legend entry; larger fleets are drawn
#: as percentile bands over the fleet and a subsample of trajectories
MAX_SERIES = 10
#: trajectories drawn for a large fleet (evenly spaced through the vehicle order, leaders first)
SUBSAMPLE = 40
#: size of every run figure, inches at :data:`RUN_DPI` (fixed pixels: 840 × 420)
RUN_SIZE = (7.0, 3.5)
RUN_DPI = 120
#: the closest-approach scan of a large fleet looks at about this many vehicle-steps (every
#: k-th log step); a small fleet's, at every pair and step
SCAN_BUDGET = 200_000
#: time marks along the paths: at most this many, at a round step (1, 2 or 5 × 10^k s)
TIME_MARKS = 6
#: times at which the chain figure shows the place error against the depth
CHAIN_TIMES = 4
#: at most this many points per time in the chain figure (deeper trees: bins of depths)
CHAIN_POINTS = 1000
#: log steps scanned for the time of the largest place error (evenly spaced)
CHAIN_SCAN = 50

#: units of the inputs and states the built-in models name
UNITS = {"v": "m/s", "a": "m/s²", "omega": "rad/s", "theta": "rad", "xi": "m/s"}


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

    drawn: list[int] = list(range(V))
    if V <= MAX_SERIES:
        for v, vid in enumerate(r.vehicles):
            line(v, label=f"vehicle {vid}{label_suffix}")
    else:
        leaders = set(r.meta.get("leaders", []))
        lead = [v for v, vid in enumerate(r.vehicles) if vid in leaders]
        is_lead = np.zeros(V, bool)
        is_lead[lead] = True
        rest = np.flatnonzero(~is_lead)
        shown = rest[subsample(rest.size)] if rest.size else rest
        for i, v in enumerate(shown.tolist()):
            kw: dict[str, object] = {"color": "C0", "lw": 0.6, "alpha": 0.6}
            if i == 0:
                kw["label"] = f"followers ({shown.size} of {rest.size} shown){label_suffix}"
            line(v, **kw)
        lead = [lead[k] for k in subsample(len(lead), MAX_SERIES)]  # spread evenly, as the followers
        n_lead = int(is_lead.sum())
        for i, v in enumerate(lead):
            line(
                v,
                color="k",
                lw=1.4,
                label=(f"leaders ({len(lead)} of {n_lead} shown){label_suffix}" if i == 0 else None),
            )
        drawn = lead + shown.tolist()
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
        _time_marks(r, ax, pos, drawn)
        _reference_places(r, ax, pos)
        _approaches(r, ax, pos)
    else:
        _reference_lines(r, ax, pos[0], drawn)
        _approaches(r, ax, pos)
    if oned:
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"{r.state_names[pos[0]]} (m)")
    else:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    legend(ax, fontsize=7)
    return fig


def _starts_and_goals(r: Result, ax: plt.Axes, pos: list[int], label_suffix: str) -> None:
    """Every vehicle's start (open circle) and, where the run has goals, its goal (cross): green
    where the vehicle ended within :data:`~flotilla.collisions.GOAL_TOLERANCE` of it, red where not."""
    first = r.states[0]
    ax.plot(first[:, pos[0]], first[:, pos[1]], "o", mfc="none", mec="0.3", ms=3, lw=0,
            label=f"starts{label_suffix}")  # fmt: skip
    goals = r.meta.get("goals")
    if goals is None:
        return
    G = np.asarray(goals, float)
    if G.ndim != 2 or G.shape[1] < 2 or G.shape[0] != len(r.vehicles):
        return
    ax.plot(G[:, 0], G[:, 1], "x", color="0.5", ms=4, lw=0, label=f"goals{label_suffix}")
    d = G.shape[1]
    end = r.states[-1][:, pos[:d]]
    arrived = np.sqrt(((end - G) ** 2).sum(axis=1)) <= GOAL_TOLERANCE
    if arrived.any():
        ax.plot(G[arrived, 0], G[arrived, 1], "x", color="C2", ms=4, lw=0,
                label=f"reached ({int(arrived.sum())} of {arrived.size})")  # fmt: skip
    if not arrived.all():
        few = G.shape[0] <= MAX_SERIES
        ax.plot(G[~arrived, 0], G[~arrived, 1], "x", color="C3", ms=7 if few else 3, mew=1.5 if few else 0.8, lw=0,
                label=f"not reached ({int((~arrived).sum())} of {arrived.size})")  # fmt: skip


def round_step(span: float, k: int = TIME_MARKS) -> float:
    """The smallest of 1, 2, 5 × 10^n (s) that puts at most ``k`` marks in ``span``."""
    if not span > 0:
        return 1.0
    raw = span / k
    e = 10.0 ** np.floor(np.log10(raw))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * e >= raw * (1 - 1e-9):
            return float(m * e)
    return float(10 * e)


def time_mark_steps(times: np.ndarray, k: int = TIME_MARKS) -> tuple[np.ndarray, float]:
    """Log-step indices at the multiples of :func:`round_step` after the start, and the step (s)."""
    if times.size < 2:
        return np.zeros(0, int), 1.0
    t0, t1 = float(times[0]), float(times[-1])
    dt = round_step(t1 - t0, k)
    marks = np.arange(t0 + dt, t1 + 1e-9, dt)
    idx = np.unique(np.clip(np.searchsorted(times, marks - 1e-9), 0, times.size - 1))
    return idx, dt


def _time_marks(r: Result, ax: plt.Axes, pos: list[int], drawn: list[int]) -> None:
    """Dots on the drawn paths at round times, the times written beside the first path."""
    idx, dt = time_mark_steps(r.times)
    if idx.size == 0 or not drawn:
        return
    P = r.states[np.ix_(idx, np.asarray(drawn, int), np.asarray(pos[:2], int))]
    ax.plot(P[:, :, 0].ravel(), P[:, :, 1].ravel(), ".", color="k", ms=2.5, lw=0,
            label=f"every {dt:g} s")  # fmt: skip
    span = float(np.ptp(r.states[:, drawn][:, :, pos[:2]].reshape(-1, 2), axis=0).max()) or 1.0
    last = np.full(2, np.inf)
    for k, step in enumerate(idx.tolist()):  # a label only where the path moved (not at a goal)
        if np.linalg.norm(P[k, 0] - last) < 0.04 * span:
            continue
        last = P[k, 0]
        ax.annotate(f"{r.times[step]:g} s", (P[k, 0, 0], P[k, 0, 1]), fontsize=6, color="0.25",
                    xytext=(3, 3), textcoords="offset points")  # fmt: skip


def reference_positions(r: Result, step: int = -1) -> np.ndarray:
    """Where each vehicle should be at a log step: its position less its error, shape (V, d).

    A leader's error is its tracking error, a follower's its formation error against its
    leader's true position, so this is the leader's reference and the follower's place
    beside its leader (:class:`~flotilla.sim.result.Result`).
    """
    pos = list(r.position_indices)
    return np.asarray(r.states[step][:, pos] - r.errors[step][:, pos])


def _reference_places(r: Result, ax: plt.Axes, pos: list[int]) -> None:
    """The reference places at the end (plus signs), where they differ from the goals."""
    if r.meta.get("goals") is not None or not len(r.times):
        return
    ref = reference_positions(r)
    ax.plot(ref[:, 0], ref[:, 1], "+", color="C3", ms=6 if len(r.vehicles) <= MAX_SERIES else 3, lw=0,
            label=f"reference places at {r.times[-1]:g} s")  # fmt: skip


def _reference_lines(r: Result, ax: plt.Axes, p: int, drawn: list[int]) -> None:
    """1-D: each drawn vehicle's reference (position less error) over time, dotted."""
    ref = r.states[:, drawn, p] - r.errors[:, drawn, p]
    for k in range(len(drawn)):
        ax.plot(r.times, ref[:, k], ":", color="0.4", lw=0.8, label="references" if k == 0 else None)


def _approaches(r: Result, ax: plt.Axes, pos: list[int]) -> None:
    """The closest approach (a circle around the pair) and every contact's first step (red X)."""
    radii = r.meta.get("radii")
    T, V = len(r.times), len(r.vehicles)
    if radii is None or V < 2 or T == 0:
        return
    stride = 1 if V <= ALL_PAIRS_MAX else max(1, int(np.ceil(T * V / SCAN_BUDGET)))
    P = r.states[:, :, pos]
    closest, contacts = approaches(P, np.asarray(radii, float), stride)
    if closest is None:
        return
    seen = "" if stride == 1 else f", every {stride}th log step"

    def where(a: Approach) -> tuple[float, float]:  # the pair's midpoint (top view), or (t, x) in 1-D
        m = 0.5 * (P[a.step, a.i] + P[a.step, a.j])
        return (float(r.times[a.step]), float(m[0])) if len(pos) == 1 else (float(m[0]), float(m[1]))

    ax.plot(*where(closest), "o", mfc="none", mec="m", ms=9, mew=1.2, lw=0,
            label=f"closest: clearance {closest.clearance:.3g} m at {r.times[closest.step]:g} s{seen}")  # fmt: skip
    if contacts:
        C = np.array([where(c) for c in contacts])
        ax.plot(C[:, 0], C[:, 1], "X", color="r", ms=7, lw=0, label=f"contacts ({len(contacts)} pairs{seen})")


def legend(ax: plt.Axes, **kw: Any) -> None:
    """The axes' legend with each label once (the first artist that has it)."""
    handles, labels = ax.get_legend_handles_labels()
    seen: dict[str, Artist] = {}
    for h, lab in zip(handles, labels, strict=True):
        seen.setdefault(lab, h)
    if seen:
        ax.legend(list(seen.values()), list(seen.keys()), **kw)


def unit(name: str) -> str:
    """The unit of a state or input the built-in models name (``ax`` → m/s², ``vy`` → m/s); '' if unknown."""
    for key in (name, name.rstrip("xyz") if len(name) > 1 else name, name.split("_")[0]):
        if key in UNITS:
            return UNITS[key]
    return ""


def _with_unit(name: str) -> str:
    u = unit(name)
    return f"{name} ({u})" if u else name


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
    legend(ax, fontsize=8)
    return fig


def inputs(r: Result) -> Figure:
    """Applied inputs over time, with units (more than :data:`MAX_SERIES` series: bands over the
    fleet) and the bound ±u_max where the controller keeps one."""
    fig, ax = _figure()
    V, m = len(r.vehicles), len(r.input_names)
    if V * m <= MAX_SERIES:
        for v, vid in enumerate(r.vehicles):
            for i, name in enumerate(r.input_names):
                ax.step(r.times, r.inputs[:, v, i], where="post", label=f"{vid}: {_with_unit(name)}")
    else:
        for i, name in enumerate(r.input_names[:2]):
            bands(ax, r.times, r.inputs[:, :, i], _with_unit(name), color=f"C{i}", step=True)
    u_max = r.meta.get("u_max")
    if u_max is not None:  # the bound every input component keeps
        for sign in (1.0, -1.0):
            ax.axhline(sign * u_max, color="k", ls="--", lw=0.8, label=f"±u_max = {u_max:g}" if sign > 0 else None)
    units = {unit(n) for n in r.input_names}
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"input ({units.pop()})" if len(units) == 1 and "" not in units else "input")
    ax.grid(True, alpha=0.3)
    legend(ax, fontsize=7, ncol=2)
    return fig


def speed(r: Result) -> Figure | None:
    """Every vehicle's speed ‖v‖ over time (bands above :data:`MAX_SERIES`) and ``v_max``.

    None where the model has no velocity (and its input is not one).
    """
    S = speeds(r)
    if S.shape[1] == 0:
        return None
    fig, ax = _figure()
    if S.shape[1] <= MAX_SERIES:
        for v, vid in enumerate(r.vehicles):
            ax.plot(r.times, S[:, v], lw=1.0, label=f"vehicle {vid}")
    else:
        bands(ax, r.times, S, f"{S.shape[1]} vehicles")
    v_max = r.meta.get("v_max")
    if v_max is not None:
        ax.axhline(v_max, color="k", ls="--", lw=0.8, label=f"v_max = {v_max:g} m/s")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("speed (m/s)")
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    legend(ax, fontsize=7, ncol=2)
    return fig


def _place_errors_by_depth(r: Result, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Followers, their depths and their place errors at ``steps``, by pointer jumping.

    The place error of :func:`~flotilla.formation_metrics.place_errors` (the link errors
    summed along the path to the root leader, the root's own error left out) and the depth
    of :func:`~flotilla.formation_metrics.tree_order`, in ``O(V log depth)`` array steps
    instead of a Python step per vehicle (a chain of 100,000 is 17 steps); the sums are
    associated differently, so they may differ from the metric's in the last bits.

    Returns
    -------
    followers : ndarray of int, shape (F,)
        Vehicle indices, in the order of ``meta["pairs"]``.
    depth : ndarray of int, shape (F,)
    errors : ndarray, shape (len(steps), F)
    """
    index = {v: k for k, v in enumerate(r.vehicles)}
    V = len(r.vehicles)
    pairs = [(index[f], index.get(j, -1)) for f, j in r.meta.get("pairs", []) if f in index]
    fol = np.array([f for f, _ in pairs], dtype=np.intp)
    nxt = np.full(V, -1, dtype=np.intp)
    rank = np.zeros(V, dtype=np.int64)
    pos = list(r.position_indices)
    val = np.zeros((len(steps), V, len(pos)))
    if fol.size:
        nxt[fol] = [j for _, j in pairs]
        rank[fol] = 1
        val[:, fol] = r.errors[np.ix_(steps, fol, np.asarray(pos, int))]
    for _ in range(max(1, V).bit_length() + 1):  # a tree of V vehicles is at most V deep
        if not (nxt >= 0).any():
            break
        # every vehicle adds what its current ancestor holds, then jumps twice as far
        has = nxt >= 0
        up = nxt[has]
        rank[has] += rank[up]
        val[:, has] += val[:, up]
        nxt[has] = nxt[up]
    return fol, rank[fol], np.sqrt((val[:, fol] ** 2).sum(axis=2))


def chain(r: Result, times: int = CHAIN_TIMES) -> Figure | None:
    """Place error against depth in the formation's tree at a few times: the picture of string stability.

    A follower's place error is its distance from its place relative to its root leader
    (:func:`~flotilla.formation_metrics.place_errors`); its depth, the links from it to
    the root. At each shown time (evenly through the run, and the time of the largest
    place error), the largest and the median over the followers at each depth. None with
    fewer than two depths.
    """
    T = len(r.times)
    if not r.meta.get("pairs") or T < 2:
        return None
    scan = np.unique(np.linspace(0, T - 1, min(T, CHAIN_SCAN)).round().astype(int))  # for the peak
    shown = np.linspace(T // times, T - 1, times).round().astype(int)
    steps_all = np.unique(np.r_[scan, shown])
    fol, D, E_all = _place_errors_by_depth(r, steps_all)
    if fol.size == 0 or np.unique(D).size < 2:
        return None
    peak = int(steps_all[E_all.max(axis=1).argmax()])
    steps = sorted({*shown.tolist(), peak})
    E = E_all[np.searchsorted(steps_all, steps)]
    # followers sorted by depth; depths binned so that at most CHAIN_POINTS points are drawn
    by_depth = np.argsort(D, kind="stable")
    Ds = D[by_depth]
    width = max(1, int(np.ceil((Ds[-1] - Ds[0] + 1) / CHAIN_POINTS)))
    bins = (Ds - Ds[0]) // width
    first = np.flatnonzero(np.r_[True, bins[1:] != bins[:-1]])  # where each bin's followers begin
    x = Ds[first] if width == 1 else Ds[0] + bins[first] * width + 0.5 * (width - 1)
    many = bool((np.diff(np.r_[first, Ds.size]) > 1).any())
    small = x.size <= 50
    fig, ax = _figure()
    for c, k in enumerate(steps):
        Ek = E[c, by_depth]
        top = np.maximum.reduceat(Ek, first)
        ax.plot(x, top, ".-", color=f"C{c}", ms=4 if small else 1.5, lw=1.0 if small else 0.5,
                label=f"t = {r.times[k]:.3g} s" + (" (max)" if many else ""))  # fmt: skip
        if many:  # each bin's median: its values sorted within the bin, the middle one(s)
            vals = Ek[np.lexsort((Ek, bins))]
            count = np.diff(np.r_[first, Ek.size])
            med = 0.5 * (vals[first + (count - 1) // 2] + vals[first + count // 2])
            ax.plot(x, med, ":", color=f"C{c}", lw=0.9, label="medians, dotted" if c == 0 else None)
    if width > 1:
        ax.set_title(f"each point: the followers of {width} consecutive depths", fontsize=8)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("depth in the formation (links from the root leader)")
    ax.set_ylabel("place error (m)")
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    legend(ax, fontsize=7, ncol=2)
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
    legend(ax, fontsize=8)
    return fig


def run_figures(r: Result, directory: str | Path) -> list[Path]:
    """The standard figures of ``flotilla run``, each 840 × 420 px; returns the written paths.

    ``positions``, ``formation_error``, ``inputs`` and ``cost`` always; ``speed`` where the
    model has a velocity, ``chain`` where the formation's tree has two depths or more.
    """
    d = Path(directory)
    out = [
        save_figure(positions(r), d / "positions.png", RUN_DPI, fixed=True),
        save_figure(formation_error(r), d / "formation_error.png", RUN_DPI, fixed=True),
        save_figure(inputs(r), d / "inputs.png", RUN_DPI, fixed=True),
        save_figure(costs(r), d / "cost.png", RUN_DPI, fixed=True),
    ]
    for name, fig in (("speed", speed(r)), ("chain", chain(r))):
        if fig is not None:
            out.append(save_figure(fig, d / f"{name}.png", RUN_DPI, fixed=True))
    return out
