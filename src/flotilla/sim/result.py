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

from flotilla.limits import CSV_MAX_ROWS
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
        """Write the run's files atomically.

        - ``trajectory.parquet`` and ``updates.parquet`` always (the tidy tables of
          :meth:`table` and :meth:`updates_table`; the trajectory also has the errors,
          ``e_<state>``);
        - ``trajectory.csv`` and ``updates.csv`` beside them while the trajectory has at
          most :data:`CSV_MAX_ROWS` rows (log times × vehicles);
        - ``result.npz`` (every array, so that :meth:`load` restores the run exactly) and
          ``result.json``. Above :data:`CSV_MAX_ROWS` the trajectory arrays live only in
          ``trajectory.parquet`` and the npz is not compressed (it is mostly the plans).
        """
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        large = self.states.shape[0] * self.states.shape[1] > CSV_MAX_ROWS
        write_parquet(d / "trajectory.parquet", self.trajectory_columns())
        write_parquet(d / "updates.parquet", self.updates_table())
        if not large:
            header, rows = self.table()
            with atomic_write(d / "trajectory.csv") as fh:
                w = csv.writer(fh)
                w.writerow(header)
                w.writerows([[f"{x:.10g}" if isinstance(x, float) else x for x in r] for r in rows])
            with atomic_write(d / "updates.csv") as fh:
                w = csv.writer(fh)
                w.writerow(list(UPDATE_COLUMNS))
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
        else:
            for name in ("trajectory.csv", "updates.csv"):  # a stale table of an earlier run
                (d / name).unlink(missing_ok=True)
        arrays = {
            name: getattr(self, name) for name in _ARRAYS if not (large and name in _TRAJECTORY)
        }
        arrays["statuses"] = self.statuses.astype(str)
        tmp = d / ".result.npz.tmp"
        with open(tmp, "wb") as fh:
            (np.savez if large else np.savez_compressed)(fh, **arrays)
        os.replace(tmp, d / "result.npz")
        info = {
            "vehicles": list(self.vehicles),
            "state_names": list(self.state_names),
            "input_names": list(self.input_names),
            "position_indices": list(self.position_indices),
            "velocity_indices": list(self.velocity_indices),
            "controllers": [list(c) for c in self.controllers],
            "meta": self.meta,
        }
        # indented, except the events: one array on one line, by the C encoder (json.dump with
        # an indent runs the pure-Python one: the 230,000 events of a 10,000-vehicle run at 30 %
        # loss took 1.1 s); the same JSON
        head = json.dumps(info, indent=1, default=_json_default)
        events = json.dumps(self.events, default=_json_default)
        with atomic_write(d / "result.json") as fh:
            fh.write(f'{head[:-2]},\n "events": {events}\n}}\n')

    def trajectory_columns(self) -> dict[str, Any]:
        """The trajectory table as columns: ``t``, ``vehicle``, states, ``u_<input>``, ``e_<state>``."""
        T, V, _ = self.states.shape
        cols: dict[str, Any] = {
            "t": np.repeat(self.times, V),
            "vehicle": (np.tile(np.arange(V), T), list(self.vehicles)),  # codes, names
        }
        for i, name in enumerate(self.state_names):
            cols[name] = self.states[:, :, i].ravel()
        for i, name in enumerate(self.input_names):
            cols[f"u_{name}"] = self.inputs[:, :, i].ravel()
        for i, name in enumerate(self.state_names):
            cols[f"e_{name}"] = self.errors[:, :, i].ravel()
        return cols

    def updates_table(self) -> dict[str, Any]:
        """The updates table as columns (one row per update and controller), as ``updates.csv``."""
        K, C = self.costs.shape
        names = ["+".join(vs) for vs in self.controllers]
        return {
            "t": np.repeat(self.update_times, C),
            "controller": (np.tile(np.arange(C), K), names),
            "cost": self.costs.ravel(),
            "stage_cost": self.stage_costs.ravel(),
            "status": self.statuses.astype(str).ravel().tolist(),
            "fallback": self.fallbacks.astype(np.int64).ravel(),
            "solve_time_ms": 1e3 * self.solve_times.ravel(),
            "iterations": self.iterations.astype(np.int64).ravel(),
        }

    @classmethod
    def load(cls, directory: str | Path) -> Result:
        """Read a run written by :meth:`save` (small or large: npz, or npz and Parquet)."""
        d = Path(directory)
        info = json.loads((d / "result.json").read_text())
        with np.load(d / "result.npz") as z:
            arrays = {k: z[k] for k in z.files}
        if "states" not in arrays:  # a large run: the trajectory arrays are in the Parquet file
            arrays.update(
                _trajectory_arrays(
                    d / "trajectory.parquet",
                    len(info["vehicles"]),
                    info["state_names"],
                    info["input_names"],
                )
            )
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


