"""Single and double integrators in 1, 2 or 3 spatial dimensions."""

from __future__ import annotations

import numpy as np

from flotilla.models.base import LinearModel

_AXES = ("x", "y", "z")


def _check_dimension(dimension: int) -> None:
    if dimension not in (1, 2, 3):
        raise ValueError(f"dimension must be 1, 2 or 3, got {dimension}")


class SingleIntegrator(LinearModel):
    """``q' = u``: the input is the velocity (m/s).

    Parameters
    ----------
    dimension : int
        1, 2 or 3. States ``x[, y, z]`` (m); inputs ``vx[, vy, vz]`` (m/s).
    """

    def __init__(self, dimension: int = 2) -> None:
        _check_dimension(dimension)
        d = dimension
        super().__init__(
            np.zeros((d, d)),
            np.eye(d),
            state_names=_AXES[:d],
            input_names=tuple(f"v{a}" for a in _AXES[:d]),
            position_indices=tuple(range(d)),
        )


class DoubleIntegrator(LinearModel):
    """``q'' = u``: the input is the acceleration (m/s²).

    Parameters
    ----------
    dimension : int
        1, 2 or 3. States ``x[, y, z], vx[, vy, vz]``; inputs ``ax[, ay, az]``.

    Examples
    --------
    >>> DoubleIntegrator(2).state_names
    ('x', 'y', 'vx', 'vy')
    """

    def __init__(self, dimension: int = 1) -> None:
        _check_dimension(dimension)
        d = dimension
        A = np.zeros((2 * d, 2 * d))
        A[:d, d:] = np.eye(d)
        B = np.zeros((2 * d, d))
        B[d:, :] = np.eye(d)
        super().__init__(
            A,
            B,
            state_names=_AXES[:d] + tuple(f"v{a}" for a in _AXES[:d]),
            input_names=tuple(f"a{a}" for a in _AXES[:d]),
            position_indices=tuple(range(d)),
            velocity_indices=tuple(range(d, 2 * d)),
        )
