"""Leader-follower formations of unicycles: a follower's reference in its leader's frame.

Kamel & Zhang (ICIA 2015): follower ``f`` of leader ``l`` tracks

    p_f = p_l + R(θ_l) (l cos φ, l sin φ)

built from the leader's pose. Its derivatives follow exactly from the leader's
motion ``(v_l, ω_l, a_l, α_l)`` (speed, turn rate, and their rates)::

    ṗ_f = v_l e + ω_l J R d
    p̈_f = a_l e + v_l ω_l J e + α_l J R d − ω_l² R d

with ``e = (cos θ_l, sin θ_l)``, ``d = (l cos φ, l sin φ)`` and ``J`` the rotation by
+90°. With ``frame = "world"`` the offset ``d`` does not turn with the leader
(``p_f = p_l + d``), as in the slides' obstacle experiment.

:class:`LeaderFrameFormation` is the simulator's
:class:`~flotilla.sim.simulator.ErrorModel` for such formations.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from flotilla.formation.paths import Path, PathPoint
from flotilla.models.base import Array, VehicleModel
from flotilla.models.unicycle import wrap_angle


def follower_reference(
    x: float,
    y: float,
    theta: float,
    v: float,
    omega: float,
    a: float,
    alpha: float,
    ox: float,
    oy: float,
    leader_frame: bool = True,
) -> PathPoint:
    """Desired position of a follower and its first two derivatives.

    Parameters
    ----------
    x, y, theta : float
        Leader pose (m, m, rad).
    v, omega : float
        Leader speed (m/s) and turn rate (rad/s).
    a, alpha : float
        Their rates, m/s² and rad/s².
    ox, oy : float
        Desired offset ``d`` (m), in the leader's frame (or the world's).
    leader_frame : bool
        ``d`` turns with the leader (Kamel & Zhang) or is fixed in the world.

    Returns
    -------
    PathPoint
        ``(x, y, ẋ, ẏ, ẍ, ÿ)`` of the follower's reference.

    Examples
    --------
    >>> # leader at rest facing +y, follower 0.5 m behind it
    >>> [round(c, 6) + 0.0 for c in follower_reference(0, 0, math.pi / 2, 0, 0, 0, 0, -0.5, 0)]
    [0.0, -0.5, 0.0, 0.0, 0.0, 0.0]
    """
    c, s = math.cos(theta), math.sin(theta)
    if not leader_frame:
        return (x + ox, y + oy, v * c, v * s, a * c - v * omega * s, a * s + v * omega * c)
    rx = c * ox - s * oy
    ry = s * ox + c * oy
    w2 = omega * omega
    return (
        x + rx,
        y + ry,
        v * c - omega * ry,
        v * s + omega * rx,
        a * c - v * omega * s - alpha * ry - w2 * rx,
        a * s + v * omega * c + alpha * rx - w2 * ry,
    )


@dataclass(frozen=True)
class OffsetPhases:
    """A follower's desired offset ``d`` (m) in phases of time.

    Parameters
    ----------
    starts : sequence of float
        Phase starts, s, increasing, the first 0.
    offsets : sequence of (float, float)
        ``d`` in each phase.

    Examples
    --------
    >>> OffsetPhases((0.0, 5.0), ((1.0, 0.0), (0.0, 1.0))).at(6.0)
    (0.0, 1.0)
    """

    starts: Sequence[float]
    offsets: Sequence[tuple[float, float]]

    def at(self, t: float) -> tuple[float, float]:
        """``d`` in force at time ``t``."""
        k = max(bisect.bisect_right(self.starts, t + 1e-12) - 1, 0)
        return self.offsets[k]


@dataclass(frozen=True)
class LeaderFrameFormation:
    """True errors of a unicycle formation, for the simulator's log.

    A leader's error is its pose minus its reference pose (heading wrapped to
    ``[-π, π)``); a follower's is its position minus its desired position built from
    the leader's *true* pose, and its heading minus the leader's (wrapped).

    Parameters
    ----------
    vehicles : tuple of str
        In state order.
    leader_of : mapping of str to str
        Follower -> leader.
    paths : mapping of str to Path
        One per leader.
    offsets : mapping of str to OffsetPhases
        One per follower.
    leader_frame : bool
        Offsets in the leader's frame (True) or the world's.
    reverse : mapping of str to bool
        Leaders that drive their path in reverse.
    """

    vehicles: tuple[str, ...]
    leader_of: Mapping[str, str]
    paths: Mapping[str, Path]
    offsets: Mapping[str, OffsetPhases]
    leader_frame: bool = True
    reverse: Mapping[str, bool] = field(default_factory=dict)

    def desired_position(self, follower: str, t: float, leader_pose: Array) -> Array:
        """Desired position (m) of ``follower`` for its leader's pose ``(x, y, θ)``."""
        ox, oy = self.offsets[follower].at(t)
        p = follower_reference(
            float(leader_pose[0]),
            float(leader_pose[1]),
            float(leader_pose[2]),
            0.0,
            0.0,
            0.0,
            0.0,
            ox,
            oy,
            self.leader_frame,
        )
        return np.array(p[:2])

    def errors(self, t: float, x: Array, model: VehicleModel) -> Array:
        """Errors at time ``t`` for true states ``x`` (n_vehicles, 3); same shape."""
        index = {v: k for k, v in enumerate(self.vehicles)}
        e = np.zeros_like(x)
        for k, v in enumerate(self.vehicles):
            if v in self.leader_of:
                xl = x[index[self.leader_of[v]]]
                e[k, :2] = x[k, :2] - self.desired_position(v, t, xl)
                e[k, 2] = wrap_angle(x[k, 2] - xl[2])
            else:
                ref = self.paths[v].pose(np.array([t]), self.reverse.get(v, False))[0]
                e[k, :2] = x[k, :2] - ref[:2]
                e[k, 2] = wrap_angle(x[k, 2] - ref[2])
        return e


__all__ = ["LeaderFrameFormation", "OffsetPhases", "follower_reference"]
