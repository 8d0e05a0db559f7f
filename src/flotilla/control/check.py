"""A contract checker for controllers, in the spirit of Gymnasium's ``check_env``.

:func:`check_controller` drives one controller on its own through a few updates and
raises :class:`ContractError` at the first thing that breaks the contract of
:class:`~flotilla.control.base.Controller`:

- **declared**: ``vehicles`` is a non-empty tuple of distinct ids, ``neighbors`` a tuple of
  ids, ``update_period`` positive; ``measurements()`` returns
  :class:`~flotilla.control.base.MeasurementRequest` s (``"absolute"``, or
  ``"relative"`` with ``other``), the same at every call;
- **plan shapes and fields**: ``plan`` returns a :class:`~flotilla.control.base.Plan` for
  exactly ``vehicles`` at time ``t``, ``controls`` of shape ``(N, len(vehicles), n_u)``
  with ``N ≥ 1`` and finite entries, a :class:`~flotilla.solvers.base.SolveStatus`, a
  non-negative ``solve_time``, counts ``n_solves ≥ 0`` (0: an update that only
  initializes) and ``0 ≤ fallback_count ≤ max(n_solves, 1)``;
- **messages**: every message is an :class:`~flotilla.control.base.AssumedControl` sent by
  one of ``vehicles``, with ``dt > 0`` and finite ``controls`` of shape ``(n, n_u)``;
- **no exception on an infeasible problem**: states far from any feasible set (scaled by
  ``far``) give a plan, not an exception, with finite controls;
- **determinism**: a second controller built the same way (``twin``), fed the same
  observations, gives the same plans (cost, status, controls and messages; solve times
  aside);
- **reset**: after :meth:`~flotilla.control.base.Controller.reset` the controller repeats
  the plans of its first updates (up to rounding, ``rtol = 1e-9``);
- **messages are values**: what a plan sent does not change later (not even by ``reset``).

The controller sees only what it declared: absolute states of the vehicles it asks for,
relative states of the pairs it asks for, and an inbox of the messages that it and its
fellows sent (a neighbour never heard from, as the contract allows).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from flotilla.control.base import (
    AssumedControl,
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
)
from flotilla.models.base import Array, VehicleModel
from flotilla.solvers.base import SolveStatus


class ContractError(AssertionError):
    """A controller broke the contract of :class:`~flotilla.control.base.Controller`."""


def _fail(ctrl: Controller, what: str) -> ContractError:
    return ContractError(f"{type(ctrl).__name__} {getattr(ctrl, 'vehicles', '?')}: {what}")


def _observation(
    requests: Sequence[MeasurementRequest], states: Mapping[str, Array], t: float
) -> Observation:
    absolute: dict[str, Array] = {}
    relative: dict[tuple[str, str], Array] = {}
    for r in requests:
        if r.kind == "absolute":
            absolute[r.vehicle] = np.array(states[r.vehicle], float)
        else:
            assert r.other is not None
            relative[(r.vehicle, r.other)] = np.array(states[r.vehicle], float) - np.array(
                states[r.other], float
            )
    return Observation(t, absolute, relative)


def _check_declared(ctrl: Controller, model: VehicleModel, states: Mapping[str, Array]) -> tuple[MeasurementRequest, ...]:
    v = getattr(ctrl, "vehicles", None)
    if not isinstance(v, tuple) or not v or not all(isinstance(x, str) for x in v):
        raise _fail(ctrl, f"vehicles must be a non-empty tuple of str, got {v!r}")
    if len(set(v)) != len(v):
        raise _fail(ctrl, "vehicles lists a vehicle twice")
    n = getattr(ctrl, "neighbors", ())
    if not isinstance(n, tuple) or not all(isinstance(x, str) for x in n):
        raise _fail(ctrl, f"neighbors must be a tuple of str, got {n!r}")
    dt = getattr(ctrl, "update_period", None)
    if not isinstance(dt, int | float) or not (dt > 0 and math.isfinite(dt)):
        raise _fail(ctrl, f"update_period must be a positive number of seconds, got {dt!r}")
    req = ctrl.measurements()
    if not isinstance(req, tuple) or not all(isinstance(r, MeasurementRequest) for r in req):
        raise _fail(ctrl, "measurements() must return a tuple of MeasurementRequest")
    for r in req:
        if r.kind not in ("absolute", "relative"):
            raise _fail(ctrl, f"unknown measurement kind {r.kind!r}")
        if r.kind == "relative" and r.other is None:
            raise _fail(ctrl, f"the relative measurement of {r.vehicle!r} names no other vehicle")
        for who in (r.vehicle, r.other):
            if who is not None and who not in states:
                raise _fail(ctrl, f"measures vehicle {who!r}, which has no state in the check")
    if ctrl.measurements() != req:
        raise _fail(ctrl, "measurements() changed between two calls")
    return req


def _check_plan(ctrl: Controller, plan: object, t: float, n_u: int) -> Plan:
    if not isinstance(plan, Plan):
        raise _fail(ctrl, f"plan() must return a Plan, got {type(plan).__name__}")
    if tuple(plan.vehicles) != ctrl.vehicles:
        raise _fail(ctrl, f"the plan commands {plan.vehicles!r}, not its vehicles {ctrl.vehicles!r}")
    if not math.isclose(plan.t, t, rel_tol=0.0, abs_tol=1e-9):
        raise _fail(ctrl, f"the plan is stamped t = {plan.t}, the update was at t = {t}")
    u = np.asarray(plan.controls)
    want = (len(ctrl.vehicles), n_u)
    if u.ndim != 3 or u.shape[0] < 1 or u.shape[1:] != want:
        raise _fail(ctrl, f"plan.controls must have shape (N >= 1, {want[0]}, {want[1]}), got {u.shape}")
    if not np.isfinite(u).all():
        raise _fail(ctrl, "plan.controls has non-finite entries")
    if not isinstance(plan.status, SolveStatus):
        raise _fail(ctrl, f"plan.status must be a SolveStatus, got {plan.status!r}")
    if not (plan.solve_time >= 0.0 and math.isfinite(plan.solve_time)):
        raise _fail(ctrl, f"plan.solve_time must be finite and >= 0, got {plan.solve_time}")
    if plan.n_solves < 0 or not 0 <= plan.fallback_count <= max(plan.n_solves, 1):
        raise _fail(ctrl, f"n_solves = {plan.n_solves}, fallbacks = {plan.fallback_count}: need n_solves >= 0, 0 <= fallbacks <= max(n_solves, 1)")
    if not isinstance(plan.messages, tuple):
        raise _fail(ctrl, "plan.messages must be a tuple")
    for m in plan.messages:
        if not isinstance(m, AssumedControl):
            raise _fail(ctrl, f"a message must be an AssumedControl, got {type(m).__name__}")
        if m.sender not in ctrl.vehicles:
            raise _fail(ctrl, f"a message is sent as {m.sender!r}, not as one of its vehicles")
        c = np.asarray(m.controls)
        if not (m.dt > 0 and math.isfinite(m.dt)):
            raise _fail(ctrl, f"message dt must be positive, got {m.dt}")
        if c.ndim != 2 or c.shape[1] != n_u or not np.isfinite(c).all():
            raise _fail(ctrl, f"message controls must be finite, shape (n, {n_u}), got {c.shape}")
    return plan


def _close(a: object, b: object) -> bool:
    """Equal up to rounding (a solver set up again may differ in the last bits)."""
    x, y = np.asarray(a, float), np.asarray(b, float)
    return x.shape == y.shape and bool(np.allclose(x, y, rtol=1e-9, atol=1e-12, equal_nan=True))


@dataclass(frozen=True)
class _Sent:
    """A plan and copies of what it sent, taken when it was made."""

    plan: Plan
    sent: tuple[tuple[str, float, Array], ...]


def _same(a: _Sent, b: _Sent) -> bool:
    p, q = a.plan, b.plan
    if p.status != q.status or p.fallback != q.fallback:
        return False
    if not (_close(p.controls, q.controls) and _close(p.cost, q.cost)):
        return False
    if len(a.sent) != len(b.sent):
        return False
    return all(
        x[0] == y[0] and _close(x[1], y[1]) and _close(x[2], y[2]) for x, y in zip(a.sent, b.sent)
    )


def _drive(
    ctrl: Controller,
    requests: Sequence[MeasurementRequest],
    states: Sequence[Mapping[str, Array]],
    t0: float,
    n_u: int,
) -> list[_Sent]:
    """Plan at each of ``states`` in turn, feeding the controller its own last messages."""
    out: list[_Sent] = []
    heard: dict[str, AssumedControl] = {}
    for k, st in enumerate(states):
        t = t0 + k * ctrl.update_period
        obs = _observation(requests, st, t)
        try:
            plan = ctrl.plan(t, obs, Inbox(dict(heard)))
        except Exception as exc:
            raise _fail(ctrl, f"plan() raised {type(exc).__name__}: {exc}") from exc
        _check_plan(ctrl, plan, t, n_u)
        out.append(_Sent(plan, tuple((m.sender, m.t0, np.array(m.controls, float)) for m in plan.messages)))
        for m in plan.messages:
            heard[m.sender] = m
    return out


def _unchanged(ctrl: Controller, passes: Sequence[_Sent]) -> None:
    """Messages are values: what a controller sent must not change afterwards."""
    for k, p in enumerate(passes):
        for m, (_, _, c) in zip(p.plan.messages, p.sent):
            if not np.array_equal(np.asarray(m.controls), c):
                raise _fail(ctrl, f"a message sent at update {k} changed afterwards (it shares memory with the controller)")


def check_controller(
    controller: Controller,
    model: VehicleModel,
    states: Mapping[str, Array],
    updates: int = 3,
    t0: float = 0.0,
    seed: int = 0,
    far: float = 1e3,
    twin: Controller | None = None,
) -> None:
    """Check that ``controller`` keeps the controller contract (see the module docstring).

    The controller is used as given (its first plans are part of the check) and left
    reset.

    Parameters
    ----------
    controller : Controller
        A freshly built controller.
    model : VehicleModel
        The vehicles' dynamics (for ``n_x``, ``n_u``).
    states : mapping of str to ndarray, shape (n_x,)
        A state of every vehicle the controller measures (e.g. the initial states of
        the run it comes from).
    updates : int
        Updates per pass.
    t0 : float
        Time of the first update, s.
    seed : int
        Seeds the small random motion of the states between updates.
    far : float
        Scale of the far-away states of the infeasibility check.
    twin : Controller, optional
        A second, fresh controller built the same way: it must plan exactly as
        ``controller`` does. Without it determinism is checked through ``reset`` alone.

    Raises
    ------
    ContractError
        Naming the controller and what broke.
    """
    n_u = model.n_u
    base = {k: np.asarray(v, float).reshape(model.n_x) for k, v in states.items()}
    requests = _check_declared(controller, model, base)
    rng = np.random.default_rng(seed)
    seq = [base]
    for _ in range(updates - 1):
        seq.append({k: v + 0.01 * rng.standard_normal(v.shape) for k, v in seq[-1].items()})
    first = _drive(controller, requests, seq, t0, n_u)
    if twin is not None:
        if twin.vehicles != controller.vehicles:
            raise _fail(controller, f"the twin commands {twin.vehicles!r}")
        again = _drive(twin, requests, seq, t0, n_u)
        for k, (a, b) in enumerate(zip(first, again)):
            if not _same(a, b):
                raise _fail(controller, f"not deterministic: a twin given the same inputs planned differently at update {k}")
    controller.reset()
    _unchanged(controller, first)
    after = _drive(controller, requests, seq, t0, n_u)
    for k, (a, b) in enumerate(zip(first, after)):
        if not _same(a, b):
            raise _fail(controller, f"reset() does not forget the past: update {k} planned differently after it")
    controller.reset()
    _unchanged(controller, after)
    spread = {k: far * (1.0 + rng.standard_normal(v.shape)) for k, v in base.items()}
    _drive(controller, requests, [spread, spread], t0, n_u)
    controller.reset()


__all__ = ["ContractError", "check_controller"]
