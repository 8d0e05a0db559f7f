"""The plant: true vehicle states, integrated between updates."""

from __future__ import annotations

import numpy as np

from flotilla.models.base import Array, LinearModel, VehicleModel
from flotilla.models.discretize import rk4_step


class Plant:
    """All vehicles' true states under held inputs.

    Linear models are advanced exactly (ZOH matrices for the step); others by RK4.

    Parameters
    ----------
    model : VehicleModel
    x0 : ndarray, shape (n_vehicles, n_x)
    step : float
        Integration and logging step, s.
    rk4_substeps : int
        RK4 steps per ``step`` for nonlinear models.
    """

    def __init__(self, model: VehicleModel, x0: Array, step: float, rk4_substeps: int = 1) -> None:
        self.model = model
        self.x = np.array(x0, dtype=float)
        self.step = float(step)
        self.rk4_substeps = rk4_substeps
        self._zoh: tuple[Array, Array] | None = None
        if isinstance(model, LinearModel):
            self._zoh = model.discretize(self.step)

    def advance(self, u: Array, dt: float | None = None) -> Array:
        """Advance every vehicle by one step (or ``dt``) with inputs ``u`` (n_vehicles, n_u)."""
        h = self.step if dt is None else dt
        if self._zoh is not None and dt is None:
            Ad, Bd = self._zoh
            self.x = self.x @ Ad.T + u @ Bd.T
        elif isinstance(self.model, LinearModel):
            Ad, Bd = self.model.discretize(h)
            self.x = self.x @ Ad.T + u @ Bd.T
        else:
            self.x = rk4_step(self.model.f, self.x, u, h, self.rk4_substeps)
        return self.x
