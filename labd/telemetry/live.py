"""The live view: the running trial's topics over the Foxglove WebSocket protocol.

The recorder hands every message it accepts to `LiveView.offer` (the recorder's `tap`), with the
log time it stamps into the MCAP file, so what Foxglove shows live carries the file's timestamps.
`offer` runs on the event loop and never waits: it drops camera frames down to `image_rate_hz`,
skips everything while no client is subscribed, and appends to a bounded deque (the oldest entry
goes when it is full). A sender thread serialises (JSON, protobuf `foxglove.RawImage`) and logs
to the foxglove-sdk server, whose own threads do the network. The server advertises no
capability: clients can subscribe, not publish, call services or set parameters.
"""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass
from typing import Any, Final

import foxglove
import numpy as np
from foxglove import Channel, Context, Schema
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap_protobuf.schema import build_file_descriptor_set
from pydantic import BaseModel

from labd.recorder import topics
from labd.recorder.mcap_file import encode_image
from labd.telemetry.live_config import LiveConfig

_SEND_REST_S: Final = 0.005  # the sender's rest between passes over the backlog (s)


@dataclass(frozen=True)
class LiveStats:
    offered: int
    sent: int
    decimated: int
    dropped: int
    idle_skipped: int


class LiveView:
    """A Foxglove WebSocket server fed by the recorder. `start()`, then `offer` as the recorder's
    tap, `close()` at the end."""

    def __init__(self, config: LiveConfig, *, name: str = "labd",
                 image_frame: str = "camera") -> None:
        self.config = config
        self._name = name
        self._image_frame = image_frame
        self._image_period_ns = int(1e9 / config.image_rate_hz)
        self._last_image_ns: dict[str, int] = {}
        self._backlog: collections.deque[tuple[str, int, Any]] = collections.deque(
            maxlen=config.backlog_messages)
        self._closing = False
        self._context = Context()
        self._channels: dict[str, Channel] = {}
        self._server: Any = None
        self._thread: threading.Thread | None = None
        self._offered = self._sent = self._decimated = self._idle = 0

    @property
    def port(self) -> int:
        if self._server is None:
            raise RuntimeError("the live view is not started")
        return int(self._server.port)

    def subscribed(self, topic: str) -> bool:
        """Whether a client is subscribed to `topic` now."""
        channel = self._channels.get(topic)
        return channel is not None and channel.has_sinks()

    def start(self) -> None:
        """Advertise the trial topics (the MCAP file's names and schemas) and start serving."""
        image_schema = Schema(name=RawImage.DESCRIPTOR.full_name, encoding="protobuf",
                              data=build_file_descriptor_set(RawImage).SerializeToString())
        for topic in topics.IMAGE_TOPICS:
            self._channels[topic] = Channel(topic, schema=image_schema,
                                            message_encoding="protobuf", context=self._context)
        for spec in topics.JSON_TOPICS:
            schema = Schema(name=spec.schema_name, encoding="jsonschema", data=spec.schema_json())
            self._channels[spec.topic] = Channel(spec.topic, schema=schema,
                                                 message_encoding="json", context=self._context)
        self._server = foxglove.start_server(name=self._name, host=self.config.host,
                                             port=self.config.port, capabilities=[],
                                             context=self._context)
        self._thread = threading.Thread(target=self._send_loop, daemon=True, name="live-view")
        self._thread.start()

    def offer(self, topic: str, log_time: int, payload: Any) -> None:
        """A message the recorder accepted (`payload` a pydantic message or a Mono8 array, not
        to be written into afterwards). Never blocks, never raises for a full backlog."""
        self._offered += 1
        channel = self._channels.get(topic)
        if channel is None or not channel.has_sinks():
            self._idle += 1
            return
        if isinstance(payload, np.ndarray):
            last = self._last_image_ns.get(topic)
            if last is not None and log_time - last < self._image_period_ns:
                self._decimated += 1
                return
            self._last_image_ns[topic] = log_time
        self._backlog.append((topic, log_time, payload))

    def stats(self) -> LiveStats:
        dropped = self._offered - self._idle - self._decimated - self._sent - len(self._backlog)
        return LiveStats(offered=self._offered, sent=self._sent, decimated=self._decimated,
                         dropped=max(dropped, 0), idle_skipped=self._idle)

    def close(self) -> None:
        self._closing = True
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self._server is not None:
            self._server.stop()
            self._server = None

    def _send_loop(self) -> None:
        while not self._closing:
            while self._backlog and not self._closing:
                topic, log_time, payload = self._backlog.popleft()
                self._channels[topic].log(self._encode(log_time, payload), log_time=log_time)
                self._sent += 1
            time.sleep(_SEND_REST_S)  # batch a few ms of messages per pass

    def _encode(self, log_time: int, payload: Any) -> bytes:
        if isinstance(payload, BaseModel):
            return payload.__pydantic_serializer__.to_json(payload, exclude_none=True)
        return encode_image(log_time, payload, self._image_frame)
