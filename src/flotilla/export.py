"""Export a saved run as an MCAP file for Foxglove (``flotilla export RUN_DIR --mcap FILE``).

Messages are protobuf-encoded with Foxglove's well-known schemas
(``foxglove-schemas-protobuf``), written by the ``mcap`` writer
(``mcap-protobuf-support``), so Foxglove's 3D, Plot and Raw Message panels show
the run as it is. Log times are the run's times (t = 0 at the Unix epoch). Topics:

==========================  ========================  =============================================
topic                       schema                    one message per
==========================  ========================  =============================================
``/tf``                     ``foxglove.FrameTransforms``  exported time: ``world`` → ``vehicle/<id>``
``/vehicles/<id>/pose``     ``foxglove.PoseInFrame``  exported time and vehicle
``/vehicles``               ``foxglove.SceneUpdate``  exported time: a box and a label per vehicle
``/formation/links``        ``foxglove.SceneUpdate``  exported time (runs with leader-follower pairs)
``/vehicles/<id>/plan``     ``foxglove.PosesInFrame`` update and vehicle: the predicted horizon
``/obstacles``              ``foxglove.SceneUpdate``  run (one message at t = 0, kept for ever)
==========================  ========================  =============================================

Positions are the run's own: a 1-D run lies on the x axis, a 2-D run in the
``z = 0`` plane; orientations come from a ``theta`` state (yaw), else identity.
The predicted horizon is the vehicle's planned inputs integrated from its state
at the update (:func:`flotilla.viz.animate.predicted_states`); a run whose model
is not known from its state and input names has no plan topics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flotilla.errors import FlotillaError
from flotilla.fsio import publish
from flotilla.models.base import Array
from flotilla.sim.result import Result
from flotilla.viz.animate import predicted_states, run_model, run_obstacles

#: vehicle colours (tab10), RGBA in [0, 1]
_TAB10 = (
    (0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
    (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5),
    (0.74, 0.74, 0.13), (0.09, 0.75, 0.81),
)  # fmt: skip


@dataclass(frozen=True)
class Export:
    """What :func:`export_mcap` wrote.

    Attributes
    ----------
    path : Path
    counts : dict of str to int
        Messages per topic.
    schemas : dict of str to str
        Schema name per topic.
    """

    path: Path
    counts: dict[str, int] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)

    @property
    def messages(self) -> int:
        """All messages written."""
        return sum(self.counts.values())


def _ns(t: float) -> int:
    return int(round(float(t) * 1e9))


def export_mcap(directory: str | Path, out: str | Path, rate: float | None = None) -> Export:
    """Write a run folder's poses, plans, obstacles and formation links to an MCAP file.

    Parameters
    ----------
    directory : str or Path
        A run folder (anything :meth:`Result.load <flotilla.sim.result.Result.load>` reads).
    out : str or Path
        The ``.mcap`` file (written under a temporary name, then renamed).
    rate : float, optional
        Export at most this many log times per second of simulated time, Hz
        (default: every log time).

    Returns
    -------
    Export
    """
    import os
    import tempfile

    d = Path(directory)
    if not (d / "result.json").is_file() or not (d / "result.npz").is_file():
        raise FlotillaError(f"{d} is not a run folder (no result.json / result.npz)")
    if rate is not None and not (rate > 0 and math.isfinite(rate)):
        raise FlotillaError(f"--rate must be a positive number of Hz, got {rate}")
    try:
        from mcap_protobuf.writer import Writer
    except ImportError as exc:  # pragma: no cover - the test extra installs it
        raise FlotillaError(
            f"flotilla export --mcap needs the foxglove extra (pip install 'flotilla[foxglove]'): {exc}"
        ) from None

    r = Result.load(d)
    rows = _rows(r.times, rate)
    model = run_model(r)
    pred = predicted_states(r, model) if model is not None else None
    obstacles = run_obstacles(r, d)
    target = Path(out)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    counts: dict[str, int] = {}
    schemas: dict[str, str] = {}

    def put(writer: Any, topic: str, msg: Any, t: float) -> None:
        ns = _ns(t)
        writer.write_message(topic, msg, log_time=ns, publish_time=ns, sequence=counts.get(topic, 0))
        counts[topic] = counts.get(topic, 0) + 1
        schemas[topic] = type(msg).DESCRIPTOR.full_name

    try:
        with os.fdopen(fd, "wb") as fh:
            writer = Writer(fh)
            writer.add_metadata("flotilla", _metadata(r))
            if obstacles:
                put(writer, "/obstacles", _obstacle_scene(obstacles, r.meta), 0.0)
            _write_states(r, rows, put, writer)
            if pred is not None:
                _write_plans(r, pred, put, writer)
            writer.finish()
        publish(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return Export(target, counts, schemas)


def _rows(times: Array, rate: float | None) -> NDArray[np.intp]:
    if rate is None or len(times) < 2:
        return np.arange(len(times))
    keep = [0]
    gap = 1.0 / rate
    for k in range(1, len(times)):
        if times[k] - times[keep[-1]] >= gap - 1e-9:
            keep.append(k)
    if keep[-1] != len(times) - 1:
        keep.append(len(times) - 1)
    return np.asarray(keep)


def _metadata(r: Result) -> dict[str, str]:
    plant = r.meta.get("plant")
    return {
        "scenario": str(r.meta.get("scenario", "")),
        "family": str(r.meta.get("family", "")),
        "controller": str(r.meta.get("controller", "")),
        "plant": str(plant.get("type", "kinematic") if isinstance(plant, dict) else "kinematic"),
        "vehicles": ",".join(r.vehicles),
        "state_names": ",".join(r.state_names),
        "input_names": ",".join(r.input_names),
        "pairs": ";".join(f"{f}-{j}" for f, j in r.meta.get("pairs", [])),
    }


def _xyz(r: Result, states: Array) -> Array:
    """(..., n_x) -> (..., 3) positions."""
    idx = list(r.position_indices)
    out = np.zeros((*states.shape[:-1], 3))
    out[..., : len(idx)] = states[..., idx]
    return out


def _yaw(r: Result, states: Array) -> Array | None:
    if "theta" in r.state_names:
        return np.asarray(states[..., r.state_names.index("theta")], float)
    return None


def _pose(pose: Any, p: Array, yaw: float | None) -> None:
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
    if yaw is None:
        pose.orientation.w = 1.0
    else:
        pose.orientation.z = math.sin(0.5 * yaw)
        pose.orientation.w = math.cos(0.5 * yaw)


def _color(c: Any, rgb: tuple[float, float, float], a: float = 1.0) -> None:
    c.r, c.g, c.b, c.a = rgb[0], rgb[1], rgb[2], a


def _box_of(r: Result) -> tuple[float, float, float, float]:
    """Length, width, height and forward offset of the box drawn for a vehicle, m."""
    plant = r.meta.get("plant")
    fp = plant.get("footprint") if isinstance(plant, dict) else None
    if fp:
        b, f, w = float(fp["back"]), float(fp["front"]), float(fp["half_width"])
        return f - b, 2 * w, 0.25, 0.5 * (f + b)
    body = float(r.meta.get("body_radius", 0.0) or 0.0)
    s = 2 * body if body > 0 else 0.2
    return s, 0.8 * s, 0.5 * s, 0.0


def _write_states(r: Result, rows: NDArray[np.intp], put: Any, writer: Any) -> None:
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    P = _xyz(r, r.states)
    yaw = _yaw(r, r.states)
    index = {v: k for k, v in enumerate(r.vehicles)}
    pairs = [(index[str(f)], index[str(j)]) for f, j in r.meta.get("pairs", []) if str(f) in index and str(j) in index]
    L, W, H, off = _box_of(r)
    for k in rows:
        t = float(r.times[k])
        ns = _ns(t)
        tf = FrameTransforms()
        for v, vid in enumerate(r.vehicles):
            y = None if yaw is None else float(yaw[k, v])
            tr = tf.transforms.add()
            tr.timestamp.FromNanoseconds(ns)
            tr.parent_frame_id = "world"
            tr.child_frame_id = f"vehicle/{vid}"
            tr.translation.x, tr.translation.y, tr.translation.z = (float(c) for c in P[k, v])
            tr.rotation.z = 0.0 if y is None else math.sin(0.5 * y)
            tr.rotation.w = 1.0 if y is None else math.cos(0.5 * y)
        put(writer, "/tf", tf, t)
        for v, vid in enumerate(r.vehicles):
            msg = PoseInFrame()
            msg.timestamp.FromNanoseconds(ns)
            msg.frame_id = "world"
            _pose(msg.pose, P[k, v], None if yaw is None else float(yaw[k, v]))
            put(writer, f"/vehicles/{vid}/pose", msg, t)
        scene = SceneUpdate()
        for v, vid in enumerate(r.vehicles):
            e = scene.entities.add()
            e.timestamp.FromNanoseconds(ns)
            e.frame_id = "world"
            e.id = f"vehicle/{vid}"
            y = 0.0 if yaw is None else float(yaw[k, v])
            c = P[k, v] + np.array([off * math.cos(y), off * math.sin(y), 0.5 * H])
            cube = e.cubes.add()
            _pose(cube.pose, c, y)
            cube.size.x, cube.size.y, cube.size.z = L, W, H
            _color(cube.color, _TAB10[v % 10], 0.8)
            text = e.texts.add()
            _pose(text.pose, P[k, v] + np.array([0.0, 0.0, H + 0.1]), None)
            text.billboard = True
            text.font_size = 14.0
            text.scale_invariant = True
            text.text = vid
            _color(text.color, (0.0, 0.0, 0.0))
        put(writer, "/vehicles", scene, t)
        if pairs:
            links = SceneUpdate()
            e = links.entities.add()
            e.timestamp.FromNanoseconds(ns)
            e.frame_id = "world"
            e.id = "formation"
            line = e.lines.add()
            line.type = LinePrimitive.Type.LINE_LIST
            line.thickness = 2.0
            line.scale_invariant = True
            _pose(line.pose, np.zeros(3), None)
            for f, j in pairs:
                for q in (P[k, f], P[k, j]):
                    pt = line.points.add()
                    pt.x, pt.y, pt.z = float(q[0]), float(q[1]), float(q[2]) + 0.05
            _color(line.color, (0.2, 0.2, 0.2))
            put(writer, "/formation/links", links, t)


def _write_plans(r: Result, pred: Array, put: Any, writer: Any) -> None:
    from foxglove_schemas_protobuf.PosesInFrame_pb2 import PosesInFrame

    P = _xyz(r, pred)  # (K, V, N + 1, 3)
    yaw = _yaw(r, pred)
    for k, t in enumerate(r.update_times[: pred.shape[0]]):
        ns = _ns(float(t))
        for v, vid in enumerate(r.vehicles):
            msg = PosesInFrame()
            msg.timestamp.FromNanoseconds(ns)
            msg.frame_id = "world"
            for j in range(P.shape[2]):
                _pose(msg.poses.add(), P[k, v, j], None if yaw is None else float(yaw[k, v, j]))
            put(writer, f"/vehicles/{vid}/plan", msg, float(t))


def _obstacle_scene(obstacles: list[dict[str, Any]], meta: dict[str, Any]) -> Any:
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    plant = meta.get("plant")
    h = float(plant.get("obstacle_height", 0.5)) if isinstance(plant, dict) else 0.5
    scene = SceneUpdate()
    for j, ob in enumerate(obstacles):
        e = scene.entities.add()
        e.frame_id = "world"
        e.id = f"obstacle/{j}"
        e.frame_locked = True
        c = np.array([*map(float, ob["center"][:2]), 0.5 * h])
        if ob["shape"] == "circle":
            cyl = e.cylinders.add()
            _pose(cyl.pose, c, None)
            d = 2 * float(ob["radius"])
            cyl.size.x, cyl.size.y, cyl.size.z = d, d, h
            cyl.bottom_scale = cyl.top_scale = 1.0
            _color(cyl.color, (0.5, 0.5, 0.5), 0.9)
        else:
            cube = e.cubes.add()
            _pose(cube.pose, c, None)
            sx, sy = (float(s) for s in ob["size"][:2])
            cube.size.x, cube.size.y, cube.size.z = sx, sy, h
            _color(cube.color, (0.5, 0.5, 0.5), 0.9)
    return scene


__all__ = ["Export", "export_mcap"]
