"""A headless Foxglove WebSocket client: ``python -m flotilla.bench.live_client URL``.

It speaks the protocol itself (``websockets``, subprotocol ``foxglove.sdk.v1``): reads
``serverInfo`` and ``advertise``, subscribes to the channels it is asked for, and reads
``messageData`` frames (opcode 1: subscription id, log time, payload), decoded with
``foxglove-schemas-protobuf`` (protobuf) or ``json`` when asked: an implementation
independent of the server's (the Rust ``foxglove-sdk``). It is the "one client" of
``flotilla bench live`` (:func:`drain`) and the tests' client (:func:`watch`).
"""

from __future__ import annotations

import importlib
import json
import struct
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

SUBPROTOCOL = "foxglove.sdk.v1"


@dataclass
class Received:
    """What a client saw: the server's info, the advertised channels, the decoded messages."""

    server: dict[str, Any] = field(default_factory=dict)
    #: channel id → the advertised channel
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)
    #: topic → (log time in ns, decoded message)
    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)
    #: messageData frames read
    frames: int = 0

    def topics(self) -> dict[str, str]:
        """Topic → schema name of every advertised channel."""
        return {c["topic"]: c["schemaName"] for c in self.channels.values()}


def decode(schema_name: str, encoding: str, payload: bytes) -> Any:
    """A message payload as a protobuf message (``foxglove-schemas-protobuf``) or JSON value."""
    if encoding == "json":
        return json.loads(payload)
    if encoding != "protobuf":
        raise ValueError(f"unknown message encoding {encoding!r}")
    name = schema_name.split(".")[-1]
    cls = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)
    msg = cls()
    msg.ParseFromString(payload)
    return msg


def connect(url: str, timeout: float) -> Any:
    """Connect, retrying until the server is up (at most ``timeout`` s)."""
    from websockets.sync.client import connect as ws_connect  # the test extra's client

    until = time.monotonic() + timeout
    while True:
        try:
            return ws_connect(url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=5)  # type: ignore[list-item]
        except OSError:
            if time.monotonic() > until:
                raise
            time.sleep(0.05)


def frames(
    ws: Any, got: Received, want: Callable[[str], bool], until: float
) -> Iterator[tuple[dict[str, Any], int, bytes]]:
    """Read until ``until`` (monotonic s) or the server closes; yield (channel, log ns, payload).

    Text frames update ``got`` (server info, channels) and subscribe to every newly
    advertised channel whose topic ``want`` accepts.
    """
    from websockets.exceptions import ConnectionClosed

    sub_of: dict[int, int] = {}  # subscription id -> channel id
    while time.monotonic() < until:
        try:
            frame = ws.recv(timeout=0.5)
        except TimeoutError:
            continue
        except ConnectionClosed:
            return
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg.get("op") == "serverInfo":
                got.server = msg
            elif msg.get("op") == "advertise":
                subs = []
                for ch in msg["channels"]:
                    got.channels[ch["id"]] = ch
                    if want(ch["topic"]):
                        sid = len(sub_of) + 1
                        sub_of[sid] = ch["id"]
                        subs.append({"id": sid, "channelId": ch["id"]})
                if subs:
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            continue
        if frame[0] != 1:  # messageData only
            continue
        sid, log_time = struct.unpack_from("<IQ", frame, 1)
        got.frames += 1
        yield got.channels[sub_of[sid]], log_time, bytes(frame[13:])


def watch(
    url: str,
    want: Callable[[str], bool],
    done: Callable[[Received], bool],
    timeout: float = 60.0,
    connect_timeout: float = 60.0,
) -> Received:
    """Subscribe to every advertised topic ``want`` accepts; decode and collect until ``done`` or closed."""
    got = Received()
    with connect(url, connect_timeout) as ws:
        if ws.subprotocol != SUBPROTOCOL:
            raise ConnectionError(f"the server speaks {ws.subprotocol!r}, not {SUBPROTOCOL!r}")
        if done(got):
            return got
        for ch, log_time, payload in frames(ws, got, want, time.monotonic() + timeout):
            decoded = decode(ch["schemaName"], ch["encoding"], payload)
            got.messages.setdefault(ch["topic"], []).append((log_time, decoded))
            if done(got):
                break
    return got


def drain(url: str, timeout: float = 600.0) -> int:
    """A headless client: subscribe to every channel, read until the server closes; messages read.

    ``python -m flotilla.bench.live_client ws://127.0.0.1:PORT`` (needs the ``websockets`` package); what
    :func:`flotilla.bench.live.live` connects as "one client". Nothing is decoded.
    """
    until = time.monotonic() + timeout
    got = Received()
    with connect(url, timeout) as ws:
        for _ in frames(ws, got, lambda topic: True, until):
            pass
    return got.frames


__all__ = ["SUBPROTOCOL", "Received", "connect", "decode", "drain", "frames", "watch"]


if __name__ == "__main__":  # pragma: no cover
    print(drain(sys.argv[1]))
