"""Controller families and the controller contract."""

from flotilla.control.base import (
    AssumedControl,
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
)
from flotilla.control.centralized import CentralizedMPC
from flotilla.control.condensed import CondensedProblem
from flotilla.control.drhc import DRHCController, DRHCSettings
from flotilla.control.prediction import PredictionModel
from flotilla.control.terminal import TerminalIngredients, terminal_ingredients

__all__ = [
    "AssumedControl",
    "CentralizedMPC",
    "CondensedProblem",
    "Controller",
    "DRHCController",
    "DRHCSettings",
    "Inbox",
    "MeasurementRequest",
    "Observation",
    "Plan",
    "PredictionModel",
    "TerminalIngredients",
    "terminal_ingredients",
]
