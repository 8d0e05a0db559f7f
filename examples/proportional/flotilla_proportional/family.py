"""The family module of the example: scenario options, parts, metrics, registration."""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from flotilla.errors import ScenarioError
from flotilla.families import Family, FleetParts
from flotilla.families.common import integrator_model, integrator_states
from flotilla.families.drhc import make_formation
from flotilla.scenario import Scenario
from flotilla.sim import Result
from flotilla_proportional.control import ProportionalController, ProportionalSettings


class ProportionalOptions(BaseModel):
    """``[controller.options]`` of ``controller.type = "proportional"``."""

    model_config = ConfigDict(extra="forbid")
    gain: float = Field(1.0, gt=0.0)
    speed_max: float | None = Field(None, gt=0.0)


class ProportionalFamily(Family):
    """Leader-follower trees of single integrators under a proportional law."""

    name = "proportional"
    controller_types = ("proportional",)
    options = ProportionalOptions

    def check(self, sc: Scenario) -> None:
        """Single integrators only."""
        if sc.model.type != "single_integrator":
            raise ScenarioError("model.type", "the proportional family needs 'single_integrator'")

    def parts(self, sc: Scenario) -> FleetParts:
        """Integrators, the scenario's formation, one proportional controller per vehicle."""
        opt = self.settings(sc)
        s = ProportionalSettings(sc.controller.update_period, opt.gain, opt.speed_max)
        model, formation = integrator_model(sc), make_formation(sc)
        g = formation.graph
        controllers = [
            ProportionalController(v, s, reference=formation.references[v]) if g.is_leader(v)
            else ProportionalController(v, s, leader=g.leader_of[v], offsets=formation.offsets)
            for v in g.vehicles
        ]  # fmt: skip
        return FleetParts(model, formation, g.vehicles, integrator_states(sc, model), list(controllers),
                          pairs=list(g.pairs), leaders=list(g.roots), meta={"gain": opt.gain})  # fmt: skip

    def metrics(self, r: Result) -> dict[str, Any]:
        """``speed_max_used``: the largest speed commanded, m/s."""
        u = r.inputs[:-1]
        return {"speed_max_used": float(np.sqrt((u * u).sum(axis=-1)).max()) if u.size else 0.0}


#: what the entry point names (``flotilla_proportional.family:FAMILY``)
FAMILY = ProportionalFamily()
