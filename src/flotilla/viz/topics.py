"""The topics a run is shown on in Foxglove: one definition for the MCAP export and the live server.

``flotilla export RUN_DIR --mcap FILE`` (:func:`flotilla.export.export_mcap`) logs a saved
run on these topics into an MCAP file; ``flotilla run --live`` and ``flotilla agents
--live`` (:mod:`flotilla.live`) log the run that is going on the same topics to a
Foxglove WebSocket server. Both go through :class:`FoxgloveTopics` (the
``foxglove-sdk`` package: channels in a :class:`foxglove.Context`, one sink an MCAP
file, the other a server), so topics, schemas and message contents cannot drift apart.

==========================  =============================  ==========================================
topic                       schema                         one message per
==========================  =============================  ==========================================
``/tf``                     ``foxglove.FrameTransforms``   log time: ``world`` → ``vehicle/<id>``
``/vehicles/<id>/pose``     ``foxglove.PoseInFrame``       log time and vehicle
``/vehicles``               ``foxglove.SceneUpdate``       log time: a box and a label per vehicle
``/formation/links``        ``foxglove.SceneUpdate``       log time (runs with leader-follower pairs)
``/vehicles/<id>/plan``     ``foxglove.PosesInFrame``      update and vehicle: the predicted horizon
``/vehicles/<id>/stats``    ``flotilla.VehicleStats``      update and vehicle (JSON): position error,
                                                           its controller's solve time and status
``/obstacles``              ``foxglove.SceneUpdate``       run (at t = 0; live: also to late joiners)
==========================  =============================  ==========================================

Log times and stamps are the run's simulated times (t = 0 at the Unix epoch), frame
``world``. Positions are the run's own: a 1-D run lies on the x axis, a 2-D run in
the ``z = 0`` plane; orientations come from a ``theta`` state (yaw), else identity.
The predicted horizon is the vehicle's planned inputs integrated from its state at
the update (:func:`flotilla.viz.animate.integrate_plans`); a run whose model is not
known from its state and input names has no plan topics.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flotilla.models.base import Array, LinearModel, VehicleModel
from flotilla.sim.result import Result
from flotilla.viz import wire
from flotilla.viz.animate import (
    integrate_plans,
    model_from_names,
    obstacles_from_meta,
    run_obstacles,
)

#: (topic, schema, one message per): the table above
TOPICS = (
    ("/tf", "foxglove.FrameTransforms", "log time"),
    ("/vehicles/<id>/pose", "foxglove.PoseInFrame", "log time and vehicle"),
    ("/vehicles", "foxglove.SceneUpdate", "log time"),
    ("/formation/links", "foxglove.SceneUpdate", "log time (runs with pairs)"),
    ("/vehicles/<id>/plan", "foxglove.PosesInFrame", "update and vehicle"),
    ("/vehicles/<id>/stats", "flotilla.VehicleStats", "update and vehicle"),
    ("/obstacles", "foxglove.SceneUpdate", "run (runs with obstacles)"),
)

#: JSON schema of ``/vehicles/<id>/stats`` (Foxglove's Plot panel plots its numbers)
STATS_SCHEMA: dict[str, Any] = {
    "title": "flotilla.VehicleStats",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "simulated time of the update, s"},
        "position_error": {"type": "number", "description": "‖position part of the error‖, m"},
        "solve_time_ms": {"type": "number", "description": "its controller's solve, ms"},
        "status": {"type": "string", "description": "its controller's status"},
        "controller": {"type": "string", "description": "its controller (first vehicle)"},
    },
}

#: vehicle colours (tab10), RGB in [0, 1]
TAB10 = (
    (0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
    (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5),
    (0.74, 0.74, 0.13), (0.09, 0.75, 0.81),
)  # fmt: skip


def ns(t: float) -> int:
    """Simulated time ``t`` (s) as integer nanoseconds since the epoch."""
    return int(round(float(t) * 1e9))


@dataclass(frozen=True)
class Layout:
    """What the topics of a run need besides its states: names, links, shapes, obstacles.

    Built from a saved run (:meth:`of_result`) or from the simulator about to run one
    (:meth:`of_simulator`); the two give the same layout for the same run.

    Attributes
    ----------
    vehicles : tuple of str
    state_names : tuple of str
    position_indices : tuple of int
    pairs : list of (int, int)
        Formation links (follower, leader) as vehicle indices.
    box : tuple of float
        Length, width, height and forward offset of the box drawn for a vehicle, m.
    obstacles : list of dict
        ``{"shape": "circle", "center", "radius"}`` or ``{"shape": "box", "center", "size"}``.
    obstacle_height : float
        m.
    controller_of : tuple of int
        Each vehicle's controller (index into ``controllers``).
    controllers : tuple of str
        Each controller's name (its first vehicle).
    model : VehicleModel or None
        For the predicted horizons (None: no plan topics).
    update_period : float
        δ, s.
    meta : dict of str to str
        The MCAP metadata record ``flotilla``.
    """

    vehicles: tuple[str, ...]
    state_names: tuple[str, ...]
    position_indices: tuple[int, ...]
    pairs: list[tuple[int, int]]
    box: tuple[float, float, float, float]
    obstacles: list[dict[str, Any]]
    obstacle_height: float
    controller_of: tuple[int, ...]
    controllers: tuple[str, ...]
    model: VehicleModel | None
    update_period: float
    meta: dict[str, str] = field(default_factory=dict)
    _discrete: tuple[Array, Array] | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.model, LinearModel) and self.update_period > 0:
            object.__setattr__(self, "_discrete", self.model.discretize(self.update_period))

    @classmethod
    def make(
        cls,
        vehicles: Sequence[str],
        state_names: Sequence[str],
        input_names: Sequence[str],
        position_indices: Sequence[int],
        controllers: Sequence[Sequence[str]],
        meta: dict[str, Any],
        obstacles: list[dict[str, Any]],
    ) -> Layout:
        """The layout of a run from its names, controllers, ``meta`` and obstacles."""
        index = {v: k for k, v in enumerate(vehicles)}
        pairs = [
            (index[str(f)], index[str(j)])
            for f, j in meta.get("pairs", [])
            if str(f) in index and str(j) in index
        ]
        controller_of = [0] * len(vehicles)
        for c, vs in enumerate(controllers):
            for v in vs:
                controller_of[index[v]] = c
        plant = meta.get("plant")
        h = float(plant.get("obstacle_height", 0.5)) if isinstance(plant, dict) else 0.5
        dt = float(meta.get("update_period", 0.0) or 0.0)
        info = {
            "scenario": str(meta.get("scenario", "")),
            "family": str(meta.get("family", "")),
            "controller": str(meta.get("controller", "")),
            "plant": str(
                plant.get("type", "kinematic") if isinstance(plant, dict) else "kinematic"
            ),
            "vehicles": ",".join(vehicles),
            "state_names": ",".join(state_names),
            "input_names": ",".join(input_names),
            "pairs": ";".join(f"{f}-{j}" for f, j in meta.get("pairs", [])),
        }
        return cls(
            vehicles=tuple(vehicles),
            state_names=tuple(state_names),
            position_indices=tuple(position_indices),
            pairs=pairs,
            box=_box_of(meta),
            obstacles=[dict(o) for o in obstacles],
            obstacle_height=h,
            controller_of=tuple(controller_of),
            controllers=tuple(vs[0] for vs in controllers),
            model=model_from_names(state_names, input_names),
            update_period=dt,
            meta=info,
        )

    @classmethod
    def of_result(cls, r: Result, directory: str | Path | None = None) -> Layout:
        """The layout of a saved run (obstacles from its ``meta`` or ``directory/scenario.toml``)."""
        meta = dict(r.meta)
        if not meta.get("update_period") and len(r.update_times) > 1:
            meta["update_period"] = float(r.update_times[1] - r.update_times[0])
        return cls.make(
            r.vehicles, r.state_names, r.input_names, r.position_indices, r.controllers,
            meta, run_obstacles(r, directory),
        )  # fmt: skip

    @classmethod
    def of_simulator(cls, sim: Any, obstacles: list[dict[str, Any]] | None = None) -> Layout:
        """The layout of the run a :class:`~flotilla.sim.simulator.Simulator` is about to make.

        ``obstacles`` are the scenario's ``[[obstacles]]`` (used when ``sim.meta`` has none).
        """
        meta = dict(sim.meta)
        meta.setdefault("update_period", sim.dt)
        m = sim.model
        return cls.make(
            sim.vehicles, m.state_names, m.input_names, m.position_indices,
            [tuple(c.vehicles) for c in sim.controllers], meta,
            obstacles_from_meta(meta) or list(obstacles or []),
        )  # fmt: skip

    # -- geometry ----------------------------------------------------------------------------
    def positions(self, states: Array) -> Array:
        """(..., n_x) states → (..., 3) positions."""
        idx = list(self.position_indices)
        out = np.zeros((*states.shape[:-1], 3))
        out[..., : len(idx)] = states[..., idx]
        return out

    def yaws(self, states: Array) -> Array | None:
        """(..., n_x) states → (...) headings (the ``theta`` state), or None."""
        if "theta" in self.state_names:
            return np.asarray(states[..., self.state_names.index("theta")], float)
        return None

    def quaternions(self, states: Array) -> Array:
        """(..., n_x) states → (..., 4) orientations ``(x, y, z, w)`` (yaw only)."""
        yaw = self.yaws(states)
        q = np.zeros((*states.shape[:-1], 4))
        if yaw is None:
            q[..., 3] = 1.0
        else:
            q[..., 2], q[..., 3] = np.sin(0.5 * yaw), np.cos(0.5 * yaw)
        return q

    def position_errors(self, errors: Array) -> Array:
        """(..., n_x) errors → (...) norms of their position part, m."""
        e = errors[..., list(self.position_indices)]
        return np.sqrt((e * e).sum(axis=-1))

    def horizon(self, x: Array, plans: Array | None) -> Array | None:
        """Predicted states (V, N + 1, n_x) from states ``x`` (V, n_x) and plans (V, N, n_u)."""
        if self.model is None or plans is None or plans.ndim != 3 or plans.shape[1] == 0:
            return None
        if plans.shape[2] != self.model.n_u or x.shape[-1] != self.model.n_x:
            return None
        if not self.update_period > 0:
            return None
        return integrate_plans(self.model, x, plans, self.update_period, self._discrete)

    def has_plans(self) -> bool:
        """Whether the run gets plan topics."""
        return self.model is not None and self.update_period > 0


def _box_of(meta: dict[str, Any]) -> tuple[float, float, float, float]:
    """Length, width, height and forward offset of the box drawn for a vehicle, m."""
    plant = meta.get("plant")
    fp = plant.get("footprint") if isinstance(plant, dict) else None
    if fp:
        b, f, w = float(fp["back"]), float(fp["front"]), float(fp["half_width"])
        return f - b, 2 * w, 0.25, 0.5 * (f + b)
    body = float(meta.get("body_radius", 0.0) or 0.0)
    s = 2 * body if body > 0 else 0.2
    return s, 0.8 * s, 0.5 * s, 0.0


class FoxgloveTopics:
    """The channels of a run in a Foxglove context, and the messages logged on them.

    Parameters
    ----------
    layout : Layout
    context : foxglove.Context
        Whatever sinks it has (an MCAP writer, a WebSocket server) get the messages.
    lazy : bool
        Build a message only when its channel has a sink that wants it (a live server
        with no subscriber costs next to nothing); an MCAP file wants every channel.

    Attributes
    ----------
    counts : Counter of str
        Messages logged per topic.
    """

    def __init__(self, layout: Layout, context: Any, lazy: bool = False) -> None:
        import foxglove
        from foxglove import channels as ch
        from foxglove import messages as fm

        self.fm = fm
        self.layout, self.lazy = layout, lazy
        self.counts: Counter[str] = Counter()
        L = layout

        def raw(topic: str, message: Any) -> Any:
            # a protobuf channel of a Foxglove schema, logged with bytes from flotilla.viz.wire
            schema = message.get_schema()
            return foxglove.Channel(
                topic, schema=schema, message_encoding="protobuf", context=context
            )

        self.tf = raw("/tf", fm.FrameTransforms)
        self.poses = [raw(f"/vehicles/{v}/pose", fm.PoseInFrame) for v in L.vehicles]
        self._children = wire.child_fields([f"vehicle/{v}" for v in L.vehicles])
        self.scene = ch.SceneUpdateChannel("/vehicles", context=context)
        self.links = ch.SceneUpdateChannel("/formation/links", context=context) if L.pairs else None
        self.plans = (
            [raw(f"/vehicles/{v}/plan", fm.PosesInFrame) for v in L.vehicles]
            if L.has_plans()
            else []
        )
        self._pose_topics = [f"/vehicles/{v}/pose" for v in L.vehicles]
        self._plan_topics = [f"/vehicles/{v}/plan" for v in L.vehicles]
        self._stats_topics = [f"/vehicles/{v}/stats" for v in L.vehicles]
        self.stats = [
            foxglove.Channel(f"/vehicles/{v}/stats", schema=STATS_SCHEMA, context=context)
            for v in L.vehicles
        ]
        self.obstacles = (
            ch.SceneUpdateChannel("/obstacles", context=context) if L.obstacles else None
        )
        # constant parts of the messages
        self._identity = fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        length, width, height, _ = L.box
        self._size = fm.Vector3(x=length, y=width, z=height)
        self._colors = [self._color(TAB10[v % 10], 0.8) for v in range(len(L.vehicles))]
        self._black = self._color((0.0, 0.0, 0.0), 1.0)
        self._grey = self._color((0.2, 0.2, 0.2), 1.0)

    # -- helpers -----------------------------------------------------------------------------
    def _color(self, rgb: tuple[float, float, float], a: float) -> Any:
        return self.fm.Color(r=rgb[0], g=rgb[1], b=rgb[2], a=a)

    def _want(self, channel: Any) -> bool:
        return channel is not None and (not self.lazy or channel.has_sinks())

    def _stamp(self, t_ns: int) -> Any:
        return self.fm.Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)

    def _pose(self, p: Sequence[float], q: Sequence[float] | None) -> Any:
        fm = self.fm
        pos = fm.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))
        if q is None:
            return fm.Pose(position=pos, orientation=self._identity)
        rot = fm.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))
        return fm.Pose(position=pos, orientation=rot)

    def _log(self, channel: Any, msg: Any, t_ns: int) -> None:
        channel.log(msg, log_time=t_ns)  # a Foxglove message
        self.counts[channel.topic()] += 1

    def _log_raw(
        self, channels: list[Any], topics: list[str], which: list[int], msgs: list[bytes], t_ns: int
    ) -> None:
        """Encoded messages (protobuf from :mod:`flotilla.viz.wire`, JSON) on ``channels[which[i]]``."""
        for v, msg in zip(which, msgs):
            channels[v].base.log(msg, t_ns, None)  # foxglove.Channel.log, without its checks
            self.counts[topics[v]] += 1

    def channels(self) -> dict[str, str]:
        """Topic → schema name of every channel."""
        every = [
            self.tf,
            *self.poses,
            self.scene,
            self.links,
            *self.plans,
            *self.stats,
            self.obstacles,
        ]
        return {c.topic(): str(c.schema_name()) for c in every if c is not None}

    # -- what is logged ----------------------------------------------------------------------
    def log_states(self, t: float, states: Array) -> None:
        """The vehicles at log time ``t``: ``/tf``, poses, ``/vehicles``, ``/formation/links``.

        Parameters
        ----------
        t : float
            s.
        states : ndarray, shape (V, n_x)
        """
        fm, L = self.fm, self.layout
        t_ns = ns(t)
        P3, Q4 = L.positions(states), L.quaternions(states)
        P, Q = P3.tolist(), Q4.tolist()
        yaw = L.yaws(states)
        ids = L.vehicles
        if self._want(self.tf):
            tf = wire.frame_transforms(t_ns, self._children, P3, Q4)
            self._log_raw([self.tf], ["/tf"], [0], [tf], t_ns)
        want = [v for v, c in enumerate(self.poses) if self._want(c)]
        if want:
            msgs = wire.pose_in_frame(t_ns, P3[want], Q4[want])
            self._log_raw(self.poses, self._pose_topics, want, msgs, t_ns)
        if self._want(self.scene):
            _length, _width, height, off = L.box
            stamp = self._stamp(t_ns)
            entities = []
            for v, vid in enumerate(ids):
                y = 0.0 if yaw is None else float(yaw[v])
                c = (
                    P[v][0] + off * math.cos(y),
                    P[v][1] + off * math.sin(y),
                    P[v][2] + 0.5 * height,
                )
                cube = fm.CubePrimitive(
                    pose=self._pose(c, Q[v] if yaw is not None else None),
                    size=self._size,
                    color=self._colors[v],
                )
                text = fm.TextPrimitive(
                    pose=self._pose((P[v][0], P[v][1], P[v][2] + height + 0.1), None),
                    billboard=True,
                    font_size=14.0,
                    scale_invariant=True,
                    color=self._black,
                    text=vid,
                )
                entities.append(
                    fm.SceneEntity(
                        timestamp=stamp,
                        frame_id="world",
                        id=f"vehicle/{vid}",
                        cubes=[cube],
                        texts=[text],
                    )
                )
            self._log(self.scene, fm.SceneUpdate(entities=entities), t_ns)
        if self._want(self.links):
            pts = [
                fm.Point3(x=P[i][0], y=P[i][1], z=P[i][2] + 0.05)
                for f, j in L.pairs
                for i in (f, j)
            ]
            line = fm.LinePrimitive(
                type=fm.LinePrimitiveLineType.LineList,
                pose=self._pose((0.0, 0.0, 0.0), None),
                thickness=2.0,
                scale_invariant=True,
                points=pts,
                color=self._grey,
            )
            entity = fm.SceneEntity(
                timestamp=self._stamp(t_ns), frame_id="world", id="formation", lines=[line]
            )
            self._log(self.links, fm.SceneUpdate(entities=[entity]), t_ns)

    def log_plans(self, t: float, predicted: Array) -> None:
        """The predicted horizons of the update at ``t``.

        Parameters
        ----------
        t : float
            s.
        predicted : ndarray, shape (V, N + 1, n_x)
            As :meth:`Layout.horizon` gives them.
        """
        L = self.layout
        want = [v for v, c in enumerate(self.plans) if self._want(c)]
        if not want:
            return
        t_ns = ns(t)
        P, Q = L.positions(predicted[want]), L.quaternions(predicted[want])
        self._log_raw(self.plans, self._plan_topics, want, wire.poses_in_frame(t_ns, P, Q), t_ns)

    def log_stats(
        self, t: float, errors: Array, solve_times: Array, statuses: Sequence[Any]
    ) -> None:
        """Each vehicle's position error and its controller's solve time at the update at ``t``.

        Parameters
        ----------
        t : float
            s.
        errors : ndarray, shape (V, n_x)
        solve_times : ndarray, shape (C,)
            s.
        statuses : sequence of str, length C
        """
        L = self.layout
        t_ns = ns(t)
        pe = L.position_errors(errors).tolist()
        st = (1e3 * np.asarray(solve_times, float)).tolist()
        want = [v for v, c in enumerate(self.stats) if self._want(c)]
        msgs = []
        for v in want:
            c = L.controller_of[v]
            msg = {
                "t": float(t),
                "position_error": pe[v],
                "solve_time_ms": st[c],
                "status": str(statuses[c]),
                "controller": L.controllers[c],
            }
            msgs.append(json.dumps(msg).encode())
        self._log_raw(self.stats, self._stats_topics, want, msgs, t_ns)

    def log_obstacles(self, t: float = 0.0) -> None:
        """The obstacles (boxes and cylinders), frame-locked, kept for ever."""
        if not self._want(self.obstacles):
            return
        fm, L = self.fm, self.layout
        h = L.obstacle_height
        grey = self._color((0.5, 0.5, 0.5), 0.9)
        entities = []
        for j, ob in enumerate(L.obstacles):
            c = (float(ob["center"][0]), float(ob["center"][1]), 0.5 * h)
            if ob["shape"] == "circle":
                d = 2 * float(ob["radius"])
                prim: dict[str, Any] = {
                    "cylinders": [
                        fm.CylinderPrimitive(
                            pose=self._pose(c, None),
                            size=fm.Vector3(x=d, y=d, z=h),
                            bottom_scale=1.0,
                            top_scale=1.0,
                            color=grey,
                        )
                    ]
                }
            else:
                sx, sy = (float(s) for s in ob["size"][:2])
                prim = {
                    "cubes": [
                        fm.CubePrimitive(
                            pose=self._pose(c, None), size=fm.Vector3(x=sx, y=sy, z=h), color=grey
                        )
                    ]
                }
            entities.append(
                fm.SceneEntity(frame_id="world", id=f"obstacle/{j}", frame_locked=True, **prim)
            )
        self._log(self.obstacles, fm.SceneUpdate(entities=entities), ns(t))

    def close(self) -> None:
        """Unadvertise every channel."""
        every = [
            self.tf,
            *self.poses,
            self.scene,
            self.links,
            *self.plans,
            *self.stats,
            self.obstacles,
        ]
        for c in every:
            if c is not None:
                c.close()


def result_rows(times: Array, rate: float | None) -> NDArray[np.intp]:
    """Rows of ``times`` kept at most ``rate`` per simulated second (both ends kept).

    Examples
    --------
    >>> result_rows(np.linspace(0.0, 1.0, 11), 4.0).tolist()
    [0, 3, 6, 9, 10]
    """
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


def log_result(topics: FoxgloveTopics, r: Result, rows: NDArray[np.intp]) -> None:
    """Log a saved run on the topics: its states at ``rows``, every update's plans and stats."""
    L = topics.layout
    topics.log_obstacles(0.0)
    for k in rows:
        topics.log_states(float(r.times[k]), r.states[k])
    K = len(r.update_times)
    at = np.clip(np.searchsorted(r.times, r.update_times - 1e-9), 0, len(r.times) - 1)
    for k in range(K):
        t = float(r.update_times[k])
        x = r.states[at[k]]
        if topics.plans and r.plans.ndim == 4 and k < r.plans.shape[0]:
            pred = L.horizon(x, r.plans[k])
            if pred is not None:
                topics.log_plans(t, pred)
        topics.log_stats(t, r.errors[at[k]], r.solve_times[k], r.statuses[k])


__all__ = ["STATS_SCHEMA", "TOPICS", "FoxgloveTopics", "Layout", "log_result", "ns", "result_rows"]
