"""The consensus family (El Kamel, Beji & Abichou 2009): target capturing around obstacles.

``controller.type = "consensus"``: single integrators in the plane, one
:class:`~flotilla.control.consensus.controller.ConsensusController` per agent, a directed graph
(``[controller.consensus] neighbors``) with a spanning tree rooted at the target
(``[target]``), the desired configuration ``k_i`` around it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flotilla.control.base import Controller
from flotilla.control.consensus.controller import (
    ConsensusController,
    ConsensusErrors,
    ConsensusLaw,
    ConsensusSettings,
    TargetMotion,
    capture_time,
    lyapunov,
    lyapunov_increase_count,
    segment_clearance,
    side_switches,
)
from flotilla.errors import ScenarioError
from flotilla.families.base import Family, FleetParts, check_no_state_limits, check_not_unicycle
from flotilla.families.common import integrator_model, integrator_states
from flotilla.formation.digraph import TARGET, TargetDigraph, decay_rate, lyapunov_weights
from flotilla.models.base import Array
from flotilla.scenario import Scenario, check_finite
from flotilla.sim.result import Result


def make_law(sc: Scenario) -> ConsensusLaw:
    """The fleet's :class:`~flotilla.control.consensus.controller.ConsensusLaw` from a validated consensus scenario."""
    spec = sc.controller.consensus
    assert spec is not None and sc.target is not None  # guaranteed by scenario.check
    ids = tuple(v.id for v in sc.vehicles)
    graph = TargetDigraph(ids, {i: tuple(n) for i, n in spec.neighbors.items()})
    offsets = np.array([spec.configuration[i] for i in ids], float)
    target = TargetMotion(
        np.asarray(sc.target.position, float), np.asarray(sc.target.velocity, float)
    )
    centers = np.array([ob.center for ob in sc.obstacles], float).reshape(-1, 2)
    radii = np.array([ob.radius for ob in sc.obstacles], float)
    settings = ConsensusSettings(spec.gain, spec.influence, spec.speed_max, spec.side_line)
    return ConsensusLaw(graph, offsets, target, centers, radii, settings)


def check_consensus(sc: Scenario) -> None:
    """Checks of the consensus family: graph, configuration, target and obstacles."""
    c = sc.controller
    if sc.model.type != "single_integrator" or sc.model.dimension != 2:
        raise ScenarioError("model", "the consensus family needs model.type = 'single_integrator', model.dimension = 2")
    spec, tgt = c.consensus, sc.target
    if spec is None:
        raise ScenarioError("controller.consensus", "required table is missing (controller.type = 'consensus')")
    if tgt is None:
        raise ScenarioError("target", "required table is missing (controller.type = 'consensus')")
    if c.u_max is not None:
        raise ScenarioError("controller.u_max", "not used by the consensus family; bound the speed with controller.consensus.speed_max")
    for key, vec in (("target.position", tgt.position), ("target.velocity", tgt.velocity)):
        if len(vec) != 2:
            raise ScenarioError(key, f"needs 2 values, got {len(vec)}")
        check_finite(key, vec)
    ids = [v.id for v in sc.vehicles]
    for i, v in enumerate(sc.vehicles):
        if v.id == TARGET:
            raise ScenarioError(f"vehicles[{i}].id", f"{TARGET!r} names the target node; choose another id")
        if v.leader is not None:
            raise ScenarioError(f"vehicles[{i}].leader", "not used by the consensus family (the graph is controller.consensus.neighbors)")
    phases = sc.formation.phases
    if len(phases) > 1 or phases[0].offsets or phases[0].leader_velocity:
        raise ScenarioError("formation", "not used by the consensus family (the configuration is controller.consensus.configuration)")
    for me, nbrs in spec.neighbors.items():
        key = f"controller.consensus.neighbors.{me}"
        if me not in ids:
            raise ScenarioError(key, f"vehicle {me!r} does not exist")
        for nb in nbrs:
            if nb == me:
                raise ScenarioError(key, f"vehicle {me!r} cannot listen to itself")
            if nb != TARGET and nb not in ids:
                raise ScenarioError(key, f"{nb!r} is neither a vehicle nor {TARGET!r}")
        if len(set(nbrs)) != len(nbrs):
            raise ScenarioError(key, "lists a neighbour twice")
    missing = TargetDigraph(tuple(ids), spec.neighbors).unreached()
    if missing:
        who = ", ".join(repr(m) for m in missing)
        raise ScenarioError(
            "controller.consensus.neighbors",
            f"no directed spanning tree rooted at the target: {who} "
            f"{'gets' if len(missing) == 1 else 'get'} no information from it, directly or through neighbours",
        )
    for vid, k in spec.configuration.items():
        key = f"controller.consensus.configuration.{vid}"
        if vid not in ids:
            raise ScenarioError(key, f"vehicle {vid!r} does not exist")
        if len(k) != 2:
            raise ScenarioError(key, f"needs 2 values, got {len(k)}")
        check_finite(key, k)
    for vid in ids:
        if vid not in spec.configuration:
            raise ScenarioError(f"controller.consensus.configuration.{vid}", f"vehicle {vid!r} needs its desired offset k from the target")
    c0, vel = np.asarray(tgt.position, float), np.asarray(tgt.velocity, float)
    for j, ob in enumerate(sc.obstacles):
        if ob.shape != "circle" or ob.radius is None:
            raise ScenarioError(f"obstacles[{j}].shape", "the consensus family avoids circles only (circumscribe a box by a circle)")
        o, r = np.asarray(ob.center, float), float(ob.radius)
        if np.linalg.norm(c0 - o) <= r:
            raise ScenarioError("target.position", f"the target starts inside obstacles[{j}]")
        for vid in ids:
            a = c0 + np.asarray(spec.configuration[vid], float)
            d = vel * sc.duration
            tau = float(np.clip((o - a) @ d / (d @ d), 0.0, 1.0)) if d @ d > 0 else 0.0
            if np.linalg.norm(a + tau * d - o) <= r:
                where = "is inside" if tau == 0.0 else f"enters, at t = {tau * sc.duration:.3g} s,"
                raise ScenarioError(
                    f"controller.consensus.configuration.{vid}",
                    f"the desired place of vehicle {vid!r} (target + k = ({a[0]:g}, {a[1]:g})) {where} obstacles[{j}]",
                )
    check_not_unicycle(sc)
    check_no_state_limits(sc, "the consensus family (a feedback law, no QP)")


