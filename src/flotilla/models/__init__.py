"""Vehicle dynamics and their discretization."""

from flotilla.models.base import LinearModel, VehicleModel
from flotilla.models.discretize import rk4_step, zoh, zoh_cost
from flotilla.models.integrators import DoubleIntegrator, SingleIntegrator
from flotilla.models.relative import RelativePairModel

__all__ = [
    "DoubleIntegrator",
    "LinearModel",
    "RelativePairModel",
    "SingleIntegrator",
    "VehicleModel",
    "rk4_step",
    "zoh",
    "zoh_cost",
]
