"""Sensors: absolute and relative measurements with seeded Gaussian noise."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flotilla.control.base import MeasurementRequest, Observation
from flotilla.models.base import Array, VehicleModel


@dataclass(frozen=True)
class NoiseSpec:
    """Standard deviations of zero-mean white Gaussian measurement noise.

    Parameters
    ----------
    position : float
        On every position component, m.
    velocity : float
        On every velocity component, m/s.
    """

    position: float = 0.0
    velocity: float = 0.0


class Sensors:
    """Turns true states into the observations each controller asks for.

    Each vehicle owns its random generator (spawned from the run's seed), so
    what one vehicle measures does not depend on the order in which other
    vehicles are served.

    Parameters
    ----------
    model : VehicleModel
    vehicles : sequence of str
    absolute, relative : NoiseSpec
        Noise on absolute and on relative measurements.
    seed : int
    """

    def __init__(
        self,
        model: VehicleModel,
        vehicles: Sequence[str],
        absolute: NoiseSpec,
        relative: NoiseSpec,
        seed: int,
    ) -> None:
        self.vehicles = tuple(vehicles)
        self.index = {v: k for k, v in enumerate(self.vehicles)}
        # vehicle k's generator is child k of SeedSequence(seed) (what ``spawn`` gives),
        # made at its first draw: a noise-free fleet of 100,000 never builds one
        self._rng = _LazyGenerators(seed, self.index)
        self._std = {}
        for kind, spec in (("absolute", absolute), ("relative", relative)):
            std = np.zeros(model.n_x)
            std[list(model.position_indices)] = spec.position
            if model.velocity_indices:
                std[list(model.velocity_indices)] = spec.velocity
            self._std[kind] = std
        self.noisy = any(float(s.max()) > 0 for s in self._std.values())

    def observe(
        self,
        owner: str,
        t: float,
        x: Array,
        requests: Sequence[MeasurementRequest],
    ) -> Observation:
        """Measure for the controller of ``owner``.

        Parameters
        ----------
        owner : str
            Vehicle whose sensors (and generator) take the measurements.
        t : float
            Time, s.
        x : ndarray, shape (n_vehicles, n_x)
            True states in vehicle order.
        requests : sequence of MeasurementRequest
        """
        absolute: dict[str, Array] = {}
        relative: dict[tuple[str, str], Array] = {}
        rng = self._rng[owner]
        for r in requests:
            xi = x[self.index[r.vehicle]]
            if r.kind == "relative":
                assert r.other is not None
                value = xi - x[self.index[r.other]]
            else:
                value = xi.copy()
            std = self._std[r.kind]
            if self.noisy:
                value = value + std * rng.standard_normal(value.shape[0])
            if r.kind == "relative":
                relative[(r.vehicle, r.other or "")] = value
            else:
                absolute[r.vehicle] = value
        return Observation(t, absolute, relative)

    def observe_rows(
        self,
        kind: str,
        owners: NDArray[np.intp],
        others: NDArray[np.intp],
        x: Array,
        extra: Sequence[tuple[str, NDArray[np.intp]]] = (),
    ) -> Array:
        """The rows of a :class:`~flotilla.control.blocks.BlockRequest`, as arrays.

        Parameters
        ----------
        kind : {"relative", "absolute_pair"}
        owners, others : ndarray of int, shape (B,)
            State rows of the members (whose generators draw the noise) and of their others.
        x : ndarray, shape (n_vehicles, n_x)
            True states.
        extra : sequence of (str, ndarray of int)
            Further measurements: ``("relative", targets)`` is ``x[owner] − x[target]``,
            ``("absolute", targets)`` is ``x[target]``; a target of -1: not taken (zeros).

        Returns
        -------
        ndarray, shape (B, n_x · parts)
            What :meth:`observe` measures for each member's requests, in the same order
            (the same noise draws from each member's generator).
        """
        n = x.shape[1]
        if kind == "relative":
            first = [x[owners] - x[others]]
            kinds = ["relative"]
        elif kind == "absolute_pair":
            first = [x[owners], x[others]]
            kinds = ["absolute", "absolute"]
        else:
            raise ValueError(f"unknown block measurement {kind!r}")
        parts = list(first)
        takes: list[NDArray[np.bool_] | None] = [None] * len(first)
        for ekind, targets in extra:
            if ekind not in ("relative", "absolute"):
                raise ValueError(f"unknown block measurement {ekind!r}")
            on = targets >= 0
            tg = np.where(on, targets, 0)
            v = x[owners] - x[tg] if ekind == "relative" else x[tg].copy()
            v[~on] = 0.0
            parts.append(v)
            kinds.append(ekind)
            takes.append(on)
        value = parts[0] if len(parts) == 1 else np.hstack(parts)
        if self.noisy:
            stds = [self._std[k] for k in kinds]
            names = self.vehicles
            for i, o in enumerate(owners.tolist()):
                rng = self._rng[names[o]]
                for p, (std, taken) in enumerate(zip(stds, takes)):
                    if taken is None or taken[i]:
                        value[i, p * n : (p + 1) * n] += std * rng.standard_normal(n)
        return value


class _LazyGenerators(dict[str, np.random.Generator]):
    """``{vehicle: Generator}`` whose entries are made on first use, as ``SeedSequence.spawn``'s children."""

    def __init__(self, seed: int, index: dict[str, int]) -> None:
        super().__init__()
        self._seed, self._index = seed, index

    def __missing__(self, vehicle: str) -> np.random.Generator:
        ss = np.random.SeedSequence(self._seed, spawn_key=(self._index[vehicle],))
        rng = np.random.default_rng(ss)
        self[vehicle] = rng
        return rng


def true_observation(t: float, x: Mapping[str, Array]) -> Observation:
    """A noise-free observation of absolute states (for tests and examples)."""
    return Observation(t, dict(x), {})