#: columns of ``updates.csv`` / ``updates.parquet``
UPDATE_COLUMNS = (
    "t",
    "controller",
    "cost",
    "stage_cost",
    "status",
    "fallback",
    "solve_time_ms",
    "iterations",
)
#: columns that are names, even when they look like numbers (vehicle "12")
_TEXT_COLUMNS = ("vehicle", "controller", "status")
#: arrays kept in ``trajectory.parquet`` only, for a large run
_TRAJECTORY = ("times", "states", "inputs", "errors")


def write_parquet(path: str | Path, columns: dict[str, Any]) -> Path:
    """Write columns as a Parquet file (zstd; dictionary-encoded text), atomically.

    A column given as ``(codes, names)`` is written as a dictionary-encoded string column.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = {}
    text: list[str] = []
    for name, col in columns.items():
        if isinstance(col, tuple | list):
            text.append(name)
        if isinstance(col, tuple):
            codes, names = col
            arrays[name] = pa.DictionaryArray.from_arrays(
                _arrow(np.asarray(codes, dtype=np.int32)), _arrow_strings(list(names))
            )
        elif isinstance(col, list):
            arrays[name] = _arrow_strings(col)
        else:
            arrays[name] = _arrow(np.asarray(col))
    table = pa.Table.from_arrays(list(arrays.values()), names=list(arrays))
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", dir=p.parent)
    os.close(fd)
    try:
        # dictionary pages for the text columns only: trying them on every float column
        # took half the write time of a 10,000-vehicle trajectory
        pq.write_table(table, tmp, compression="zstd", use_dictionary=text)
        os.replace(tmp, p)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return p


def _arrow(a: np.ndarray) -> Any:
    """A numeric NumPy array as an Arrow array, zero-copy (``pa.array`` would import pandas)."""
    import pyarrow as pa

    types = {"f8": pa.float64(), "i8": pa.int64(), "i4": pa.int32()}
    a = np.ascontiguousarray(a)
    kind = f"{a.dtype.kind}{a.dtype.itemsize}"
    if kind not in types:
        a = a.astype(np.float64)
        kind = "f8"
    return pa.Array.from_buffers(types[kind], a.size, [None, pa.py_buffer(a)])


def _arrow_strings(values: list[str]) -> Any:
    """A list of str as an Arrow string array (offsets and UTF-8 bytes)."""
    import pyarrow as pa

    encoded = [v.encode("utf-8") for v in values]
    offsets = np.zeros(len(encoded) + 1, dtype=np.int32)
    offsets[1:] = np.cumsum([len(e) for e in encoded])
    data = b"".join(encoded)
    return pa.Array.from_buffers(
        pa.string(), len(encoded), [None, pa.py_buffer(offsets), pa.py_buffer(data)]
    )


def read_table(path: str | Path) -> dict[str, np.ndarray]:
    """A run table (``trajectory`` or ``updates``) as columns, from ``.parquet`` or ``.csv``.

    ``path`` may name either file, or the table without suffix (Parquet is preferred).
    String columns come back as arrays of str, numbers as float or int arrays.
    """
    p = Path(path)
    if p.suffix not in (".parquet", ".csv"):
        p = (
            p.with_suffix(".parquet")
            if p.with_suffix(".parquet").exists()
            else p.with_suffix(".csv")
        )
    if p.suffix == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(p)
        out: dict[str, np.ndarray] = {}
        for name in table.column_names:
            col = table.column(name)
            if str(col.type).startswith("dictionary") or str(col.type) == "string":
                out[name] = np.asarray(col.to_pylist(), dtype=str)
            else:
                out[name] = col.to_numpy()
        return out
    with open(p, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    out = {}
    for i, name in enumerate(header):
        values = [r[i] for r in body]
        if name in _TEXT_COLUMNS:
            out[name] = np.asarray(values, dtype=str)
            continue
        try:
            out[name] = np.asarray(values, dtype=float)
        except ValueError:
            out[name] = np.asarray(values, dtype=str)
    return out


def _trajectory_arrays(
    path: Path, V: int, state_names: list[str], input_names: list[str]
) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    t = table.column("t").to_numpy()
    T = t.size // V if V else 0

    def stack(names: list[str]) -> np.ndarray:
        cols = [table.column(n).to_numpy().reshape(T, V) for n in names]
        return np.stack(cols, axis=2) if cols else np.zeros((T, V, 0))

    return {
        "times": t.reshape(T, V)[:, 0].copy(),
        "states": stack(state_names),
        "inputs": stack([f"u_{n}" for n in input_names]),
        "errors": stack([f"e_{n}" for n in state_names]),
    }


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
