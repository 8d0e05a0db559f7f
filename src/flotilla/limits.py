"""How much memory a scenario will ask for, estimated from its keys before anything is allocated.

:func:`estimate` reads a scenario dict (as parsed from TOML, before validation, so a
``[vehicles]`` generator is estimated before its vehicles are made) and adds up the
big allocations of a run:

- ``scenario``: the vehicles as Python objects (≈ 2 KB each);
- ``log``: states, errors and inputs at every plant step, kept as arrays and written to
  ``trajectory.parquet`` (≈ 40 B per logged number: T × V × (2 n_x + n_u + 1), with
  T = duration / update_period × substeps + 1 and substeps = update_period / plant_step),
  plus ≈ 100 B per number of the ``trajectory.csv`` rows (at most 100 000 rows);
- ``plans``: every controller's plan at every update (K × V × N × n_u numbers, kept
  with ``sim.keep_plans = "all"``, or ``"auto"`` while they take at most 512 MiB), and
  the per-update tables K × controllers × 14;
- ``qp``: the condensed local problems, ≈ 4 dense (N n_x) × (N n_u) blocks per
  controller (one (V N n_x) × (V N n_u) problem for the centralized controller).

:func:`check` refuses a scenario whose estimate exceeds :func:`memory_limit` (half of
the smallest of physical memory, the cgroup's ``memory.max`` and ``RLIMIT_AS``) in one
line naming the keys of the largest term and the estimate; ``allow_large=True``
(``--allow-large``) skips the check. Values that are not numbers are skipped here:
validation reports them.
"""

from __future__ import annotations

import math
import os
import resource
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flotilla.errors import ScenarioError

#: bytes per vehicle as Python objects (the scenario, its pydantic models, the TOML)
BYTES_PER_VEHICLE = 2048
#: bytes per logged number: the float64 arrays (states, errors, inputs) and their Parquet columns
BYTES_PER_LOGGED = 40
#: bytes per number of a ``trajectory.csv`` row (its Python float and its text)
BYTES_PER_CSV_NUMBER = 100
#: above this many trajectory rows (log times × vehicles) a run folder has no CSV tables,
#: only Parquet (at 10,000 vehicles and 21 log times the CSV took seconds and ~40 MB); the
#: one constant: :meth:`flotilla.sim.result.Result.save` imports it, the estimate counts it
CSV_MAX_ROWS = 100_000
#: ``sim.keep_plans = "auto"`` keeps the plans up to this size (the simulator and this estimate)
KEEP_PLANS_AUTO_BYTES = 512 * 2**20
#: followers from which ``controller.batch = "auto"`` batches (as ``flotilla.families.drhc.BATCH_MIN``)
BATCH_MIN = 64
#: the keys each term grows with
TERM_KEYS = {
    "scenario": "vehicles",
    "log": "vehicles, duration, controller.update_period, sim.plant_step",
    "plans": "vehicles, duration, controller.horizon, sim.keep_plans",
    "qp": "vehicles, controller.horizon, controller.update_period",
}


@dataclass(frozen=True)
class Estimate:
    """Bytes a run will allocate, by term, and the sizes they come from."""

    terms: dict[str, float]
    vehicles: int
    updates: float
    substeps: float
    horizon_steps: float

    @property
    def total(self) -> float:
        """Sum of the terms, bytes."""
        return sum(self.terms.values())

    @property
    def largest(self) -> str:
        """Name of the largest term."""
        return max(self.terms, key=lambda k: self.terms[k])


def gib(x: float) -> str:
    """Bytes as a short human string (``3.2 GiB``, ``1.5e+06 TiB``)."""
    for unit, size in (("TiB", 2.0**40), ("GiB", 2.0**30), ("MiB", 2.0**20)):
        if x >= size:
            v = x / size
            return f"{v:.3g} {unit}" if v < 1e4 else f"{v:.2e} {unit}"
    return f"{x / 1024:.3g} KiB"


