"""The controller contract: observations and messages in, a plan out.

A controller never reaches into another vehicle's object. All it knows of the
others arrives as :class:`AssumedControl` messages in its :class:`Inbox`; all it
knows of the world arrives as an :class:`Observation` built by the sensors from
the :class:`MeasurementRequest` s it declares. That is what lets the in-process
simulator and a multi-process runtime run the same controller objects.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from flotilla.solvers.base import SolveStatus

if TYPE_CHECKING:
    from flotilla.control.blocks import MessageBlock

Array = NDArray[np.float64]


@dataclass(frozen=True)
class MeasurementRequest:
    """One measurement a controller needs at each update.

    Parameters
    ----------
    kind : {"absolute", "relative"}
        ``"absolute"``: the full state of ``vehicle``; ``"relative"``: the state of
        ``vehicle`` minus that of ``other``.
    vehicle : str
    other : str, optional
        Required for ``"relative"``.
    """

    kind: str
    vehicle: str
    other: str | None = None

    @property
    def key(self) -> str | tuple[str, str]:
        """Key of the value in :class:`Observation`."""
        if self.kind == "relative":
            assert self.other is not None
            return (self.vehicle, self.other)
        return self.vehicle


@dataclass(frozen=True)
class Observation:
    """What a controller measured at time ``t``.

    Parameters
    ----------
    t : float
        Time, s.
    absolute : mapping of str to ndarray, shape (n_x,)
        Measured absolute states.
    relative : mapping of (str, str) to ndarray, shape (n_x,)
        Measured ``x_i − x_j``.
    """

    t: float
    absolute: Mapping[str, Array] = field(default_factory=dict)
    relative: Mapping[tuple[str, str], Array] = field(default_factory=dict)


@dataclass(frozen=True)
class AssumedControl:
    """The message of Algorithm 1: a vehicle's assumed control over the next horizon.

    Parameters
    ----------
    sender : str
        Vehicle id.
    t0 : float
        Time at which ``controls[0]`` starts, s.
    dt : float
        Duration of each control interval, s.
    controls : ndarray, shape (N, n_u)
        Piecewise-constant inputs on ``[t0 + k dt, t0 + (k+1) dt)``.
    seq : int
        Sender's update counter.
    """

    sender: str
    t0: float
    dt: float
    controls: Array
    seq: int = 0


class Inbox:
    """The latest message from each sender, as delivered by the network.

    Parameters
    ----------
    messages : mapping of str to AssumedControl
    """

    __slots__ = ("messages",)

    def __init__(self, messages: Mapping[str, AssumedControl] | None = None) -> None:
        self.messages: Mapping[str, AssumedControl] = messages or {}

    def assumed_controls(self, sender: str, t: float, n: int, n_u: int) -> Array:
        """Sender's assumed controls on ``[t, t + n dt)``, shape (n, n_u).

        A message that started earlier is shifted by whole intervals and padded
        with zeros (the zero tail of Algorithm 1); a sender never heard from is
        assumed to apply zero.
        """
        msg = self.messages.get(sender)
        if msg is None:
            return np.zeros((n, n_u))
        shift = int(round((t - msg.t0) / msg.dt))
        c = msg.controls
        if shift == 0 and c.shape[0] == n:
            return c
        out = np.zeros((n, n_u))
        if shift >= 0:
            tail = c[shift : shift + n]
            out[: tail.shape[0]] = tail
        return out


@dataclass(frozen=True)
class Plan:
    """The result of one controller update.

    Parameters
    ----------
    vehicles : tuple of str
        The vehicles this plan commands (one for a distributed controller).
    t : float
        Update time, s.
    controls : ndarray, shape (N, len(vehicles), n_u)
        Planned piecewise-constant inputs; ``controls[0]`` is applied until the next update.
    cost : float
        Optimal cost J* of the local problem (of the applied sequence after a fallback).
    stage_cost : float
        Part of ``cost`` accrued over the first interval.
    status : SolveStatus
    solve_time : float
        Wall time of computing the control and the outgoing messages (reading the
        observation and inbox, building the vectors, solving), s; diagnostics kept
        only for the metrics (``cost``, ``stage_cost``, ``error_norm``) are excluded.
    iterations : int
    fallback : bool
        True when the solve failed and the assumed control was applied instead.
    messages : tuple of AssumedControl
        To be sent to the neighbours.
    error_norm : float
        Largest ‖e‖ over the predicted horizon (for the ρ_max of Lemma 2).
    n_solves : int
        Local problems this plan solved (a batched controller solves one per vehicle).
    n_fallbacks : int, optional
        Local problems that fell back to their assumed control (default: ``int(fallback)``).
    block : MessageBlock, optional
        The outgoing messages as one array block (a batched controller driven with
        arrays, :mod:`flotilla.control.blocks`); ``messages`` is then empty.
    """

    vehicles: tuple[str, ...]
    t: float
    controls: Array
    cost: float
    stage_cost: float
    status: SolveStatus
    solve_time: float
    iterations: int = 0
    fallback: bool = False
    messages: tuple[AssumedControl, ...] = ()
    error_norm: float = 0.0
    n_solves: int = 1
    n_fallbacks: int | None = None
    block: MessageBlock | None = None

    @property
    def fallback_count(self) -> int:
        """Local problems of this plan that fell back."""
        return int(self.fallback) if self.n_fallbacks is None else self.n_fallbacks


class Controller(ABC):
    """A controller family's local problem.

    Implementers set :attr:`vehicles` (the vehicles it commands), :attr:`neighbors`
    (whose messages it reads) and implement :meth:`measurements` and :meth:`plan`.
    ``plan`` must depend only on its arguments and the controller's own past, and
    must not raise for an infeasible problem: it falls back and says so in the plan.
    """

    vehicles: tuple[str, ...]
    neighbors: tuple[str, ...] = ()
    update_period: float
    #: Bound on ‖u(s) − û(s)‖∞ after the first update (``inf`` when unconstrained).
    compatibility_bound: float = float("inf")
    #: Under the sequential schedule, also plan at update 0 (not only at one's turn).
    plans_at_start: bool = False

    @abstractmethod
    def measurements(self) -> tuple[MeasurementRequest, ...]:
        """The measurements this controller needs at every update."""

    @abstractmethod
    def plan(self, t: float, observation: Observation, inbox: Inbox) -> Plan:
        """Solve the local problem at update time ``t``."""

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget the past (assumed controls, warm starts)."""