def update_rows(r: Result) -> np.ndarray:
    """Indices of the log rows at update times (where the held input changes)."""
    S = (
        int(round(float(r.meta["update_period"]) / float(r.times[1] - r.times[0])))
        if len(r.times) > 1
        else 1
    )
    return np.arange(0, len(r.times), max(S, 1))


def obstacle_distances(r: Result) -> Array:
    """Distance of each agent to each circle at each log time (m), shape (T, n, n_obstacles)."""
    m = r.meta["consensus"]
    pos = r.states[:, :, list(r.position_indices)]
    centers = np.array([o["center"] for o in m["obstacles"]], float).reshape(-1, 2)
    radii = np.array([o["radius"] for o in m["obstacles"]], float)
    diff = pos[:, :, None, :] - centers
    return np.asarray(np.sqrt((diff * diff).sum(axis=-1)) - radii)


def consensus_metrics(r: Result) -> dict[str, Any]:
    """The consensus family's metrics (``metrics.json``), from a Result alone.

    ``formation_error_final`` / ``formation_error_rms`` (m): each agent's distance to its
    place ``c(t) + k_i`` (largest at the end / rms over time and agents);
    ``min_obstacle_clearance`` (m, to the circle along the held-input path, negative
    inside, null without obstacles); ``obstacle_touches`` (agents whose clearance
    reached 0); ``side_switches`` (agents that crossed their target–obstacle line
    beyond the obstacle's near edge); ``lyapunov_increases`` (update intervals where
    ``V`` rose beyond the zero-order-hold term ½Σp‖Δe‖² and rounding, i.e. where
    ``∇V·u`` was positive); ``lyapunov_raw_increases`` (intervals where ``V`` rose at
    all); ``time_to_capture`` (s, first time all agents are within the capture radius,
    5 cm by default, of their places; null if never); ``V_initial``, ``V_final``,
    ``decay_rate`` (μ of the guaranteed ``V(t) ≤ V(0) e^{−μt}``, 1/s), ``max_speed`` (m/s).
    """
    m = r.meta["consensus"]
    p = np.asarray(m["weights"], float)
    pos = r.states[:, :, list(r.position_indices)]
    e = r.errors[:, :, list(r.position_indices)]
    norms = np.sqrt((e * e).sum(axis=-1))
    centers = np.array([o["center"] for o in m["obstacles"]], float).reshape(-1, 2)
    radii = np.array([o["radius"] for o in m["obstacles"]], float)
    rows = update_rows(r)
    eu = e[rows]
    V = lyapunov(eu, p)
    out: dict[str, Any] = {
        "formation_error_final": float(norms[-1].max()),
        "formation_error_rms": float(np.sqrt(np.mean(norms**2))),
        "lyapunov_increases": int(lyapunov_increase_count(eu, p)),
        "lyapunov_raw_increases": int(np.sum(np.diff(V) > 1e-12 * np.maximum(V[:-1], 1e-300))),
        "V_initial": float(V[0]),
        "V_final": float(V[-1]),
        "decay_rate": float(m["decay_rate"]),
        "max_speed": float(np.sqrt((r.inputs[:-1] ** 2).sum(axis=-1)).max())
        if len(r.times) > 1
        else 0.0,
    }
    cap = capture_time(r.times, e, float(m["capture_radius"]))
    out["time_to_capture"] = None if np.isnan(cap) else float(cap)
    if centers.shape[0]:
        clear = segment_clearance(pos, centers, radii)  # (K, n, O)
        out["min_obstacle_clearance"] = float(clear.min())
        out["obstacle_touches"] = int(np.sum(clear.min(axis=(0, 2)) <= 0.0))
        tgt = TargetMotion(np.asarray(m["target"]["position"]), np.asarray(m["target"]["velocity"]))
        sw = side_switches(pos, tgt.at(r.times), centers, radii)
        out["side_switches"] = int(sw.sum())
        out["side_switch_agents"] = [a for a, s in zip(m["agents"], sw) if s]
    else:
        out["min_obstacle_clearance"] = None
        out["obstacle_touches"] = 0
        out["side_switches"] = 0
        out["side_switch_agents"] = []
    return out