def memory_limit() -> float:
    """Bytes a run may ask for: half of the smallest of physical memory, cgroup limit, RLIMIT_AS."""
    caps: list[float] = []
    try:
        caps.append(float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")))
    except (ValueError, OSError, AttributeError):
        pass
    for p in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(p).read_text().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < 2**60:
            caps.append(float(text))
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft not in (resource.RLIM_INFINITY, -1) and soft > 0:
        caps.append(float(soft))
    return 0.5 * min(caps) if caps else 4.0 * 2**30


def _num(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, int | float):
        return None
    v = float(x)
    return v if math.isfinite(v) and v > 0 else None


def _table(data: dict[str, Any], key: str) -> dict[str, Any]:
    v = data.get(key)
    return v if isinstance(v, dict) else {}


def estimate(data: dict[str, Any]) -> Estimate:
    """Estimate a scenario dict's allocations (bytes, by term); see the module docstring."""
    vs = data.get("vehicles")
    if isinstance(vs, list):
        V = max(len(vs), 1)
    elif isinstance(vs, dict):
        count = vs.get("count")
        V = int(count) + 1 if isinstance(count, int) and not isinstance(count, bool) and count > 0 else 1
    else:
        V = 1
    model = _table(data, "model")
    d = model.get("dimension", 1)
    d = d if isinstance(d, int) and not isinstance(d, bool) and 1 <= d <= 3 else 1
    mtype = model.get("type", "double_integrator")
    n_x = 3 if mtype == "unicycle" else (d if mtype == "single_integrator" else 2 * d)
    n_u = 2 if mtype == "unicycle" else d
    c = _table(data, "controller")
    delta = _num(c.get("update_period"))
    duration = _num(data.get("duration"))
    K = max(duration / delta, 1.0) if duration and delta else 1.0
    plant_step = _num(_table(data, "sim").get("plant_step"))
    S = max(delta / plant_step, 1.0) if delta and plant_step else 10.0
    ctype = c.get("type", "drhc")
    N = 1.0
    horizon = _num(c.get("horizon"))
    if horizon and delta:
        N = max(horizon / delta, 1.0)
    sub = {"fblin_mpc": ("fblin", "prediction_horizon", 5), "nmpc": ("nmpc", "prediction_horizon", 5),
           "fukushima": ("fukushima", "horizon", 3)}.get(str(ctype))  # fmt: skip
    if sub is not None:
        t = c.get(sub[0])
        h = _num(t.get(sub[1])) if isinstance(t, dict) else None
        N = max(N, h or float(sub[2]))
    T = K * S + 1
    plans = 8.0 * K * V * N * n_u
    keep = _table(data, "sim").get("keep_plans", "auto")
    if keep == "none" or (keep != "all" and plans > KEEP_PLANS_AUTO_BYTES):
        plans = 8.0 * V * N * n_u  # one update's, for the observer
    C = 1 if ctype == "centralized" else V
    batch = c.get("batch", "auto")
    if ctype == "drhc" and (batch == "always" or (batch == "auto" and V - 1 >= BATCH_MIN)) and (
        c.get("terminal_epsilon") is None and c.get("solver", "auto") in ("auto", "daqp") and not c.get("preview")
    ):
        C = 4  # the leader and a few batched groups (flotilla.families.drhc)
    per = V if ctype == "centralized" else 1  # vehicles per problem
    terms = {
        "scenario": float(BYTES_PER_VEHICLE * V),
        "log": float(BYTES_PER_LOGGED) * T * V * (2 * n_x + n_u + 1)
        + float(BYTES_PER_CSV_NUMBER) * min(T * V, CSV_MAX_ROWS) * (n_x + n_u + 2),
        "plans": plans + 8.0 * K * (14 * C + V),
        "qp": 8.0 * 4 * C * (per * N * n_x) * (per * N * n_u),
    }
    return Estimate(terms, V, K, S, N)


def check(data: dict[str, Any], allow_large: bool = False, limit: float | None = None) -> Estimate:
    """Raise ScenarioError when the estimate exceeds the limit (unless ``allow_large``); the estimate."""
    est = estimate(data)
    if allow_large:
        return est
    cap = memory_limit() if limit is None else limit
    if est.total > cap:
        big = est.largest
        raise ScenarioError(
            TERM_KEYS[big],
            f"the run would allocate about {gib(est.total)} ({big}: {gib(est.terms[big])}; "
            f"{est.vehicles} vehicles, {est.updates:.3g} updates × {est.substeps:.3g} plant steps, "
            f"horizon {est.horizon_steps:.3g} steps), over the limit of {gib(cap)} "
            "(half this machine's memory); pass --allow-large to run anyway",
        )
    return est


__all__ = ["Estimate", "check", "estimate", "gib", "memory_limit"]
