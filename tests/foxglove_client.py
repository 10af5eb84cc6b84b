"""A Foxglove viewer as Foxglove Studio connects: the WebSocket protocol spoken raw (its
subprotocol, the server's advertisement, a subscription to every channel, the binary message
frames). One place for the bridge's tests and the benchmark's viewer."""

from __future__ import annotations

import json
import struct
import time
from collections import defaultdict
from collections.abc import Callable

from websockets.sync.client import connect

PROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01  # the protocol's binary opcode for a subscribed channel's message


def listen(
    url: str,
    seconds: float,
    on_first: tuple[str, Callable[[], None]] | None = None,
    first_within_s: float = 60.0,
) -> tuple[dict[str, dict], dict[str, list[tuple[int, bytes]]]]:
    """Subscribe to every channel advertised and collect for ``seconds``: (the channels by topic,
    each topic's (log time ns, payload) messages). ``on_first``: (topic, callback): the callback
    is called when that topic's first message has come, and the ``seconds`` count from then
    (waiting ``first_within_s`` at most for it)."""
    channels: dict[int, dict] = {}
    received: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    subscription_topic: dict[int, str] = {}
    with connect(url, subprotocols=[PROTOCOL], max_size=None, open_timeout=10) as ws:
        assert ws.subprotocol == PROTOCOL
        end = time.monotonic() + (seconds if on_first is None else first_within_s)
        while time.monotonic() < end:
            try:
                message = ws.recv(timeout=max(0.05, end - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(message, str):
                op = json.loads(message)
                if op["op"] == "advertise":
                    subscriptions = []
                    for channel in op["channels"]:
                        channels[channel["id"]] = channel
                        sub = len(subscription_topic) + 1
                        subscription_topic[sub] = channel["topic"]
                        subscriptions.append({"id": sub, "channelId": channel["id"]})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
                continue
            opcode, sub, log_time = struct.unpack_from("<BIQ", message)
            if opcode == MESSAGE_DATA:
                topic = subscription_topic[sub]
                received[topic].append((log_time, message[13:]))
                if on_first is not None and topic == on_first[0] and len(received[topic]) == 1:
                    on_first[1]()
                    end = time.monotonic() + seconds
    return {c["topic"]: c for c in channels.values()}, received
