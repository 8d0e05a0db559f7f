"""Controller families and the controller contract.

The contract (:mod:`flotilla.control.base`): a :class:`Controller` declares the
:class:`MeasurementRequest` s it needs and, at each update, turns an :class:`Observation`
and an :class:`Inbox` of the neighbours' :class:`AssumedControl` messages into a
:class:`Plan` (controls of shape ``(N, len(vehicles), n_u)``, cost, :class:`SolveStatus`,
the messages to send). :func:`check_controller` checks a controller against it.

Families: :class:`DRHCController` (and :class:`BatchedDRHC` for many followers),
:class:`CentralizedMPC` / :class:`SparseCentralizedMPC`, :class:`ConsensusController`,
:class:`FBLinMPCController` (with :class:`APFSettings` potential fields),
:class:`NMPCController`, :class:`FukushimaFollower`. Terminal ingredients:
:func:`terminal_ingredients` (continuous model, input held) and :func:`discrete_terminal`.
"""

from flotilla.control.base import (
    AssumedControl,
    Controller,
    Inbox,
    MeasurementRequest,
    Observation,
    Plan,
)
from flotilla.control.check import ContractError, check_controller
from flotilla.control.consensus.controller import (
    ConsensusController,
    ConsensusLaw,
    ConsensusSettings,
    TargetMotion,
)
from flotilla.control.drhc.batched import BatchedDRHC
from flotilla.control.drhc.centralized import CentralizedMPC, SparseCentralizedMPC
from flotilla.control.drhc.controller import DRHCController
from flotilla.control.drhc.structure import DRHCSettings
from flotilla.control.fukushima.controller import FukushimaFollower, VirtualLeader
from flotilla.control.fukushima.miqp import LocalMIQP
from flotilla.control.fukushima.settings import FukushimaSettings
from flotilla.control.mpc.condensed import CondensedProblem
from flotilla.control.mpc.prediction import PredictionModel
from flotilla.control.mpc.terminal import (
    TerminalIngredients,
    discrete_terminal,
    terminal_ingredients,
)
from flotilla.control.wheeled.apf import APFSettings, PotentialFieldCorrection
from flotilla.control.wheeled.fblin_mpc import FBLinMPCController, FBLinMPCSettings
from flotilla.control.wheeled.nmpc import NMPCController, NMPCSettings
from flotilla.solvers.base import SolveStatus

__all__ = [
    "APFSettings",
    "AssumedControl",
    "BatchedDRHC",
    "CentralizedMPC",
    "CondensedProblem",
    "ConsensusController",
    "ConsensusLaw",
    "ConsensusSettings",
    "ContractError",
    "Controller",
    "DRHCController",
    "DRHCSettings",
    "FBLinMPCController",
    "FBLinMPCSettings",
    "FukushimaFollower",
    "FukushimaSettings",
    "Inbox",
    "LocalMIQP",
    "MeasurementRequest",
    "NMPCController",
    "NMPCSettings",
    "Observation",
    "Plan",
    "PotentialFieldCorrection",
    "PredictionModel",
    "SolveStatus",
    "SparseCentralizedMPC",
    "TargetMotion",
    "TerminalIngredients",
    "VirtualLeader",
    "check_controller",
    "discrete_terminal",
    "terminal_ingredients",
]
