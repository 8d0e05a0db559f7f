"""How a vehicle keeps out of its neighbours and the obstacles: :class:`AvoidanceSettings`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

Mode = Literal["soft", "hard", "exact", "corridor"]
Deadlock = Literal["priority", "right_hand", "none"]
Planes = Literal["predicted", "voronoi"]


@dataclass(frozen=True)
class AvoidanceSettings:
    """How a vehicle keeps out of its neighbours and the obstacles.

    Parameters
    ----------
    mode : {"soft", "hard", "exact", "corridor"}
        ℓ1-softened half-planes, hard half-planes, mixed-integer keep-out (see
        :mod:`flotilla.control.keepout`), or linear safe corridors: hard rows on the segments
        of plans that end at rest, feasible by construction
        (:mod:`flotilla.control.keepout.corridors`).
    vehicles : bool
        Keep out of the other vehicles (their communicated predictions).
    obstacles : bool
        Keep out of the obstacles.
    margin : float
        Added to the sum of the radii (and to the obstacle clearance), m.
    sensing_radius : float
        Neighbours and obstacles farther than this (from the current predicted position) are ignored, m.
    max_neighbors : int
        At most this many nearest neighbours get rows.
    penalty : float
        ρ of the exact ℓ1 penalty on the slacks (soft mode), per metre of violation.
    between_samples : bool
        Enlarge the keep-out so that it also holds between samples (see the module).
    rotation : float
        Turn every separating plane's normal by about this angle (rad, about the z axis;
        each pair by ``rotation`` times its :func:`pair_factor`): breaks the symmetry of
        head-on encounters (everybody passes on the same side) and keeps the two vehicles'
        planes identical, so the guarantee stands.
    exact_steps : int
        Exact mode: predicted steps with binaries (later steps are convexified).
    exact_neighbors : int
        Exact mode: nearest neighbours with binaries.
    big_m : float
        Exact mode: the big-M of the disjunction, m.
    u_max : float, optional
        Bound on every input component (for the between-sample margin of double integrators).
    double_integrator : bool
        Positions are integrated twice (the curvature term of the between-sample margin).
    obstacle_rotation : float
        Turn each obstacle half-plane's normal by this angle (rad, about z) from the
        direction to the closest point, so a vehicle heading straight at an obstacle
        slides around it instead of stopping in front; the offset is the obstacle's
        support function in that direction, so the keep-out stands.
    stuck_time, stuck_speed, goal_tolerance : float
        A vehicle tracking its own goal, slower than ``stuck_speed`` (m/s), farther than
        ``goal_tolerance`` (m) from its goal and with neighbours, for ``stuck_time`` s is
        in a deadlock (``stuck_time = 0``: never; see :meth:`~flotilla.control.keepout.deadlock.DeadlockRule.steer`).
    yield_distance, yield_time : float
        A yielding vehicle's goal moves this far back (m) for this long (s).
    yield_angle : float
        The yielding goal is turned by this angle (rad, about z) from straight back.
    yield_share : float
        The probability (over vehicles and attempts) that a vehicle in a deadlock yields.
    tangential_bias : float
        The right-hand rule of a vehicle tracking its own goal: it aims this fraction of its
        distance to the goal to the right of it (see :meth:`~flotilla.control.keepout.deadlock.DeadlockRule.steer`).
    priority_share : float
        Priority by id: of the free gap between two predictions the vehicle with the larger
        id may use ``½ + priority_share``, the other the rest (0: halves).
    planes : {"predicted", "voronoi"}
        The inter-vehicle half-planes: the separating planes of the communicated
        predictions, one per neighbour and step, or the buffered Voronoi cell of the
        current positions (Zhou et al. 2017), the same plane on every step (see the module).
    deadlock : {"priority", "right_hand", "none"}
        The deadlock rule of a vehicle tracking its own goal: priority-based subgoals (a
        vehicle near a higher-priority one that is, or that itself is, stuck steps aside to
        its right; Park & Kim's LSC), the right-hand perturbation (a stuck vehicle aims to
        the right of its goal for a while; Zhou et al. 2017), or none
        (:mod:`flotilla.control.keepout.subgoals`).
    batch_solve : bool
        A fleet run in one process (:class:`~flotilla.control.drhc.fleet.AvoidingFleet`)
        solves its vehicles' local problems with rows in one batch
        (:mod:`flotilla.control.keepout.batch`), else one by one.
    """

    mode: Mode = "soft"
    vehicles: bool = True
    obstacles: bool = True
    margin: float = 0.05
    sensing_radius: float = 5.0
    max_neighbors: int = 8
    penalty: float = 1e4
    between_samples: bool = True
    rotation: float = 0.0
    exact_steps: int = 2
    exact_neighbors: int = 2
    big_m: float = 100.0
    u_max: float | None = None
    double_integrator: bool = True
    obstacle_rotation: float = 0.3
    stuck_time: float = 0.6
    stuck_speed: float = 0.05
    goal_tolerance: float = 0.1
    yield_distance: float = 1.0
    yield_time: float = 2.0
    yield_angle: float = -math.pi / 2
    yield_share: float = 1.0
    batch_solve: bool = True
    tangential_bias: float = 0.0
    priority_share: float = 0.0
    planes: Planes = "predicted"
    deadlock: Deadlock = "right_hand"

    def curvature_margin(self, dt: float, dimension: int, relative: bool) -> float:
        """``⅛ a_max δ²``: how far a path bends away from its chord over one interval, m."""
        if not (self.between_samples and self.double_integrator) or self.u_max is None:
            return 0.0
        a = self.u_max * math.sqrt(dimension) * (2.0 if relative else 1.0)
        return a * dt * dt / 8.0


__all__ = [
    "AvoidanceSettings",
    "Deadlock",
    "Mode",
    "Planes",
]
