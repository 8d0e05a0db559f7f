"""Each vehicle its own process: the same controllers, over Eclipse Zenoh.

``flotilla agents SCENARIO`` starts one plant process (the simulator's plant and
sensors) and one process per controller, all Zenoh peers on loopback with
explicit endpoints and no scouting. The plant runs the very loop of
:class:`flotilla.sim.simulator.Simulator` with a :class:`~flotilla.runtime.plant.RemoteFleet`;
each agent builds its controller from the scenario as ``flotilla run`` does, and
learns of the others only through messages, which pass through the same seeded
fault model (:class:`flotilla.sim.network.Mailbox`) as in process. Hence, with or
without faults, the trajectory is the one ``flotilla run`` gives.

Links are mutual TLS with a certificate authority made for the run, Zenoh access
control by certificate name, and every message sealed (HMAC-SHA256 per topic, replays
dropped): :mod:`~flotilla.runtime.security`.

Modules: :mod:`~flotilla.runtime.schema` (the versioned wire messages),
:mod:`~flotilla.runtime.transport` (Zenoh configuration, key space),
:mod:`~flotilla.runtime.security` (certificates, access rules, seals),
:mod:`~flotilla.runtime.agent`, :mod:`~flotilla.runtime.plant`,
:mod:`~flotilla.runtime.launcher` (its benchmarks: :mod:`flotilla.bench.runtime`). See ``docs/runtime.md``.
"""

from flotilla.runtime.launcher import AgentOptions, run_agents

__all__ = ["AgentOptions", "run_agents"]
