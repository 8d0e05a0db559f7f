"""A formation: who follows whom, where each leader goes, and the desired offsets."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from flotilla.formation.graph import LeaderFollowerGraph
from flotilla.formation.reference import OffsetSchedule, Reference
from flotilla.models.base import Array, VehicleModel


@dataclass(frozen=True)
class Formation:
    """Graph, leader references and desired offsets.

    Parameters
    ----------
    graph : LeaderFollowerGraph
    references : mapping of str to Reference
        One per leader (root of the graph).
    offsets : OffsetSchedule
        Desired ``q_i − q_leader(i)`` of every follower, in phases.
    """

    graph: LeaderFollowerGraph
    references: Mapping[str, Reference]
    offsets: OffsetSchedule

    def errors(self, t: float, x: Array, model: VehicleModel) -> Array:
        """True error of every vehicle at time ``t``.

        A leader's error is ``x_i − x_i^c(t)``; a follower's ``x_i − x_j − x_ij^c(t)``
        (desired relative velocity zero).

        Parameters
        ----------
        t : float
        x : ndarray, shape (n_vehicles, n_x)
        model : VehicleModel

        Returns
        -------
        ndarray, shape (n_vehicles, n_x)
        """
        index = {v: k for k, v in enumerate(self.graph.vehicles)}
        pos = list(model.position_indices)
        vel = list(model.velocity_indices)
        d = len(pos)
        e = np.empty_like(x)
        for k, v in enumerate(self.graph.vehicles):
            c = np.zeros(x.shape[1])
            if self.graph.is_leader(v):
                ref = self.references[v].sample(t, 1.0, 1)[0]
                c[pos] = ref[:d]
                if vel:
                    c[vel] = ref[d : 2 * d]
                e[k] = x[k] - c
            else:
                c[pos] = self.offsets.offset(v, t)
                e[k] = x[k] - x[index[self.graph.leader_of[v]]] - c
        return e
