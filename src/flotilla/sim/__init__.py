"""Simulation: plant, sensors, network, the loop, and its result."""

from flotilla.sim.network import Network
from flotilla.sim.plant import Plant
from flotilla.sim.result import Result
from flotilla.sim.sensors import NoiseSpec, Sensors
from flotilla.sim.simulator import Simulator

__all__ = ["Network", "NoiseSpec", "Plant", "Result", "Sensors", "Simulator"]
