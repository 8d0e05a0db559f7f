"""Top-down animations of a saved run (``flotilla animate RUN_DIR``).

Each frame shows the vehicles (oriented shapes: darts for a heading or a velocity,
the robot's outline for a physics run, discs otherwise), the formation links
(``meta["pairs"]``), the obstacles (``meta`` or the run's ``scenario.toml``), each
vehicle's predicted horizon and a time stamp, over the faint paths of the whole run.

The predicted horizon is the vehicle's planned inputs of the last update
(``Result.plans``) integrated from its state at that update with the vehicle model
(known from the run's state and input names; for another model the horizon is
left out). A 1-D run is drawn with one lane per vehicle. Everything
comes from :meth:`~flotilla.sim.result.Result.load` and the run folder: nothing is
simulated.

MP4 goes through the ffmpeg binary of the ``imageio-ffmpeg`` wheel; without it the
animation is written as a GIF (Pillow) next to the requested file.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flotilla.errors import FlotillaError
from flotilla.fsio import publish
from flotilla.models.base import Array, LinearModel, VehicleModel
from flotilla.models.discretize import rk4_step
from flotilla.models.integrators import DoubleIntegrator, SingleIntegrator
from flotilla.models.unicycle import Unicycle
from flotilla.sim.result import Result

#: default frame size, pixels (both multiples of 16, as H.264 likes them)
WIDTH, HEIGHT = 960, 720
#: a GIF keeps every frame in memory: at most this many unless told otherwise
GIF_MAX_FRAMES = 300


@dataclass(frozen=True)
class Scene:
    """What the frames of an animation show, precomputed from a run.

    Attributes
    ----------
    times : ndarray, shape (F,)
        Frame times, s.
    positions : ndarray, shape (F, V, 2)
        Drawn positions, m (for a 1-D run: x and the vehicle's lane).
    headings : ndarray, shape (F, V), or None
        Drawn orientation, rad (heading state, else the direction of motion); None: discs.
    predictions : ndarray, shape (F, V, N + 1, 2), or None
        Each vehicle's predicted positions over its horizon from the last update.
    paths : ndarray, shape (T, V, 2)
        The whole run's positions (faint background).
    vehicles : tuple of str
    pairs : list of (int, int)
        Formation links (follower, leader) as vehicle indices.
    obstacles : list of dict
        ``{"shape": "circle", "center", "radius"}`` or ``{"shape": "box", "center", "size"}``.
    target : ndarray, shape (F, 2), or None
        A moving target (the consensus family).
    outline : ndarray, shape (P, 2)
        The vehicle's shape in its own frame (x forward), m.
    extent : tuple of float
        ``(xmin, xmax, ymin, ymax)`` of the view, m.
    one_d : bool
    title : str
    speed : float
        Simulated seconds per second of animation.
    """

    times: Array
    positions: Array
    headings: Array | None
    predictions: Array | None
    paths: Array
    vehicles: tuple[str, ...]
    pairs: list[tuple[int, int]]
    obstacles: list[dict[str, Any]]
    target: Array | None
    outline: Array
    extent: tuple[float, float, float, float]
    one_d: bool
    title: str
    speed: float


# -- reading a run ------------------------------------------------------------------------
def run_model(r: Result) -> VehicleModel | None:
    """The vehicle model of a run, known from its state and input names.

    Unicycles ``(x, y, θ)`` driven by ``(v, ω)``, and single and double
    integrators in 1–3 dimensions; None for anything else (the horizons are then
    left out).

    Examples
    --------
    >>> import numpy as np
    >>> from flotilla.models.integrators import DoubleIntegrator
    >>> m = DoubleIntegrator(2)
    >>> r = Result((), m.state_names, m.input_names, m.position_indices, m.velocity_indices,
    ...            (), *(np.zeros(0),) * 14)
    >>> type(run_model(r)).__name__
    'DoubleIntegrator'
    """
    return model_from_names(r.state_names, r.input_names)


def model_from_names(state_names: Sequence[str], input_names: Sequence[str]) -> VehicleModel | None:
    """The vehicle model with these state and input names (see :func:`run_model`), or None."""

    states, inputs = tuple(state_names), tuple(input_names)
    if states == Unicycle.state_names and inputs == Unicycle.input_names:
        return Unicycle()
    for d in (1, 2, 3):
        for cls in (SingleIntegrator, DoubleIntegrator):
            m = cls(d)
            if m.state_names == states and m.input_names == inputs:
                return m
    return None


def run_obstacles(r: Result, directory: str | Path | None = None) -> list[dict[str, Any]]:
    """The obstacles of a run: from ``meta`` (wheeled, consensus) or its ``scenario.toml``.

    Returns
    -------
    list of dict
        ``{"shape": "circle", "center", "radius"}`` or ``{"shape": "box", "center", "size"}``.
    """
    obs = obstacles_from_meta(r.meta)
    if obs:
        return obs
    f = None if directory is None else Path(directory) / "scenario.toml"
    if f is None or not f.is_file():
        return []
    import tomllib

    try:
        raw = tomllib.loads(f.read_text()).get("obstacles", [])
    except (OSError, tomllib.TOMLDecodeError):
        return []
    out = []
    for o in raw if isinstance(raw, list) else []:
        if isinstance(o, dict) and o.get("shape") in ("circle", "box") and "center" in o:
            if ("radius" in o) if o["shape"] == "circle" else ("size" in o):
                out.append(dict(o))
    return out


def obstacles_from_meta(meta: dict[str, Any]) -> list[dict[str, Any]]:
    """The obstacles a run's ``meta`` names (wheeled and consensus families), else none."""
    obs = meta.get("obstacles")
    if obs:
        return [dict(o) for o in obs]
    cons = meta.get("consensus")
    if isinstance(cons, dict) and cons.get("obstacles"):
        return [
            {"shape": "circle", "center": o["center"], "radius": o["radius"]}
            for o in cons["obstacles"]
        ]
    return []


def predicted_states(r: Result, model: VehicleModel) -> Array | None:
    """Each vehicle's plan at each update, integrated from its state at that update.

    Inputs are held for one update period each (exact ZOH for linear models, RK4
    with 4 substeps otherwise).

    Returns
    -------
    ndarray, shape (K, V, N + 1, n_x), or None
        None when the run has no plans or they do not fit the model.
    """
    K, _, N, m = r.plans.shape if r.plans.ndim == 4 else (0, 0, 0, 0)
    if K == 0 or N == 0 or m != model.n_u or r.states.shape[2] != model.n_x:
        return None
    dt = float(r.meta.get("update_period", r.update_times[1] - r.update_times[0] if K > 1 else 0))
    if not dt > 0:
        return None
    rows = np.clip(np.searchsorted(r.times, r.update_times[:K] - 1e-9), 0, len(r.times) - 1)
    return integrate_plans(model, r.states[rows].astype(float), r.plans[:K], dt)


def integrate_plans(
    model: VehicleModel,
    x: Array,
    plans: Array,
    dt: float,
    discrete: tuple[Array, Array] | None = None,
) -> Array:
    """States ``x`` (..., n_x) driven by planned inputs ``plans`` (..., N, n_u), each held ``dt``.

    Exact ZOH for linear models (``discrete``: their ``model.discretize(dt)``, if known),
    RK4 with 4 substeps otherwise.

    Returns
    -------
    ndarray, shape (..., N + 1, n_x)
        The states at the N + 1 update times of the horizon (the first is ``x``).
    """
    N = plans.shape[-2]
    x = np.asarray(x, float)
    out = np.empty((*x.shape[:-1], N + 1, model.n_x))
    out[..., 0, :] = x
    if isinstance(model, LinearModel):
        Ad, Bd = discrete if discrete is not None else model.discretize(dt)
        for j in range(N):
            x = x @ Ad.T + plans[..., j, :] @ Bd.T
            out[..., j + 1, :] = x
    else:
        for j in range(N):
            x = rk4_step(model.f, x, np.asarray(plans[..., j, :], float), dt, 4)
            out[..., j + 1, :] = x
    return out


def frame_rows(
    times: Array, fps: float, speed: float, max_frames: int
) -> tuple[NDArray[np.intp], float]:
    """Rows of ``times`` to draw: one every ``speed / fps`` simulated seconds.

    When that makes more than ``max_frames`` frames, ``speed`` is raised so it does
    not. The last row is always drawn.

    Returns
    -------
    rows : ndarray of int, shape (F,)
    speed : float
        The speed used (simulated seconds per second of animation).

    Examples
    --------
    >>> import numpy as np
    >>> rows, s = frame_rows(np.linspace(0.0, 10.0, 1001), 10.0, 1.0, 1000)
    >>> len(rows), s, int(rows[-1])
    (101, 1.0, 1000)
    >>> rows, s = frame_rows(np.linspace(0.0, 10.0, 1001), 10.0, 1.0, 21)
    >>> len(rows), s
    (21, 5.0)
    """
    t0, t1 = float(times[0]), float(times[-1])
    span = t1 - t0
    max_frames = max(int(max_frames), 2)
    if span <= 0:
        return np.array([len(times) - 1]), speed
    speed = max(speed, span * fps / (max_frames - 1))
    n = int(math.floor(span * fps / speed + 1e-9)) + 1
    want = t0 + np.arange(n) * speed / fps
    if want[-1] < t1 - 1e-9:
        want = np.append(want, t1)
    rows = np.clip(np.searchsorted(times, want - 1e-9), 0, len(times) - 1)
    return rows, speed


def _outline(r: Result, size: float, oriented: bool) -> Array:
    fp = r.meta.get("plant", {}).get("footprint") if isinstance(r.meta.get("plant"), dict) else None
    if oriented and fp:
        b, f, w = float(fp["back"]), float(fp["front"]), float(fp["half_width"])
        return np.array([[b, -w], [f, -w], [f + 0.35 * w, 0.0], [f, w], [b, w]])
    if oriented:
        return size * np.array([[1.0, 0.0], [-0.7, 0.6], [-0.35, 0.0], [-0.7, -0.6]])
    a = np.linspace(0, 2 * np.pi, 13)[:-1]
    return 0.6 * size * np.column_stack([np.cos(a), np.sin(a)])


def make_scene(
    r: Result,
    model: VehicleModel | None = None,
    obstacles: list[dict[str, Any]] | None = None,
    fps: float = 20.0,
    speed: float = 1.0,
    max_frames: int = 1000,
    rows: NDArray[np.intp] | None = None,
) -> Scene:
    """Everything the frames need, from a run (and its model for the horizons).

    Parameters
    ----------
    r : Result
    model : VehicleModel, optional
        For the predicted horizons (left out without it).
    obstacles : list of dict, optional
        As :func:`run_obstacles` gives them (default: none).
    fps : float
        Frames per second of the animation.
    speed : float
        Simulated seconds per second of animation (raised to keep ``max_frames``).
    max_frames : int
    rows : ndarray of int, optional
        Draw these log rows instead (e.g. one, for a still frame).
    """
    if rows is None:
        rows, speed = frame_rows(r.times, fps, speed, max_frames)
    pos_idx = list(r.position_indices)
    V = len(r.vehicles)
    one_d = len(pos_idx) == 1

    def planar(states: Array) -> Array:
        """(..., V, [N + 1,] n_x) -> (..., 2); in 1-D the lane is the vehicle's index (axis 1)."""
        if one_d:
            lanes = np.arange(V, dtype=float).reshape((1, V) + (1,) * (states.ndim - 3))
            lane = np.broadcast_to(lanes, states.shape[:-1])
            return np.stack([states[..., pos_idx[0]], lane], axis=-1)
        return states[..., pos_idx[:2]]

    paths = planar(r.states)
    positions = paths[rows]
    headings: Array | None = None
    if "theta" in r.state_names:
        headings = r.states[rows][:, :, r.state_names.index("theta")]
    elif not one_d and len(r.velocity_indices) >= 2:
        vel = r.states[rows][:, :, list(r.velocity_indices[:2])]
        headings = np.arctan2(vel[..., 1], vel[..., 0])
        still = np.hypot(vel[..., 0], vel[..., 1]) < 1e-6
        if still.all():
            headings = None
    elif not one_d and len(r.input_names) >= 2 and r.velocity_indices == ():
        # single integrators: the input is the velocity
        u = r.inputs[rows][:, :, :2]
        if np.abs(u).max() > 0:
            headings = np.arctan2(u[..., 1], u[..., 0])
    predictions: Array | None = None
    if model is not None:
        pred = predicted_states(r, model)
        if pred is not None:
            k = np.searchsorted(r.update_times, r.times[rows] + 1e-9) - 1
            k = np.clip(k, 0, pred.shape[0] - 1)
            predictions = planar(pred[k])
    obstacles = list(obstacles or []) if not one_d else []
    target = None
    cons = r.meta.get("consensus")
    if isinstance(cons, dict) and isinstance(cons.get("target"), dict):
        p0 = np.asarray(cons["target"]["position"], float)
        v0 = np.asarray(cons["target"].get("velocity", [0.0, 0.0]), float)
        target = p0[None, :] + r.times[rows][:, None] * v0[None, :]
    index = {v: k for k, v in enumerate(r.vehicles)}
    pairs = [
        (index[str(f)], index[str(j)])
        for f, j in r.meta.get("pairs", [])
        if str(f) in index and str(j) in index
    ]
    # the view: every position, prediction, obstacle and target
    pts = [paths.reshape(-1, 2)]
    if predictions is not None:
        pts.append(predictions.reshape(-1, 2))
    if target is not None:
        pts.append(target)
    for ob in obstacles:
        c = np.asarray(ob["center"], float)
        h = (
            np.array([ob["radius"], ob["radius"]], float)
            if ob["shape"] == "circle"
            else 0.5 * np.asarray(ob["size"], float)
        )
        pts += [c - h, c + h]
    allp = np.vstack(pts)
    allp = allp[np.isfinite(allp).all(axis=1)]
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    span = float(max(hi[0] - lo[0], hi[1] - lo[1] if not one_d else 0.0, 1e-3))
    body = float(r.meta.get("body_radius", 0.0) or 0.0)
    size = body * 1.2 if body > 0 else 0.025 * span
    if one_d:
        size = min(size, 0.35 * span)
    outline = _outline(r, size, headings is not None and not one_d)
    reach = float(np.abs(outline).max())
    pad = 0.05 * span + reach
    if one_d:
        extent = (float(lo[0] - pad), float(hi[0] + pad), -0.8, V - 0.2)
    else:
        extent = (float(lo[0] - pad), float(hi[0] + pad), float(lo[1] - pad), float(hi[1] + pad))
    plant = r.meta.get("plant", {})
    kind = plant.get("type", "kinematic") if isinstance(plant, dict) else "kinematic"
    name = str(r.meta.get("scenario", ""))
    title = f"{name} ({kind} plant)" if name else f"{kind} plant"
    return Scene(
        times=r.times[rows],
        positions=positions,
        headings=headings if not one_d else None,
        predictions=predictions,
        paths=paths,
        vehicles=tuple(r.vehicles),
        pairs=pairs,
        obstacles=obstacles,
        target=target,
        outline=outline,
        extent=extent,
        one_d=one_d,
        title=title,
        speed=speed,
    )


# -- drawing ------------------------------------------------------------------------------
def _shapes(scene: Scene, f: int) -> list[Array]:
    P = scene.positions[f]
    if scene.headings is None:
        return [scene.outline + p for p in P]
    out = []
    for p, th in zip(P, scene.headings[f]):
        c, s = math.cos(th), math.sin(th)
        out.append(scene.outline @ np.array([[c, s], [-s, c]]) + p)
    return out


def frames(scene: Scene, width: int = WIDTH, height: int = HEIGHT, dpi: int = 120) -> Iterator[Array]:
    """Render the scene's frames, one RGB array (height, width, 3) of uint8 each.

    Parameters
    ----------
    scene : Scene
    width, height : int
        Pixels.
    dpi : int
        Dots per inch (scales the fonts and lines relative to the frame).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patches as mp
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.08, 0.08, 0.88, 0.84))
    x0, x1, y0, y1 = scene.extent
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel("x (m)")
    if scene.one_d:
        V = len(scene.vehicles)
        ax.set_ylabel("vehicle (one lane each)")
        if V <= 30:
            ax.set_yticks(range(V), scene.vehicles)
        ax.set_aspect("auto")
    else:
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal", adjustable="box")
    ax.grid(True, alpha=0.3)
    ax.set_title(scene.title, fontsize=10)
    cmap = matplotlib.colormaps["tab10"]
    colors = [cmap(k % 10) for k in range(len(scene.vehicles))]
    for ob in scene.obstacles:
        c = ob["center"]
        if ob["shape"] == "circle":
            ax.add_patch(mp.Circle(c, ob["radius"], color="0.55", zorder=1))
        else:
            w, h = ob["size"]
            ax.add_patch(mp.Rectangle((c[0] - w / 2, c[1] - h / 2), w, h, color="0.55", zorder=1))
    bg = LineCollection(
        [scene.paths[:, v] for v in range(len(scene.vehicles))],
        colors=colors, linewidths=0.8, alpha=0.25, zorder=2,
    )  # fmt: skip
    ax.add_collection(bg)
    links = LineCollection([], colors="0.2", linewidths=1.0, linestyles="--", zorder=5)
    ax.add_collection(links)
    horizon = LineCollection([], colors=colors, linewidths=1.8, alpha=0.95, zorder=6)
    ax.add_collection(horizon)
    dots = ax.scatter([], [], s=6, color="k", zorder=6)
    bodies = PolyCollection(
        [], facecolors=colors, edgecolors="k", linewidths=0.6, alpha=0.6, zorder=3
    )
    ax.add_collection(bodies)
    tgt = ax.plot([], [], "*", color="crimson", ms=12, zorder=6)[0]
    stamp = ax.text(
        0.02, 0.97, "", transform=ax.transAxes, va="top", ha="left", fontsize=10,
        family="monospace", bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "0.7"},
        zorder=7,
    )  # fmt: skip
    # legend proxies
    handles: list[Any] = [
        mp.Patch(facecolor=colors[k], edgecolor="k", label=f"vehicle {v}")
        for k, v in enumerate(scene.vehicles[:8])
    ]
    if scene.pairs:
        handles.append(Line2D([], [], color="0.2", ls="--", label="formation link"))
    if scene.predictions is not None:
        handles.append(Line2D([], [], color="0.3", lw=1.6, label="predicted horizon"))
    ax.legend(handles=handles, fontsize=7, loc="upper right", framealpha=0.8)
    for f in range(len(scene.times)):
        P = scene.positions[f]
        links.set_segments([np.array([P[i], P[j]]) for i, j in scene.pairs])
        if scene.predictions is not None:
            pr = scene.predictions[f]
            horizon.set_segments(list(pr))
            dots.set_offsets(pr[:, 1:].reshape(-1, 2))
        bodies.set_verts(_shapes(scene, f))
        if scene.target is not None:
            tgt.set_data([scene.target[f, 0]], [scene.target[f, 1]])
        stamp.set_text(f"t = {scene.times[f]:7.2f} s")
        canvas.draw()
        buf = np.asarray(canvas.buffer_rgba())
        yield np.ascontiguousarray(buf[..., :3])


# -- writing ------------------------------------------------------------------------------
def ffmpeg_available() -> bool:
    """True when imageio-ffmpeg and its ffmpeg binary are there."""
    try:
        import imageio_ffmpeg

        return bool(imageio_ffmpeg.get_ffmpeg_exe())
    except Exception:
        return False


@dataclass(frozen=True)
class Animation:
    """What :func:`animate` wrote.

    Attributes
    ----------
    path : Path
    format : {"mp4", "gif", "png"}
    frames : int
    fps : float
    speed : float
        Simulated seconds per second of animation.
    note : str
        Why the format differs from the one asked for ("" when it does not).
    """

    path: Path
    format: str
    frames: int
    fps: float
    speed: float
    note: str = ""


def animate(
    directory: str | Path,
    out: str | Path | None = None,
    fps: float = 20.0,
    speed: float = 1.0,
    max_frames: int | None = None,
    width: int = WIDTH,
    height: int = HEIGHT,
    dpi: int = 120,
    at: float | None = None,
    progress: bool = False,
) -> Animation:
    """Animate a saved run as MP4 (GIF as the fallback), or draw one frame as PNG.

    Parameters
    ----------
    directory : str or Path
        A run folder (``flotilla run``, ``flotilla agents``, a reproduction's ``runs/*``).
    out : str or Path, optional
        ``*.mp4``, ``*.gif`` or ``*.png`` (one frame, at ``at``); default
        ``<directory>/animation.mp4``.
    fps : float
        Frames per second.
    speed : float
        Simulated seconds per second of animation (raised to keep ``max_frames``).
    max_frames : int, optional
        Default 1000 for MP4, :data:`GIF_MAX_FRAMES` for GIF.
    width, height, dpi : int
        Frame size, pixels, and dots per inch.
    at : float, optional
        Time of the PNG frame, s (default: the end of the run).
    progress : bool
        Show a progress bar while rendering.

    Returns
    -------
    Animation
    """

    d = Path(directory)
    if not (d / "result.json").is_file() or not (d / "result.npz").is_file():
        raise FlotillaError(f"{d} is not a run folder (no result.json / result.npz)")
    target = Path(out) if out is not None else d / "animation.mp4"
    fmt = target.suffix.lower().lstrip(".")
    if fmt not in ("mp4", "gif", "png"):
        raise FlotillaError(f"--out must end in .mp4, .gif or .png, got {target.name!r}")
    r = Result.load(d)
    if len(r.times) == 0:
        raise FlotillaError(f"{d} holds no log times")
    if at is not None and not (r.times[0] - 1e-9 <= at <= r.times[-1] + 1e-9):
        raise FlotillaError(f"--at: must be within the run ({r.times[0]:g} to {r.times[-1]:g} s), got {at:g}")
    model = run_model(r)
    obstacles = run_obstacles(r, d)
    width, height = width + width % 2, height + height % 2  # H.264 with yuv420p needs even sizes
    if fmt == "png":
        t = float(r.times[-1]) if at is None else float(at)
        k = int(np.clip(np.searchsorted(r.times, t - 1e-9), 0, len(r.times) - 1))
        scene = make_scene(r, model, obstacles, fps, rows=np.array([k]))
        img = next(frames(scene, width, height, dpi))
        _write_png(img, target)
        return Animation(target, "png", 1, fps, scene.speed)
    note = ""
    if fmt == "mp4" and not ffmpeg_available():
        note = "no ffmpeg (pip install imageio-ffmpeg): wrote a GIF instead"
        target = target.with_suffix(".gif")
        fmt = "gif"
    limit = max_frames if max_frames is not None else (1000 if fmt == "mp4" else GIF_MAX_FRAMES)
    scene = make_scene(r, model, obstacles, fps, speed, limit)
    n = len(scene.times)
    from tqdm import tqdm

    it = tqdm(
        frames(scene, width, height, dpi), total=n, desc="animate", unit="frame",
        disable=not progress,
    )  # fmt: skip
    if fmt == "mp4":
        _write_mp4(it, target, fps)
    else:
        _write_gif(it, target, fps)
    return Animation(target, fmt, n, fps, scene.speed, note)


def _tmp(target: Path) -> Path:  # published with flotilla.fsio.publish: fsync, umask mode, rename
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=target.suffix, dir=target.parent)
    os.close(fd)
    return Path(tmp)


def _write_mp4(images: Any, target: Path, fps: float) -> None:
    import imageio.v2 as iio

    tmp = _tmp(target)
    try:
        w = iio.get_writer(
            str(tmp), format="FFMPEG", mode="I", fps=fps, codec="libx264",
            pixelformat="yuv420p", macro_block_size=1, quality=7,
            ffmpeg_log_level="error",
        )  # fmt: skip
        try:
            for img in images:
                w.append_data(img)
        finally:
            w.close()
        publish(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def _write_gif(images: Any, target: Path, fps: float) -> None:
    from PIL import Image

    pics = [Image.fromarray(img).quantize(colors=128, method=Image.Quantize.MEDIANCUT) for img in images]
    tmp = _tmp(target)
    try:
        pics[0].save(
            tmp, format="GIF", save_all=True, append_images=pics[1:],
            duration=int(round(1000 / fps)), loop=0, optimize=False,
        )  # fmt: skip
        publish(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def _write_png(img: Array, target: Path) -> None:
    from PIL import Image

    tmp = _tmp(target)
    try:
        Image.fromarray(img).save(tmp, format="PNG")
        publish(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


__all__ = [
    "Animation",
    "Scene",
    "animate",
    "ffmpeg_available",
    "frame_rows",
    "frames",
    "make_scene",
    "predicted_states",
    "run_model",
    "run_obstacles",
]
