"""The wire schema of :mod:`flotilla.runtime`: versioned msgspec structs over MessagePack.

Every message carries the schema version ``v``, the run id and the name of the
process that sent it, and is one of:

========================  ==================  =========================================
message                   key                 from → to
========================  ==================  =========================================
:class:`Ping`             ``…/<a>/measurement``  plant → agent ``a`` (readiness barrier)
:class:`Measurement`      ``…/<a>/measurement``  plant → agent ``a`` (one update)
:class:`Stop`             ``…/<a>/measurement``  plant → agent ``a``
:class:`Hello`            ``…/<a>/control``      agent → plant (ready, and whom it heard)
:class:`Control`          ``…/<a>/control``      agent → plant (the plan of one update)
:class:`Probe`            ``…/<v>/plan``         agent → its listeners (barrier)
:class:`PlanMessage`      ``…/<v>/plan``         agent → its listeners (an assumed control)
========================  ==================  =========================================

with ``…`` = ``flotilla/<run-id>``, ``<a>`` an agent (a controller process, named
after its first vehicle) and ``<v>`` a vehicle. Floats travel as IEEE doubles, so
an observation or a plan arrives bit for bit.

:func:`decode` never raises on bad input: it returns a :class:`Rejected` with the
reason (``oversized``, ``malformed``, ``version``, ``foreign_run``,
``unknown_sender``, ``non_finite``, ``bad_shape``), which the receiver counts and
drops. Every field a receiver uses is checked here: shapes against the scenario's
dimensions, every float finite, senders known, and a message class only one of the
:class:`~flotilla.control.base.AssumedControl` subclasses this process has loaded
(its families' message types: nothing is imported by name). The receivers check
what depends on who they are (the plant: a control's vehicles and plan length).

On the wire each payload is sealed (:mod:`flotilla.runtime.security`); these are the
sealed contents.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from flotilla.control.base import AssumedControl, Observation, Plan
from flotilla.solvers.base import SolveStatus

#: Version of this schema; a message of another version is rejected.
#: 2: sealed payloads, checked scalars, registered message classes only.
#: 3: DRHC messages may carry predicted positions (PredictedControl, keep-out).
SCHEMA_VERSION = 3
#: Default largest accepted payload, bytes.
MAX_MESSAGE_BYTES = 1 << 20


class _Msg(msgspec.Struct, frozen=True, tag_field="kind", forbid_unknown_fields=True):
    v: int
    run: str
    sender: str


class Ping(_Msg, frozen=True, tag="ping"):
    """Plant → agent: are you there? (answered by a :class:`Hello` and a :class:`Probe`)."""


class Stop(_Msg, frozen=True, tag="stop"):
    """Plant → agent: the run is over."""

    reason: str = ""


class Hello(_Msg, frozen=True, tag="hello"):
    """Agent → plant: ready, and the incarnation of every neighbour heard from.

    Attributes
    ----------
    incarnation : int
        0 for the first process of an agent, +1 per restart.
    heard : dict of str to int
        Neighbour vehicle → incarnation of its process last heard from.
    """

    incarnation: int
    heard: dict[str, int]


class Probe(_Msg, frozen=True, tag="probe"):
    """Agent → listeners, on a vehicle's plan key: proves the route during the barrier."""

    incarnation: int
    vehicle: str


class Measurement(_Msg, frozen=True, tag="measurement"):
    """Plant → agent: the observation of update ``k``.

    Attributes
    ----------
    k : int
        Update index.
    t : float
        Update time, s.
    absolute : dict of str to list of float
        Measured absolute states.
    relative : list of (str, str, list of float)
        Measured ``x_i − x_j``.
    expect : list of (str, int, int)
        Messages (sender vehicle, update index, count) published to this agent since
        its last measurement; the agent waits for them (up to its timeout).
    """

    k: int
    t: float
    absolute: dict[str, list[float]]
    relative: list[tuple[str, str, list[float]]]
    expect: list[tuple[str, int, int]]


