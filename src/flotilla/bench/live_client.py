"""A headless Foxglove WebSocket client: ``python -m flotilla.bench.live_client URL``.

It subscribes to every channel the server advertises and reads until the server closes
(the "one client" of ``flotilla bench live``); it prints how many messages it read.
"""

from __future__ import annotations

import json
import sys
import time


def drain(url: str, timeout: float = 600.0) -> int:
    """A headless client: subscribe to every channel, read until the server closes; messages read.

    ``python -m flotilla.bench.live_client ws://127.0.0.1:PORT`` (needs the ``websockets`` package); what
    :func:`flotilla.bench.live.live` connects as "one client".
    """
    from websockets.exceptions import ConnectionClosed  # the test extra's client
    from websockets.sync.client import connect

    until = time.monotonic() + timeout
    while True:
        try:
            ws = connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None)  # type: ignore[list-item]
            break
        except OSError:
            if time.monotonic() > until:
                raise
            time.sleep(0.05)
    n, next_id = 0, 1
    with ws:
        while time.monotonic() < until:
            try:
                frame = ws.recv(timeout=1.0)
            except TimeoutError:
                continue
            except ConnectionClosed:
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        subs.append({"id": next_id, "channelId": ch["id"]})
                        next_id += 1
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            else:
                n += 1
    return n


__all__ = ["drain"]


if __name__ == "__main__":  # pragma: no cover
    print(drain(sys.argv[1]))