class ConsensusFamily(Family):
    """The consensus law of El Kamel et al. (one static feedback per agent)."""

    name = "consensus"
    controller_types = ("consensus",)
    owns = ("controller.consensus", "target")

    def check(self, sc: Scenario) -> None:
        """Graph, configuration, target and obstacles (:func:`check_consensus`)."""
        check_consensus(sc)

    def parts(self, sc: Scenario) -> FleetParts:
        """Single integrators, one consensus controller per agent."""
        law = make_law(sc)
        model = integrator_model(sc)
        g = law.graph
        x0 = integrator_states(sc, model)
        sides = law.sides(x0)
        M = law.M
        p = lyapunov_weights(M)
        ids = g.agents
        k = {v: law.offsets[i] for i, v in enumerate(ids)}
        controllers: list[Controller] = [
            ConsensusController(
                v,
                g.neighbors_of(v),
                g.listens_to_target(v),
                k,
                law.target,
                law.centers,
                law.radii,
                sides[i],
                law.settings,
                sc.controller.update_period,
                float(p[i]),
            )
            for i, v in enumerate(ids)
        ]
        assert sc.controller.consensus is not None
        meta: dict[str, Any] = {
            "consensus": {
                "agents": list(ids),
                "in_neighbors": {v: list(g.in_neighbors.get(v, ())) for v in ids},
                "configuration": law.offsets.tolist(),
                "target": {
                    "position": law.target.position.tolist(),
                    "velocity": law.target.velocity.tolist(),
                },
                "obstacles": [
                    {"center": c.tolist(), "radius": float(r)} for c, r in zip(law.centers, law.radii)
                ],
                "sides": sides.tolist(),
                "weights": p.tolist(),
                "decay_rate": decay_rate(M, p),
                "gain": law.settings.gain,
                "influence": law.settings.influence,
                "speed_max": law.settings.speed_max,
                "side_line": law.settings.side_line,
                "capture_radius": sc.controller.consensus.capture_radius,
            },
        }
        # no leader-follower pairs; closed_loop_cost = ∫ Σ ‖e‖² + ‖u‖² (identity weights)
        return FleetParts(
            model=model,
            errors=ConsensusErrors(law.offsets, law.target),
            vehicles=tuple(ids),
            x0=x0,
            controllers=controllers,
            meta=meta,
        )

    def metrics(self, r: Result) -> dict[str, Any]:
        """:func:`consensus_metrics`."""
        return consensus_metrics(r)


FAMILY = ConsensusFamily()

__all__ = [
    "FAMILY",
    "ConsensusFamily",
    "check_consensus",
    "consensus_metrics",
    "make_law",
    "obstacle_distances",
    "update_rows",
]
