"""A saved run as a rosbag2 folder of standard ROS 2 messages (``flotilla export --ros2 DIR``).

The folder holds ``metadata.yaml`` and one MCAP file (profile ``ros2``, schemas in
``ros2msg``, messages CDR-encoded by ``mcap-ros2-support``), which ``ros2 bag play``
replays (``rosbag2_storage_mcap``, the default storage since ROS 2 Iron, a package for
Humble). Stamps and log times are the run's simulated times (t = 0 at the Unix epoch:
play with ``--clock`` and run the viewers with ``use_sim_time``). Frame ``world``.

==========================  ======================================  ===================================
topic                       type                                    one message per
==========================  ======================================  ===================================
``/tf``                     ``tf2_msgs/msg/TFMessage``              log time: ``world`` → ``vehicle/<id>``
``/vehicles/<id>/pose``     ``geometry_msgs/msg/PoseStamped``       log time and vehicle
``/vehicles/<id>/plan``     ``nav_msgs/msg/Path``                   update and vehicle: the predicted horizon
``/formation/links``        ``visualization_msgs/msg/MarkerArray``  log time: a LINE_LIST (runs with pairs)
``/obstacles``              ``visualization_msgs/msg/MarkerArray``  simulated second (and t = 0): CUBE and
                                                                    CYLINDER markers, lifetime 0 (for ever)
==========================  ======================================  ===================================

Positions, headings and horizons are those of :mod:`flotilla.viz.topics` (the same
:class:`~flotilla.viz.topics.Layout`), so a bag and an MCAP export of a run agree.
The message definitions are ROS 2 Humble's (the same in Jazzy).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flotilla.models.base import Array
from flotilla.sim.result import Result
from flotilla.viz.topics import Layout, ns

#: the fields of every message type used (ROS 2 Humble's ``.msg`` files, constants left
#: out except Marker's, which viewers show)
MSGS: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "builtin_interfaces/Duration": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/ColorRGBA": "float32 r\nfloat32 g\nfloat32 b\nfloat32 a",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\ngeometry_msgs/Pose pose",
    "geometry_msgs/Transform": "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation",
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform"
    ),
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "nav_msgs/Path": "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses",
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "visualization_msgs/UVCoordinate": "float32 u\nfloat32 v",
    "visualization_msgs/MeshFile": "string filename\nuint8[] data",
    "visualization_msgs/Marker": "\n".join(
        [
            *(
                f"int32 {name}={value}"
                for name, value in (
                    ("ARROW", 0),
                    ("CUBE", 1),
                    ("SPHERE", 2),
                    ("CYLINDER", 3),
                    ("LINE_STRIP", 4),
                    ("LINE_LIST", 5),
                    ("CUBE_LIST", 6),
                    ("SPHERE_LIST", 7),
                    ("POINTS", 8),
                    ("TEXT_VIEW_FACING", 9),
                    ("MESH_RESOURCE", 10),
                    ("TRIANGLE_LIST", 11),
                    ("ADD", 0),
                    ("MODIFY", 0),
                    ("DELETE", 2),
                    ("DELETEALL", 3),
                )
            ),
            "std_msgs/Header header",
            "string ns",
            "int32 id",
            "int32 type",
            "int32 action",
            "geometry_msgs/Pose pose",
            "geometry_msgs/Vector3 scale",
            "std_msgs/ColorRGBA color",
            "builtin_interfaces/Duration lifetime",
            "bool frame_locked",
            "geometry_msgs/Point[] points",
            "std_msgs/ColorRGBA[] colors",
            "string texture_resource",
            "sensor_msgs/CompressedImage texture",
            "visualization_msgs/UVCoordinate[] uv_coordinates",
            "string text",
            "string mesh_resource",
            "visualization_msgs/MeshFile mesh_file",
            "bool mesh_use_embedded_materials",
        ]
    ),
    "visualization_msgs/MarkerArray": "visualization_msgs/Marker[] markers",
}

CUBE, CYLINDER, LINE_LIST = 1, 3, 5


def msgdef(datatype: str) -> str:
    """The ``ros2msg`` schema text of ``pkg/msg/Type``: its fields, then every type it uses.

    Examples
    --------
    >>> print(msgdef("geometry_msgs/msg/Pose").splitlines()[3])
    MSG: geometry_msgs/Point
    """
    pkg, _, name = datatype.split("/")
    root = f"{pkg}/{name}"
    seen: list[str] = []

    def visit(t: str) -> None:
        for line in MSGS[t].splitlines():
            ftype = line.split()[0].split("[")[0]
            if "/" in ftype and "=" not in line and ftype not in seen and ftype != root:
                seen.append(ftype)
                visit(ftype)

    visit(root)
    bar = "=" * 80
    return "\n".join([MSGS[root], *(f"{bar}\nMSG: {t}\n{MSGS[t]}" for t in seen)]) + "\n"


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}


def _header(t_ns: int) -> dict[str, Any]:
    return {"stamp": _stamp(t_ns), "frame_id": "world"}


def _pose(p: Any, q: Any) -> dict[str, Any]:
    return {
        "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
        "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
    }


def _marker(t_ns: int, ns_: str, mid: int, mtype: int, **kw: Any) -> dict[str, Any]:
    m: dict[str, Any] = {
        "header": _header(t_ns),
        "ns": ns_,
        "id": mid,
        "type": mtype,
        "action": 0,
        "pose": _pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
        "scale": {"x": 1.0, "y": 1.0, "z": 1.0},
        "color": {"r": 0.5, "g": 0.5, "b": 0.5, "a": 1.0},
        "lifetime": {"sec": 0, "nanosec": 0},
        "frame_locked": False,
        "points": [],
        "colors": [],
        "texture_resource": "",
        "texture": {"header": _header(0), "format": "", "data": b""},
        "uv_coordinates": [],
        "text": "",
        "mesh_resource": "",
        "mesh_file": {"filename": "", "data": b""},
        "mesh_use_embedded_materials": False,
    }
    m.update(kw)
    return m


def obstacle_markers(layout: Layout, t_ns: int) -> dict[str, Any]:
    """A MarkerArray of the obstacles: a CUBE per box, a CYLINDER per circle, ``h`` m high."""
    h = layout.obstacle_height
    markers = []
    for j, ob in enumerate(layout.obstacles):
        c = (float(ob["center"][0]), float(ob["center"][1]), 0.5 * h)
        if ob["shape"] == "circle":
            d = 2 * float(ob["radius"])
            kind, scale = CYLINDER, {"x": d, "y": d, "z": h}
        else:
            sx, sy = (float(s) for s in ob["size"][:2])
            kind, scale = CUBE, {"x": sx, "y": sy, "z": h}
        markers.append(
            _marker(
                t_ns,
                "obstacles",
                j,
                kind,
                pose=_pose(c, (0.0, 0.0, 0.0, 1.0)),
                scale=scale,
                color={"r": 0.5, "g": 0.5, "b": 0.5, "a": 0.9},
                frame_locked=True,
            )
        )
    return {"markers": markers}


def link_markers(layout: Layout, t_ns: int, P: Any) -> dict[str, Any]:
    """A MarkerArray with one LINE_LIST: a segment per formation link (positions ``P`` (V, 3))."""
    pts = [
        {"x": float(P[i][0]), "y": float(P[i][1]), "z": float(P[i][2]) + 0.05}
        for f, j in layout.pairs
        for i in (f, j)
    ]
    line = _marker(
        t_ns, "formation", 0, LINE_LIST, scale={"x": 0.02, "y": 0.0, "z": 0.0},
        color={"r": 0.2, "g": 0.2, "b": 0.2, "a": 1.0}, points=pts,
    )  # fmt: skip
    return {"markers": [line]}


def write_bag(
    folder: Path, name: str, layout: Layout, r: Result, rows: NDArray[np.intp]
) -> tuple[dict[str, int], dict[str, str]]:
    """Write ``folder/<name>_0.mcap`` and ``folder/metadata.yaml``; messages and type per topic."""
    from mcap_ros2.writer import Writer

    counts: Counter[str] = Counter()
    types: dict[str, str] = {}
    bounds = [2**63, 0]
    mcap_name = f"{name}_0.mcap"
    with open(folder / mcap_name, "wb") as fh:
        writer = Writer(fh)
        schemas: dict[str, Any] = {}

        def put(topic: str, datatype: str, msg: dict[str, Any], t_ns: int) -> None:
            if datatype not in schemas:
                schemas[datatype] = writer.register_msgdef(datatype, msgdef(datatype))
            writer.write_message(
                topic,
                schemas[datatype],
                msg,
                log_time=t_ns,
                publish_time=t_ns,
                sequence=counts[topic],
            )
            counts[topic] += 1
            types[topic] = datatype
            bounds[0], bounds[1] = min(bounds[0], t_ns), max(bounds[1], t_ns)

        writer.add_metadata("flotilla", layout.meta)
        _write_states(layout, r, rows, put)
        _write_plans(layout, r, put)
        writer.finish()
    _write_metadata(folder / "metadata.yaml", mcap_name, counts, types, bounds)
    return dict(counts), types


def _write_states(layout: Layout, r: Result, rows: NDArray[np.intp], put: Any) -> None:
    P = layout.positions(r.states)
    Q = layout.quaternions(r.states)
    last_obstacles: float | None = None
    for k in rows:
        t = float(r.times[k])
        t_ns = ns(t)
        if layout.obstacles and (last_obstacles is None or t - last_obstacles >= 1.0 - 1e-9):
            put(
                "/obstacles",
                "visualization_msgs/msg/MarkerArray",
                obstacle_markers(layout, t_ns),
                t_ns,
            )
            last_obstacles = t
        tf = {
            "transforms": [
                {
                    "header": _header(t_ns),
                    "child_frame_id": f"vehicle/{vid}",
                    "transform": {
                        "translation": dict(zip("xyz", map(float, P[k, v]))),
                        "rotation": dict(zip("xyzw", map(float, Q[k, v]))),
                    },
                }
                for v, vid in enumerate(layout.vehicles)
            ]
        }
        put("/tf", "tf2_msgs/msg/TFMessage", tf, t_ns)
        for v, vid in enumerate(layout.vehicles):
            msg = {"header": _header(t_ns), "pose": _pose(P[k, v], Q[k, v])}
            put(f"/vehicles/{vid}/pose", "geometry_msgs/msg/PoseStamped", msg, t_ns)
        if layout.pairs:
            put(
                "/formation/links",
                "visualization_msgs/msg/MarkerArray",
                link_markers(layout, t_ns, P[k]),
                t_ns,
            )


def _write_plans(layout: Layout, r: Result, put: Any) -> None:
    if not layout.has_plans() or r.plans.ndim != 4:
        return
    at = np.clip(np.searchsorted(r.times, r.update_times - 1e-9), 0, len(r.times) - 1)
    for k in range(min(len(r.update_times), r.plans.shape[0])):
        pred: Array | None = layout.horizon(r.states[at[k]], r.plans[k])
        if pred is None:
            return
        t_ns = ns(float(r.update_times[k]))
        P, Q = layout.positions(pred), layout.quaternions(pred)
        for v, vid in enumerate(layout.vehicles):
            poses = [
                {"header": _header(t_ns), "pose": _pose(P[v, j], Q[v, j])}
                for j in range(P.shape[1])
            ]
            put(
                f"/vehicles/{vid}/plan",
                "nav_msgs/msg/Path",
                {"header": _header(t_ns), "poses": poses},
                t_ns,
            )


def _write_metadata(
    path: Path, mcap_name: str, counts: Counter[str], types: dict[str, str], bounds: list[int]
) -> None:
    """rosbag2's ``metadata.yaml`` (version 5, as ROS 2 Humble writes it)."""
    start = bounds[0] if counts else 0
    duration = bounds[1] - bounds[0] if counts else 0
    total = sum(counts.values())
    lines = [
        "rosbag2_bagfile_information:",
        "  version: 5",
        "  storage_identifier: mcap",
        "  duration:",
        f"    nanoseconds: {duration}",
        "  starting_time:",
        f"    nanoseconds_since_epoch: {start}",
        f"  message_count: {total}",
        "  topics_with_message_count:",
    ]
    for topic, n in counts.items():
        lines += [
            "    - topic_metadata:",
            f'        name: "{topic}"',
            f"        type: {types[topic]}",
            "        serialization_format: cdr",
            '        offered_qos_profiles: ""',
            f"      message_count: {n}",
        ]
    lines += [
        '  compression_format: ""',
        '  compression_mode: ""',
        "  relative_file_paths:",
        f"    - {mcap_name}",
        "  files:",
        f"    - path: {mcap_name}",
        "      starting_time:",
        f"        nanoseconds_since_epoch: {start}",
        "      duration:",
        f"        nanoseconds: {duration}",
        f"      message_count: {total}",
    ]
    path.write_text("\n".join(lines) + "\n")


__all__ = ["MSGS", "link_markers", "msgdef", "obstacle_markers", "write_bag"]
