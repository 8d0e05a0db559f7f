"""A formation: who follows whom, where each leader goes, and the desired offsets."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flotilla.formation.graph import LeaderFollowerGraph
from flotilla.formation.reference import OffsetSchedule, Reference
from flotilla.formation.stacked import StackedReferences
from flotilla.models.base import Array, VehicleModel

IntArray = NDArray[np.intp]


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

    def __post_init__(self) -> None:
        index = {v: k for k, v in enumerate(self.graph.vehicles)}
        followers = [v for v in self.graph.vehicles if not self.graph.is_leader(v)]
        leaders = [v for v in self.graph.vehicles if self.graph.is_leader(v)]
        object.__setattr__(self, "_fi", np.array([index[v] for v in followers], dtype=int))
        object.__setattr__(
            self, "_fj", np.array([index[self.graph.leader_of[v]] for v in followers], dtype=int)
        )
        object.__setattr__(self, "_li", np.array([index[v] for v in leaders], dtype=int))
        # every leader's reference at once (one gather per plant step, not one call per leader)
        object.__setattr__(self, "_refs", StackedReferences([self.references[v] for v in leaders]))
        tables = [
            np.array([o[v] for v in followers], float).reshape(len(followers), -1)
            if followers
            else np.zeros((0, 0))  # only leaders (e.g. the antipodal swap)
            for o in self.offsets.offsets
        ]
        object.__setattr__(self, "_offset_tables", tables)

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
        pos = list(model.position_indices)
        vel = list(model.velocity_indices)
        d = len(pos)
        fi: IntArray = self._fi  # type: ignore[attr-defined]
        fj: IntArray = self._fj  # type: ignore[attr-defined]
        e = np.empty_like(x)
        if fi.size:
            e[fi] = x[fi] - x[fj]
            table = self._offset_tables[self.offsets.phase_at(t)]  # type: ignore[attr-defined]
            e[fi[:, None], np.asarray(pos)[None, :]] -= table
        li: IntArray = self._li  # type: ignore[attr-defined]
        if li.size:
            ref = self._refs.states(t)  # type: ignore[attr-defined]
            c = np.zeros((li.size, x.shape[1]))
            c[:, pos] = ref[:, :d]
            if vel:
                c[:, vel] = ref[:, d : 2 * d]
            e[li] = x[li] - c
        return e
