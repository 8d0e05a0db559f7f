"""Relative pair models: ``x_ij = x_i − x_j`` driven by ``u_i`` and ``u_j``."""

from __future__ import annotations

from typing import Any

import numpy as np

from flotilla.models.base import Array, LinearModel, VehicleModel


class RelativePairModel(VehicleModel):
    """Dynamics of the relative state of two identical vehicles.

    For identical linear vehicles ``x_ij' = A x_ij + B u_i − B u_j``. The input of
    this model is ``(u_i, u_j)`` stacked.

    Parameters
    ----------
    base : LinearModel
        The model of each of the two vehicles.
    """

    def __init__(self, base: LinearModel) -> None:
        if not base.linear:
            raise ValueError("relative pair models are defined for linear vehicle models")
        self.base = base
        self.state_names = tuple(f"{s}_rel" for s in base.state_names)
        self.input_names = tuple(f"{s}_i" for s in base.input_names) + tuple(
            f"{s}_j" for s in base.input_names
        )
        self.position_indices = base.position_indices
        self.velocity_indices = base.velocity_indices
        self.linear = True
        self.A = base.A.copy()
        self.B_self = base.B.copy()
        self.B_other = -base.B

    @property
    def B(self) -> Array:
        """Input matrix for the stacked input ``(u_i, u_j)``."""
        return np.hstack([self.B_self, self.B_other])

    def f(self, x: Array, u: Array) -> Array:
        m = self.base.n_u
        u = np.asarray(u)
        return np.asarray(x) @ self.A.T + u[..., :m] @ self.B_self.T + u[..., m:] @ self.B_other.T

    def f_casadi(self, x: Any, u: Any) -> Any:
        m = self.base.n_u
        return self.base.f_casadi(x, u[:m]) - self.base.f_casadi(x * 0, u[m:])
