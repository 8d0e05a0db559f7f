"""What every process of a multi-process run needs to know, written once by the launcher."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from flotilla.files import write_json
from flotilla.runtime import security
from flotilla.runtime.schema import MAX_MESSAGE_BYTES
from flotilla.runtime.transport import Bus, endpoint, port_in_use

#: Exit status of a process whose port is taken.
PORT_IN_USE = 4


class PortInUse(RuntimeError):
    """A process of the run cannot listen on its port."""


@dataclass(frozen=True)
class RunSpec:
    """The configuration of one ``flotilla agents`` run (``runtime.json`` in the run's live folder).

    Parameters
    ----------
    run : str
        Run id (the second chunk of every key).
    scenario : str
        Path of the fully resolved scenario TOML.
    out : str
        Where the plant writes the results (the run folder's temporary sibling, renamed
        into place by the launcher at the end).
    host : str
        Address every process listens on (default loopback).
    plant_port : int
    ports : dict of str to int
        Agent → its listening port.
    agents : list of str
        Agent names in controller order (an agent is named after its controller's first vehicle).
    vehicles : dict of str to list of str
        Agent → the vehicles it commands.
    neighbors : dict of str to list of str
        Agent → the vehicles whose messages it reads.
    deadline : float
        Per-update deadline, s (wall time): a control not in by then is a miss.
    start_timeout : float
        Readiness barrier before t_0, s.
    restart_timeout : float
        Readiness barrier of a restarted agent, s.
    idle_timeout : float
        An agent that hears nothing from the plant this long exits, s.
    max_bytes : int
        Largest accepted message, bytes.
    realtime : bool
        Pace updates at δ of wall time (default: as fast as the controllers allow).
    tls : bool
        Mutual-TLS links and access control (False: ``--insecure``, plain TCP; messages
        are sealed either way).
    private : str
        The run's private folder (mode 0700): certificates, keys, topic keys.
    respawn : bool
        Restart an agent process that died unasked (at the next update, incarnation + 1).
    extra : dict of str to str
        Options of the plant (figures, the live view).
    live : str
        The run's live folder (:func:`flotilla.fsio.live_folder`): this spec, the logs,
        the private folder, and the plant's ``ready`` file (written when the readiness
        barrier is passed). Empty: none.
    launcher : int
        The launcher's pid: an agent whose parent is not (or no longer) this process
        exits. 0: the agent's parent when it started.
    stall_after : float
        An agent whose heartbeats stopped this long (s of wall time) is stalled: its
        updates are not waited for and count as ``down`` until it beats again
        (:mod:`flotilla.runtime.liveness`).
    """

    run: str
    scenario: str
    out: str
    host: str
    plant_port: int
    ports: dict[str, int]
    agents: list[str]
    vehicles: dict[str, list[str]]
    neighbors: dict[str, list[str]]
    deadline: float = 5.0
    start_timeout: float = 120.0
    restart_timeout: float = 30.0
    idle_timeout: float = 300.0
    max_bytes: int = MAX_MESSAGE_BYTES
    realtime: bool = False
    tls: bool = True
    private: str = ""
    respawn: bool = False
    extra: dict[str, str] = field(default_factory=dict)
    live: str = ""
    launcher: int = 0
    stall_after: float = 0.2

    @property
    def plant_endpoint(self) -> str:
        """The plant's listening endpoint."""
        return endpoint(self.host, self.plant_port, self.tls)

    def agent_endpoint(self, agent: str) -> str:
        """An agent's listening endpoint."""
        return endpoint(self.host, self.ports[agent], self.tls)

    def check_port(self, process: str, port: int) -> None:
        """Raise :class:`PortInUse` (one line naming it) when ``port`` is taken on the host."""
        if port_in_use(self.host, port):
            raise PortInUse(f"port {port} on {self.host} is in use ({process})")

    def bus(self, process: str, listen_port: int, connect: list[str], epoch: int) -> Bus:
        """The Zenoh session of one process of this run, with its credentials.

        Before opening it, checks that ``listen_port`` is free and raises
        :class:`PortInUse` (one line naming it) when it is not.
        """
        self.check_port(process, listen_port)
        cred = security.Credentials(Path(self.private), process, self.tls)
        table = security.topics(self.run, self.agents, self.vehicles, self.neighbors)
        tls = cred.zenoh_tls() if self.tls else None
        acl = security.access_control(self.run, process, table) if self.tls else None
        listen = [endpoint(self.host, listen_port, self.tls)]
        try:
            return Bus(listen, connect, self.max_bytes, tls=tls, acl=acl, sealer=cred.sealer(epoch))
        except Exception as e:
            if "in use" in str(e).lower():
                raise PortInUse(
                    f"port {listen_port} on {self.host} is in use ({process})"
                ) from None
            raise

    def owner(self) -> dict[str, str]:
        """Vehicle → the agent that commands it."""
        return {v: a for a, vs in self.vehicles.items() for v in vs}

    def listeners(self) -> dict[str, list[str]]:
        """Vehicle → the agents that read its messages."""
        out: dict[str, list[str]] = {}
        for a in self.agents:
            for v in self.neighbors[a]:
                out.setdefault(v, []).append(a)
        return out

    def save(self, path: str | Path) -> None:
        """Write as JSON."""

        write_json(path, asdict(self))

    @classmethod
    def load(cls, path: str | Path) -> RunSpec:
        """Read a spec written by :meth:`save`."""
        return cls(**json.loads(Path(path).read_text()))
