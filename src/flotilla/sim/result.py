"""What a run leaves behind: states, inputs, plans and solver statistics, typed and saveable."""

from __future__ import annotations

import csv
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flotilla.models.base import Array

_ARRAYS = (
    "times",
    "states",
    "inputs",
    "errors",
    "update_times",
    "costs",
    "stage_costs",
    "solve_times",
    "iterations",
    "fallbacks",
    "error_norms",
    "plans",
    "compat_excess",
)


@dataclass
class Result:
    """A simulated run.

    Attributes
    ----------
    vehicles : tuple of str
    state_names, input_names : tuple of str
    position_indices, velocity_indices : tuple of int
    controllers : tuple of tuple of str
        The vehicles each controller commands.
    times : ndarray, shape (T,)
        Log times, s.
    states : ndarray, shape (T, V, n_x)
        True states.
    inputs : ndarray, shape (T, V, n_u)
        Inputs applied from each log time on.
    errors : ndarray, shape (T, V, n_x)
        True tracking (leaders) or formation (followers) errors.
    update_times : ndarray, shape (K,)
    costs, stage_costs, solve_times, error_norms : ndarray, shape (K, C)
        Per update and controller: J*, its first-interval part, wall time (s), max ‖e‖.
    iterations : ndarray of int, shape (K, C)
    fallbacks : ndarray of int, shape (K, C)
        Local problems of each update and controller that fell back to the assumed control.
    statuses : ndarray of str, shape (K, C)
    plans : ndarray, shape (K, V, N, n_u)
        Each vehicle's planned inputs at each update.
    compat_excess : ndarray, shape (K, V)
        ``max |u(t_k) − û(t_k)| − δ²κ`` of the applied input (NaN where no bound applies).
    events : list of dict
    meta : dict
        Scenario name, weights and anything a metric needs.
    """

    vehicles: tuple[str, ...]
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    position_indices: tuple[int, ...]
    velocity_indices: tuple[int, ...]
    controllers: tuple[tuple[str, ...], ...]
    times: Array
    states: Array
    inputs: Array
    errors: Array
    update_times: Array
    costs: Array
    stage_costs: Array
    solve_times: Array
    iterations: Array
    fallbacks: Array
    statuses: Array
    error_norms: Array
    plans: Array
    compat_excess: Array
    events: list[dict[str, Any]] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)

    # -- tables ------------------------------------------------------------------------------
    def table(self) -> tuple[list[str], list[list[Any]]]:
        """The tidy trajectory table: one row per log time and vehicle.

        Returns
        -------
        header : list of str
            ``t``, ``vehicle``, state names (positions, velocities, ``theta``...), ``u_<input>``.
        rows : list of list
        """
        header = ["t", "vehicle", *self.state_names, *(f"u_{n}" for n in self.input_names)]
        rows: list[list[Any]] = []
        for k, t in enumerate(self.times):
            for v, vid in enumerate(self.vehicles):
                rows.append(
                    [float(t), vid, *map(float, self.states[k, v]), *map(float, self.inputs[k, v])]
                )
        return header, rows

    # -- persistence -------------------------------------------------------------------------
    def save(self, directory: str | Path) -> None:
        """Write ``trajectory.csv``, ``updates.csv``, ``result.npz`` and ``result.json`` atomically."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        header, rows = self.table()
        with atomic_write(d / "trajectory.csv") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            w.writerows([[f"{x:.10g}" if isinstance(x, float) else x for x in r] for r in rows])
        with atomic_write(d / "updates.csv") as fh:
            w = csv.writer(fh)
            w.writerow(
                [
                    "t",
                    "controller",
                    "cost",
                    "stage_cost",
                    "status",
                    "fallback",
                    "solve_time_ms",
                    "iterations",
                ]
            )
            for k, t in enumerate(self.update_times):
                for c, vs in enumerate(self.controllers):
                    w.writerow(
                        [
                            f"{t:.10g}",
                            "+".join(vs),
                            f"{self.costs[k, c]:.10g}",
                            f"{self.stage_costs[k, c]:.10g}",
                            self.statuses[k, c],
                            int(self.fallbacks[k, c]),
                            f"{1e3 * self.solve_times[k, c]:.6g}",
                            int(self.iterations[k, c]),
                        ]
                    )
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        arrays["statuses"] = self.statuses.astype(str)
        tmp = d / ".result.npz.tmp"
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        os.replace(tmp, d / "result.npz")
        info = {
            "vehicles": list(self.vehicles),
            "state_names": list(self.state_names),
            "input_names": list(self.input_names),
            "position_indices": list(self.position_indices),
            "velocity_indices": list(self.velocity_indices),
            "controllers": [list(c) for c in self.controllers],
            "events": self.events,
            "meta": self.meta,
        }
        with atomic_write(d / "result.json") as fh:
            json.dump(info, fh, indent=1, default=_json_default)

    @classmethod
    def load(cls, directory: str | Path) -> Result:
        """Read a run written by :meth:`save`."""
        d = Path(directory)
        info = json.loads((d / "result.json").read_text())
        with np.load(d / "result.npz") as z:
            arrays = {k: z[k] for k in z.files}
        return cls(
            vehicles=tuple(info["vehicles"]),
            state_names=tuple(info["state_names"]),
            input_names=tuple(info["input_names"]),
            position_indices=tuple(info["position_indices"]),
            velocity_indices=tuple(info["velocity_indices"]),
            controllers=tuple(tuple(c) for c in info["controllers"]),
            events=info["events"],
            meta=info["meta"],
            **arrays,
        )


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"cannot serialize {type(o).__name__}")


class atomic_write:
    """Context manager writing a text file under a temporary name, renamed on success.

    Parameters
    ----------
    path : str or Path
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def __enter__(self) -> Any:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self._tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", dir=self.path.parent)
        self._fh = os.fdopen(fd, "w", newline="")
        return self._fh

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self._fh.close()
        if exc_type is None:
            os.replace(self._tmp, self.path)
        else:
            os.unlink(self._tmp)
