"""A minimal client of the Foxglove WebSocket protocol (what Foxglove itself speaks), for tests:
read the server's info and advertisements, subscribe by topic, collect message data.

Protocol: JSON text frames for control (`serverInfo`, `advertise`, `subscribe`); binary frames
for data, opcode 0x01 then the subscription id (uint32 LE), the log time (uint64 LE, ns) and the
payload.
"""

from __future__ import annotations

import json
import struct
import time
from dataclasses import dataclass, field
from typing import Any

from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


@dataclass
class Received:
    topic: str
    log_time: int
    payload: bytes


@dataclass
class FoxgloveClient:
    url: str
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    messages: list[Received] = field(default_factory=list)
    _ws: ClientConnection | None = None
    _subscriptions: dict[int, str] = field(default_factory=dict)

    def __enter__(self) -> FoxgloveClient:
        self._ws = connect(self.url, subprotocols=[SUBPROTOCOL], open_timeout=10).__enter__()
        deadline = time.monotonic() + 10
        while not (self.server_info and self.channels) and time.monotonic() < deadline:
            self._handle(self._ws.recv(timeout=max(deadline - time.monotonic(), 0.01)))
        return self

    def __exit__(self, *exc: object) -> None:
        assert self._ws is not None
        self._ws.__exit__(None, None, None)

    def subscribe(self, *topics: str) -> None:
        assert self._ws is not None
        subscriptions = []
        for topic in topics:
            sub_id = len(self._subscriptions) + 1
            self._subscriptions[sub_id] = topic
            subscriptions.append({"id": sub_id, "channelId": self.channels[topic]["id"]})
        self._ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def receive_for(self, seconds: float) -> None:
        """Collect whatever arrives during `seconds`."""
        assert self._ws is not None
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            try:
                self._handle(self._ws.recv(timeout=left))
            except TimeoutError:
                return

    def _handle(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            message = json.loads(frame)
            if message["op"] == "serverInfo":
                self.server_info = message
            elif message["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in message["channels"]})
            return
        if frame[0] == MESSAGE_DATA:
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            self.messages.append(Received(self._subscriptions[sub_id], log_time, frame[13:]))
