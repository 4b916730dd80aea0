"""The daemon's events, sent both to ZeroMQ PUB and to MQTT.

`FanOutPublisher` is an `EventPublisher`, so the daemon hands it wherever it handed the PUB
publisher. Each event goes to PUB exactly as before and then, if MQTT carries it, to the
telemetry outbox: `state` → state, `trial.*` → trial (with `"event"`: started, progress or
finished), `eta` → η (decimated there). Queue changes stay on PUB only.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

import zmq

from labd.api.events import EventPublisher, Topic
from labd.telemetry.publisher import Telemetry

_TRIAL_PREFIX = "trial."


class FanOutPublisher(EventPublisher):
    def __init__(self, socket: zmq.Socket, telemetry: Telemetry,
                 clock: Callable[[], float] = time.time) -> None:
        super().__init__(socket, clock)
        self.telemetry = telemetry

    def publish(self, topic: Topic | str, body: Mapping[str, Any]) -> None:
        super().publish(topic, body)  # validates the topic: a bad one reaches neither side
        forward(self.telemetry, str(topic), body)


def forward(telemetry: Telemetry, topic: str, body: Mapping[str, Any]) -> None:
    """Hand one daemon event to MQTT telemetry, if it is one MQTT carries."""
    if topic == Topic.STATE:
        telemetry.publish_state(body)
    elif topic.startswith(_TRIAL_PREFIX):
        telemetry.publish_trial({"event": topic.removeprefix(_TRIAL_PREFIX), **body})
    elif topic == Topic.ETA:
        telemetry.publish_eta(int(body["t_monotonic_ns"]), float(body["eta_m"]))