class WireAssumed(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """An :class:`~flotilla.control.base.AssumedControl` on the wire.

    A family's message that subclasses it with extra scalar fields travels with its
    class (``cls``, ``module:qualname`` of a registered message type, see
    :func:`message_types`) and those fields (``extra``).
    """

    sender: str
    t0: float
    dt: float
    controls: list[list[float]]
    seq: int
    cls: str = ""
    extra: dict[str, float | int | bool | str | list[float]] = {}


class PlanMessage(_Msg, frozen=True, tag="plan"):
    """Agent → listeners: an assumed control, sent at update ``k`` (time ``t``)."""

    incarnation: int
    k: int
    t: float
    message: WireAssumed


class Control(_Msg, frozen=True, tag="control"):
    """Agent → plant: the plan of update ``k``, its diagnostics and the agent's counters.

    ``stats`` are cumulative for this incarnation; ``events`` are new since the
    previous control.
    """

    incarnation: int
    k: int
    t: float
    vehicles: list[str]
    controls: list[list[list[float]]]
    cost: float
    stage_cost: float
    status: str
    solve_time: float
    iterations: int
    fallback: bool
    n_solves: int
    n_fallbacks: int | None
    error_norm: float
    messages: list[WireAssumed]
    stats: dict[str, int]
    events: list[dict[str, str | float | None]]


Wire = Ping | Stop | Hello | Probe | Measurement | PlanMessage | Control

_ENCODER = msgspec.msgpack.Encoder()
_DECODER = msgspec.msgpack.Decoder(Wire)


@dataclass(frozen=True)
class Rejected:
    """A message that was dropped, and why."""

    reason: str
    detail: str = ""


def encode(msg: Wire) -> bytes:
    """Serialize a message."""
    return _ENCODER.encode(msg)


@dataclass(frozen=True)
class Expectations:
    """What a receiver knows before it decodes: the run, the senders, the sizes.

    Parameters
    ----------
    run : str
        This run's id.
    senders : collection of str
        Names a message may come from (agents, vehicles, ``"plant"``).
    n_x, n_u : int
        State and input dimensions.
    max_bytes : int
        Largest accepted payload.
    """

    run: str
    senders: frozenset[str]
    n_x: int
    n_u: int
    max_bytes: int = MAX_MESSAGE_BYTES


def decode(payload: bytes, exp: Expectations, sender: str | None = None) -> Wire | Rejected:
    """Deserialize and validate a message; never raises.

    Parameters
    ----------
    payload : bytes
    exp : Expectations
    sender : str, optional
        The sender the key names; a message claiming another is rejected.

    Examples
    --------
    >>> exp = Expectations("r1", frozenset({"plant"}), 2, 1)
    >>> decode(encode(Ping(SCHEMA_VERSION, "r1", "plant")), exp)
    Ping(v=3, run='r1', sender='plant')
    >>> decode(encode(Ping(SCHEMA_VERSION, "r2", "plant")), exp).reason
    'foreign_run'
    >>> decode(b"\\x00garbage", exp).reason
    'malformed'
    """
    if len(payload) > exp.max_bytes:
        return Rejected("oversized", f"{len(payload)} bytes")
    try:
        msg = _DECODER.decode(payload)
    except (msgspec.DecodeError, ValueError, TypeError, RecursionError) as e:
        return Rejected("malformed", str(e)[:200])
    if msg.v != SCHEMA_VERSION:
        return Rejected("version", f"schema version {msg.v}, expected {SCHEMA_VERSION}")
    if msg.run != exp.run:
        return Rejected("foreign_run", f"run {msg.run[:40]!r}")
    if msg.sender not in exp.senders or (sender is not None and msg.sender != sender):
        return Rejected("unknown_sender", f"sender {msg.sender[:40]!r}")
    try:
        _check(msg, exp)
    except _Bad as e:
        return Rejected(e.reason, e.detail)
    return msg


class _Bad(Exception):
    def __init__(self, reason: str, detail: str) -> None:
        self.reason, self.detail = reason, detail


def _finite(values: Iterable[float], what: str) -> None:
    for x in values:
        if not math.isfinite(x):
            raise _Bad("non_finite", what)


def _vector(v: list[float], n: int, what: str) -> None:
    if len(v) != n:
        raise _Bad("bad_shape", f"{what}: {len(v)} values, expected {n}")
    _finite(v, what)


def _assumed(m: WireAssumed, exp: Expectations) -> None:
    if m.sender not in exp.senders:
        raise _Bad("unknown_sender", f"assumed control of {m.sender[:40]!r}")
    if not (math.isfinite(m.t0) and math.isfinite(m.dt) and m.dt > 0):
        raise _Bad("non_finite", "t0/dt")
    if not m.controls:
        raise _Bad("bad_shape", "no controls")
    for row in m.controls:
        _vector(row, exp.n_u, "controls")
    if m.seq < 0:
        raise _Bad("bad_shape", "seq")
    if m.extra and not m.cls:
        raise _Bad("bad_shape", "extra fields without a message class")
    if m.cls:
        try:
            cls = message_class(m.cls)
        except ValueError as e:
            raise _Bad("malformed", str(e)) from None
        fields = getattr(cls, "__dataclass_fields__", {})
        for name, v in m.extra.items():
            if name in _BASE_FIELDS or name not in fields:
                raise _Bad("bad_shape", f"{m.cls[:60]} has no field {name[:40]!r}")
            default = fields[name].default
            if isinstance(default, bool | int | float | str) and not _same_kind(v, default):
                raise _Bad("bad_shape", f"{m.cls[:60]}.{name[:40]}: {type(v).__name__}")
            _finite(v if isinstance(v, list) else [v] if isinstance(v, float) else [], "extra")
        try:
            assumed(m)
        except (TypeError, ValueError) as e:
            raise _Bad("bad_shape", f"{m.cls[:60]}: {str(e)[:100]}") from None


def _same_kind(value: object, default: object) -> bool:
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(value, bool) and isinstance(default, bool)
    if isinstance(default, float):
        return isinstance(value, int | float)
    return type(value) is type(default)


def _check(msg: Wire, exp: Expectations) -> None:
    if isinstance(msg, Measurement):
        if not math.isfinite(msg.t) or msg.k < 0:
            raise _Bad("non_finite", "t")
        for name, vec in msg.absolute.items():
            _vector(vec, exp.n_x, f"absolute[{name[:40]}]")
        for _, _, vec in msg.relative:
            _vector(vec, exp.n_x, "relative")
    elif isinstance(msg, PlanMessage):
        if not math.isfinite(msg.t) or msg.k < 0:
            raise _Bad("non_finite", "t")
        _assumed(msg.message, exp)
    elif isinstance(msg, Control):
        if not math.isfinite(msg.t) or msg.k < 0:
            raise _Bad("non_finite", "t")
        if not msg.controls or not msg.vehicles:
            raise _Bad("bad_shape", "no controls")
        for step in msg.controls:
            if len(step) != len(msg.vehicles):
                raise _Bad("bad_shape", "controls per vehicle")
            for row in step:
                _vector(row, exp.n_u, "controls")
        # NaN means "not reported" (a family without a stage cost); an infinity is never valid
        _finite((msg.solve_time,), "solve_time")
        for x in (msg.cost, msg.stage_cost, msg.error_norm):
            if math.isinf(x):
                raise _Bad("non_finite", "cost/stage_cost/error_norm")
        if msg.iterations < 0 or msg.n_solves < 0 or msg.incarnation < 0:
            raise _Bad("bad_shape", "negative counter")
        try:
            SolveStatus(msg.status)
        except ValueError:
            raise _Bad("malformed", f"status {msg.status[:40]!r}") from None
        for m in msg.messages:
            _assumed(m, exp)
        for e in msg.events:
            for v in e.values():
                if isinstance(v, float) and not math.isfinite(v):
                    raise _Bad("non_finite", "events")


# -- conversions ---------------------------------------------------------------------------------
_BASE_FIELDS = ("sender", "t0", "dt", "controls", "seq")


def message_types() -> dict[str, type[AssumedControl]]:
    """The registered message types: the :class:`AssumedControl` subclasses loaded here.

    A process that built a scenario has loaded its families' controllers (flotilla's, or a
    registered family of another package) and so their message classes; nothing is
    imported because a message names it.
    """
    out: dict[str, type[AssumedControl]] = {}
    todo = list(AssumedControl.__subclasses__())
    while todo:
        cls = todo.pop()
        todo.extend(cls.__subclasses__())
        out[f"{cls.__module__}:{cls.__qualname__}"] = cls
    return out


def message_class(path: str) -> type[AssumedControl]:
    """The registered message type named ``module:qualname`` (see :func:`message_types`)."""
    cls = message_types().get(path)
    if cls is None:
        raise ValueError(f"message class {path[:80]!r} is not a registered message type")
    return cls


def wire_assumed(m: AssumedControl) -> WireAssumed:
    """An assumed control for the wire (a subclass keeps its class and extra fields)."""
    cls, extra = "", {}
    if type(m) is not AssumedControl:
        cls = f"{type(m).__module__}:{type(m).__qualname__}"
        for name in getattr(m, "__dataclass_fields__", {}):
            if name not in _BASE_FIELDS:
                value = getattr(m, name)
                if isinstance(value, np.ndarray):
                    value = value.astype(float).ravel().tolist()
                extra[name] = value.item() if isinstance(value, np.generic) else value
    return WireAssumed(
        m.sender, float(m.t0), float(m.dt), np.asarray(m.controls).tolist(), int(m.seq), cls, extra
    )


def assumed(m: WireAssumed) -> AssumedControl:
    """An assumed control from the wire (of its own class when it names one)."""
    cls = message_class(m.cls) if m.cls else AssumedControl
    extra = {k: np.array(v, dtype=float) if isinstance(v, list) else v for k, v in m.extra.items()}
    return cls(m.sender, m.t0, m.dt, np.array(m.controls, dtype=float), m.seq, **extra)


def measurement(
    run: str, k: int, obs: Observation, expect: list[tuple[str, int, int]]
) -> Measurement:
    """The message carrying an observation."""
    return Measurement(
        SCHEMA_VERSION,
        run,
        "plant",
        k,
        float(obs.t),
        {v: np.asarray(x).tolist() for v, x in obs.absolute.items()},
        [(a, b, np.asarray(x).tolist()) for (a, b), x in obs.relative.items()],
        expect,
    )


def observation(m: Measurement) -> Observation:
    """The observation a measurement carries."""
    return Observation(
        m.t,
        {v: np.array(x, dtype=float) for v, x in m.absolute.items()},
        {(a, b): np.array(x, dtype=float) for a, b, x in m.relative},
    )


def control(
    run: str,
    agent: str,
    incarnation: int,
    k: int,
    plan: Plan,
    stats: Mapping[str, int],
    events: list[dict[str, Any]],
) -> Control:
    """The message carrying a plan to the plant."""
    return Control(
        SCHEMA_VERSION,
        run,
        agent,
        incarnation,
        k,
        float(plan.t),
        list(plan.vehicles),
        np.asarray(plan.controls, dtype=float).tolist(),
        float(plan.cost),
        float(plan.stage_cost),
        plan.status.value,
        float(plan.solve_time),
        int(plan.iterations),
        bool(plan.fallback),
        int(getattr(plan, "n_solves", 1)),
        getattr(plan, "n_fallbacks", None),
        float(plan.error_norm),
        [wire_assumed(m) for m in plan.messages],
        dict(stats),
        [_event(e) for e in events],
    )


def _event(e: Mapping[str, Any]) -> dict[str, str | float | None]:
    out: dict[str, str | float | None] = {}
    for key, value in e.items():
        if value is None or isinstance(value, str):
            out[key] = value
        elif isinstance(value, int | float):
            out[key] = float(value)
        else:
            out[key] = str(value)
    return out


def plan(m: Control) -> Plan:
    """The plan a control message carries (the plant's copy of the agent's plan)."""
    kwargs: dict[str, Any] = {}
    fields = getattr(Plan, "__dataclass_fields__", {})
    if "n_solves" in fields:
        kwargs["n_solves"] = m.n_solves
    if "n_fallbacks" in fields:
        kwargs["n_fallbacks"] = m.n_fallbacks
    return Plan(
        vehicles=tuple(m.vehicles),
        t=m.t,
        controls=np.array(m.controls, dtype=float),
        cost=m.cost,
        stage_cost=m.stage_cost,
        status=SolveStatus(m.status),
        solve_time=m.solve_time,
        iterations=m.iterations,
        fallback=m.fallback,
        messages=tuple(assumed(a) for a in m.messages),
        error_norm=m.error_norm,
        **kwargs,
    )


__all__ = [
    "MAX_MESSAGE_BYTES",
    "SCHEMA_VERSION",
    "Control",
    "Expectations",
    "Hello",
    "Measurement",
    "Ping",
    "PlanMessage",
    "Probe",
    "Rejected",
    "Stop",
    "WireAssumed",
    "decode",
    "encode",
]
