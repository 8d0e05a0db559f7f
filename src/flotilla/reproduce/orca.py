"""ORCA (van den Berg, Guy, Lin & Manocha, "Reciprocal n-body collision avoidance", ISRR 2009) as a peer.

The velocity-level baseline of multi-agent transitions, run through ``pyrvo`` (Python bindings
of the RVO2 library; the ``peers`` extra) on the geometry of a flotilla scenario: the same
starts, goals, radius and speed cap, and a time step of our choosing. Every agent's preferred
velocity points at its goal at the speed cap (slowing to land on it in one step), optionally
perturbed by a seeded random vector (RVO2's examples do this to break perfect symmetry).
RVO2 moves each agent at its new velocity for one step, so between two steps the path is the
straight segment: :func:`run_orca` samples it at ``log_step`` (linear interpolation, exact for
this motion) so that contacts between two steps count as they do for a flotilla run, and
returns arrays :func:`flotilla.collisions.trajectory_metrics` scores.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from flotilla.models.base import Array

#: m: every agent this close to its goal, and slower than this per step, rests there (RVO2
#: computes in single precision)
REST = 1e-4


@dataclass(frozen=True)
class OrcaSettings:
    """ORCA's parameters (RVO2's names in brackets).

    Parameters
    ----------
    radius : float
        m [radius]: the disc ORCA keeps apart (the vehicle's radius plus what margin we give it).
    max_speed : float
        m/s [maxSpeed]: the speed cap.
    time_step : float
        s [timeStep].
    time_horizon : float
        s [timeHorizon], τ: the velocities chosen are collision-free for this long.
    neighbor_dist : float
        m [neighborDist]: agents farther than this are not considered.
    max_neighbors : int
        [maxNeighbors]: at most this many (the nearest) are.
    perturbation : float
        m/s: the largest norm of the seeded random vector added to each preferred velocity at
        each step (0: none).
    """

    radius: float = 0.3
    max_speed: float = 1.0
    time_step: float = 0.2
    time_horizon: float = 2.0
    neighbor_dist: float = 10.0
    max_neighbors: int = 10
    perturbation: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        """The settings as a JSON-ready dict."""
        return asdict(self)


@dataclass(frozen=True)
class OrcaRun:
    """An ORCA trajectory sampled at the log step.

    Attributes
    ----------
    times : ndarray, shape (T,)
    positions, velocities : ndarray, shape (T, V, 2)
    step_times : ndarray, shape (K,)
        Wall time of each ``doStep`` (all agents), s.
    steps : int
        ORCA steps simulated: the run stops once every agent rests at its goal, and the log
        ends one log step later (the rest of ``duration`` would repeat that rest).
    """

    times: Array
    positions: Array
    velocities: Array
    step_times: Array
    steps: int

    @property
    def compute_per_agent_ms(self) -> float:
        """Median ``doStep`` wall time per agent, ms."""
        n = self.positions.shape[1]
        return 1e3 * float(np.median(self.step_times)) / max(n, 1) if self.step_times.size else 0.0


def run_orca(
    starts: Array, goals: Array, settings: OrcaSettings, duration: float, log_step: float, seed: int = 0
) -> OrcaRun:
    """Run ORCA from ``starts`` to ``goals`` for ``duration`` s, sampled every ``log_step`` s.

    Parameters
    ----------
    starts, goals : ndarray, shape (V, 2)
        m.
    settings : OrcaSettings
    duration : float
        s (rounded up to whole ORCA steps).
    log_step : float
        s (positions between two steps are interpolated on their straight segment).
    seed : int
        Seeds the perturbation.

    Raises
    ------
    ImportError
        Without ``pyrvo`` (``pip install 'flotilla[peers]'``).
    """
    try:
        import pyrvo
    except ImportError as exc:  # pragma: no cover - the peers extra is in the test extra
        raise ImportError("ORCA needs pyrvo: pip install 'flotilla[peers]'") from exc
    s = settings
    starts = np.asarray(starts, float)
    goals = np.asarray(goals, float)
    V = len(starts)
    K = int(math.ceil(duration / s.time_step - 1e-9))
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(s.time_step)
    sim.set_agent_defaults(s.neighbor_dist, s.max_neighbors, s.time_horizon, s.time_horizon, s.radius, s.max_speed)
    for p in starts:
        sim.add_agent((float(p[0]), float(p[1])))
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x0CA]))
    P = np.empty((K + 1, V, 2))
    Vel = np.zeros((K + 1, V, 2))
    P[0] = starts
    step_times = []
    k_end = K
    for k in range(K):
        gap = goals - P[k]
        dist = np.linalg.norm(gap, axis=1)
        speed = np.minimum(s.max_speed, dist / s.time_step)  # land on the goal, not past it
        pref = gap * (speed / np.maximum(dist, 1e-12))[:, None]
        if s.perturbation > 0:  # not in the last step onto the goal
            ang = rng.uniform(0.0, 2 * np.pi, V)
            size = s.perturbation * rng.uniform(0.0, 1.0, V) * (dist > s.max_speed * s.time_step)
            pref += size[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
        for i in range(V):
            sim.set_agent_pref_velocity(i, (float(pref[i, 0]), float(pref[i, 1])))
        t0 = time.perf_counter()
        sim.do_step()
        step_times.append(time.perf_counter() - t0)
        for i in range(V):
            q = sim.get_agent_position(i)
            w = sim.get_agent_velocity(i)
            P[k + 1, i] = (q.x, q.y)
            Vel[k + 1, i] = (w.x, w.y)
        if np.abs(P[k + 1] - goals).max() < REST and np.abs(Vel[k + 1]).max() < REST / s.time_step:
            k_end = k + 1  # everybody rests at its goal: the rest of the run is this rest
            break
    # the log: straight segments between two steps (each at the velocity of its end), up to the
    # end of the run, or up to the rest at the goals and one log step of it (the rest repeats it)
    end = K * s.time_step if k_end == K else k_end * s.time_step + log_step
    times = np.round(np.arange(int(math.floor(end / log_step + 1e-9)) + 1) * log_step, 12)
    P[k_end + 1 :] = P[k_end]
    Vel[k_end + 1 :] = 0.0
    pos = times / s.time_step
    step = np.minimum(np.floor(pos + 1e-9).astype(int), K - 1)
    frac = np.clip(pos - step, 0.0, 1.0)
    logP = P[step] + frac[:, None, None] * (P[step + 1] - P[step])
    logV = Vel[step + 1]
    logV[0] = 0.0
    return OrcaRun(times, logP, logV, np.asarray(step_times), k_end)


__all__ = ["OrcaRun", "OrcaSettings", "run_orca"]
