"""The message of the keep-out layer: an assumed control with the sender's predicted positions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flotilla.control.base import AssumedControl
from flotilla.models.base import Array


@dataclass(frozen=True)
class PredictedControl(AssumedControl):
    """An assumed control with the sender's predicted positions.

    ``positions`` holds, flattened, the predicted positions at ``t0 + k dt``,
    ``k = 0..N`` (shape ``(N + 1, dim)``): row 0 is where the sender expects to be at
    the next update. Flattened so that the message travels over the multi-process
    runtime as one of its plain extra fields.
    """

    positions: Array = field(default_factory=lambda: np.zeros(0))
    dim: int = 0
    #: the sender's distance to its own final goal when it sent this, m (negative: no goal)
    to_goal: float = -1.0
    #: how long the sender had been stuck short of its goal, s (the deadlock rules)
    waiting: float = 0.0

    def path(self) -> Array:
        """The predicted positions, shape (N + 1, dim)."""
        return np.asarray(self.positions, float).reshape(-1, self.dim)


def predicted_path(msg: AssumedControl | None, t: float, n: int) -> Array | None:
    """The sender's predicted positions at ``t + k dt``, ``k = 0..n``, shape (n + 1, dim).

    Shifted by whole intervals; beyond its last row the last position is held. ``None``
    for a sender never heard from or a message without positions.
    """
    if msg is None or not isinstance(msg, PredictedControl) or msg.dim == 0:
        return None
    P = msg.path()
    shift = max(int(round((t - msg.t0) / msg.dt)), 0)
    if shift + n < P.shape[0]:
        return P[shift : shift + n + 1]
    idx = np.minimum(shift + np.arange(n + 1), P.shape[0] - 1)
    return P[idx]


__all__ = [
    "PredictedControl",
    "predicted_path",
]
