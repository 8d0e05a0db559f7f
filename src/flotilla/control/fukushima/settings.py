"""The settings of the Fukushima family's followers: :class:`FukushimaSettings`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from flotilla.models.base import Array


@dataclass(frozen=True)
class FukushimaSettings:
    """Settings of one follower's local problem.

    Parameters
    ----------
    update_period : float
        δ, s (the sampling of the error model and the hold of ``w``).
    horizon : int
        N, steps (T = N δ).
    lam : float
        λ > 0 of ``ė = −λ e + w``, 1/s.
    eta : float
        η: bound on ``‖e(t_k)‖∞`` at every predicted sample (the feasibility constraint), m.
    terminal_bound : float, optional
        η_T: bound on ``‖e(t + T)‖∞`` (default η).
    psi : float
        ψ: safety distance between offset points in the ∞-norm, m.
    big_m : float
        Ψ, m.
    d : float
        Offset of the point ahead of the axle, m.
    R : ndarray, shape (2, 2)
        Weight on ``w``.
    w_max : float, optional
        Bound on ``‖w‖∞``, m/s (None: unbounded).
    collision : bool
        Impose the collision-avoidance constraints.
    encoding : {"paper", "log"}
        Four binaries per step and pair with ``Σ ≤ 3``, or two.
    solver : str
        MIQP backend: ``"daqp"``, ``"scip"`` or ``"enumerate"``.
    hold : {"exact", "linearizing"}
        How the plan becomes the ``(v, ω)`` held by the plant (module docstring).
    binary_weight : float
        ε of the ``ε b²`` cost of each binary (keeps ``H`` positive definite).
    solver_settings : mapping
        Passed to the backend.
    """

    update_period: float
    horizon: int = 3
    lam: float = 0.3
    eta: float = 0.6
    terminal_bound: float | None = None
    psi: float = 0.45
    big_m: float = 30.0
    d: float = 0.15
    R: Array = field(default_factory=lambda: np.eye(2))
    w_max: float | None = None
    collision: bool = True
    encoding: Literal["paper", "log"] = "paper"
    solver: str = "daqp"
    hold: Literal["exact", "linearizing"] = "exact"
    binary_weight: float = 1e-7
    solver_settings: Mapping[str, Any] = field(default_factory=dict)

    @property
    def eta_terminal(self) -> float:
        """η_T (η when not given)."""
        return self.eta if self.terminal_bound is None else self.terminal_bound


__all__ = ["FukushimaSettings"]
