"""Helpers the built-in families share (and plug-ins may use): models, initial states and paths of a scenario.

A family module never imports another family module; what two families need alike lives here.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flotilla.formation.paths import Circle, Ellipse, FigureEight, Line, Path, WaypointSpline
from flotilla.models.base import Array, LinearModel
from flotilla.models.integrators import DoubleIntegrator, SingleIntegrator
from flotilla.scenario import Scenario


def integrator_model(sc: Scenario) -> LinearModel:
    """The integrator model of a scenario."""
    if sc.model.type == "single_integrator":
        return SingleIntegrator(sc.model.dimension)
    return DoubleIntegrator(sc.model.dimension)


def integrator_states(sc: Scenario, model: LinearModel) -> Array:
    """Initial states of integrators, shape (n_vehicles, n_x)."""
    x0 = np.zeros((len(sc.vehicles), model.n_x))
    for k, v in enumerate(sc.vehicles):
        x0[k, list(model.position_indices)] = v.position
        if v.velocity is not None:
            x0[k, list(model.velocity_indices)] = v.velocity
    return x0


def make_path(spec: Any) -> Path:
    """The :class:`~flotilla.formation.paths.Path` of a ``[leaders.<id>.path]`` table."""
    t = spec.type
    if t == "figure_eight":
        return FigureEight(tuple(spec.center), tuple(spec.amplitude), spec.period, spec.phase)
    if t == "circle":
        return Circle(tuple(spec.center), spec.radius, spec.rate, spec.phase)
    if t == "ellipse":
        return Ellipse(tuple(spec.center), tuple(spec.radii), spec.rate, spec.phase)
    if t == "line":
        return Line(tuple(spec.start), tuple(spec.velocity))
    if t == "spline":
        w = np.asarray(spec.waypoints, float)
        return WaypointSpline(tuple(w[:, 0]), tuple(map(tuple, w[:, 1:])), spec.boundary)
    raise ValueError(f"unknown path type {t!r}")


__all__ = ["integrator_model", "integrator_states", "make_path"]
