"""Simulation: plant, sensors, network, the loop, and its result.

:class:`Simulator` runs the control loop for any controllers; it needs an
:class:`ErrorModel` (the true error of each vehicle, for the log), :class:`Sensors`
and a :class:`Network` (:class:`FaultModel` for delay, loss, outages). For the metrics
of :mod:`flotilla.metrics`, give it the ``meta`` of
:func:`flotilla.families.make_meta` (a run made by :func:`flotilla.build.build` has it).
"""

from flotilla.sim.network import FaultModel, Network, Outage
from flotilla.sim.plant import Plant
from flotilla.sim.result import Result
from flotilla.sim.sensors import NoiseSpec, Sensors
from flotilla.sim.simulator import NOT_PLANNED, ErrorModel, Simulator

__all__ = [
    "NOT_PLANNED",
    "ErrorModel",
    "FaultModel",
    "Network",
    "NoiseSpec",
    "Outage",
    "Plant",
    "Result",
    "Sensors",
    "Simulator",
]
