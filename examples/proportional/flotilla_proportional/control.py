"""The control module of the example family: a proportional formation law (no optimization).

A leader steers its position to its reference, ``u = v_r(t) + k (r(t) − q)``; a follower
to its leader's position plus the offset, ``u = û_l + k (d(t) − (q − q_l))``, where ``û_l``
is the input its leader announced: an ``AssumedControl`` message holding its input for two
intervals (a message reaches the followers at the next update, one period late).
Single integrators ``q̇ = u``; ``speed_max`` bounds ‖u‖.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from flotilla.control import (
    AssumedControl,
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
    SolveStatus,
)
from flotilla.formation import OffsetSchedule, Reference


@dataclass(frozen=True)
class ProportionalSettings:
    """Gain ``k`` (1/s), the update period (s) and an optional speed bound (m/s)."""

    update_period: float
    gain: float = 1.0
    speed_max: float | None = None


class ProportionalController(Controller):
    """One vehicle's proportional law (module docstring): a leader with a reference, or a follower."""

    def __init__(self, vehicle: str, settings: ProportionalSettings, reference: Reference | None = None,
                 leader: str | None = None, offsets: OffsetSchedule | None = None) -> None:  # fmt: skip
        self.vehicles = (vehicle,)
        self.neighbors = () if leader is None else (leader,)
        self.update_period = settings.update_period
        self.s, self.reference, self.leader, self.offsets = settings, reference, leader, offsets

    def measurements(self) -> tuple[MeasurementRequest, ...]:
        """A leader measures its own state, a follower its state relative to its leader."""
        v = self.vehicles[0]
        if self.leader is None:
            return (MeasurementRequest("absolute", v),)
        return (MeasurementRequest("relative", v, self.leader),)

    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        """The law at time ``t``; the input is held for one update period and announced."""
        t0 = time.perf_counter()
        v, k = self.vehicles[0], self.s.gain
        if self.leader is None:
            assert self.reference is not None
            ref = self.reference.sample(t, self.update_period, 1)[0]
            q = observation.absolute[v]
            d = q.size
            u = ref[d:] + k * (ref[:d] - q)
        else:
            assert self.offsets is not None
            rel = observation.relative[(v, self.leader)]
            u_lead = inbox.assumed_controls(self.leader, t, 1, rel.size)[0]
            u = u_lead + k * (self.offsets.offset(v, t) - rel)
        speed = float(np.linalg.norm(u))
        if self.s.speed_max is not None and speed > self.s.speed_max:
            u = u * (self.s.speed_max / speed)
        msg = AssumedControl(v, t, self.update_period, np.repeat(u[None, :], 2, axis=0))
        return Plan(self.vehicles, t, u[None, None, :], 0.0, 0.0, SolveStatus.OPTIMAL,
                    time.perf_counter() - t0, messages=(msg,))  # fmt: skip
