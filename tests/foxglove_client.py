"""A small Foxglove WebSocket client for the tests (``websockets``, protocol ``foxglove.websocket.v1``).

It speaks the protocol itself: reads ``serverInfo`` and ``advertise``, subscribes to the
channels it is asked for, and decodes ``messageData`` frames (opcode 1: subscription id,
log time, payload) with ``foxglove-schemas-protobuf`` (protobuf) or ``json``: an
implementation independent of the server's (the Rust ``foxglove-sdk``).
"""

from __future__ import annotations

import importlib
import json
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

SUBPROTOCOL = "foxglove.sdk.v1"


@dataclass
class Received:
    """What a client saw."""

    server: dict[str, Any] = field(default_factory=dict)
    channels: dict[int, dict[str, Any]] = field(default_factory=dict)  # id -> advertised channel
    messages: dict[str, list[tuple[int, Any]]] = field(
        default_factory=dict
    )  # topic -> (log ns, msg)

    def topics(self) -> dict[str, str]:
        return {c["topic"]: c["schemaName"] for c in self.channels.values()}


def decode(schema_name: str, encoding: str, payload: bytes) -> Any:
    if encoding == "json":
        return json.loads(payload)
    assert encoding == "protobuf", encoding
    name = schema_name.split(".")[-1]
    cls = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)
    msg = cls()
    msg.ParseFromString(payload)
    return msg


def connect(url: str, timeout: float) -> Any:
    """Connect, retrying until the server is up (at most ``timeout`` s)."""
    from websockets.sync.client import connect as ws_connect

    until = time.monotonic() + timeout
    while True:
        try:
            return ws_connect(url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=5)
        except OSError:
            if time.monotonic() > until:
                raise
            time.sleep(0.1)


def watch(
    url: str,
    want: Callable[[str], bool],
    done: Callable[[Received], bool],
    timeout: float = 60.0,
    connect_timeout: float = 60.0,
) -> Received:
    """Subscribe to every advertised topic ``want`` accepts; collect until ``done`` or closed."""
    from websockets.exceptions import ConnectionClosed

    got = Received()
    sub_of: dict[int, int] = {}  # subscription id -> channel id
    with connect(url, connect_timeout) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        until = time.monotonic() + timeout
        while time.monotonic() < until and not done(got):
            try:
                frame = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except ConnectionClosed:
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "serverInfo":
                    got.server = msg
                elif msg["op"] == "advertise":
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
            ch = got.channels[sub_of[sid]]
            decoded = decode(ch["schemaName"], ch["encoding"], bytes(frame[13:]))
            got.messages.setdefault(ch["topic"], []).append((log_time, decoded))
    return got
