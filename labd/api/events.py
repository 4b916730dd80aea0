"""Events on the PUB socket: multipart [topic, JSON body].

Subscribers filter by topic prefix (`trial.` gets every trial event). The body repeats the
topic and carries `at`, the wall-clock time of publication (s since the epoch). PUB never blocks:
a subscriber that cannot keep up loses messages beyond its high-water mark, which is right for
telemetry, and the daemon loop never waits for a slow client.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Mapping
from enum import StrEnum
from typing import Any

import zmq

from labd.api.protocol import dumps

_TOPIC = re.compile(r"^[a-z][a-z0-9_]*(\.[a-z0-9_]+)*$")


class Topic(StrEnum):
    STATE = "state"
    QUEUE = "queue"
    TRIAL_STARTED = "trial.started"
    TRIAL_PROGRESS = "trial.progress"
    TRIAL_FINISHED = "trial.finished"
    ETA = "eta"


class EventPublisher:
    """Publishes on a bound PUB socket (sync or `zmq.asyncio`). Call it from one thread only
    (the event loop's): ZeroMQ sockets are not thread-safe."""

    def __init__(self, socket: zmq.Socket, clock: Callable[[], float] = time.time) -> None:
        if socket.type != zmq.PUB:
            raise ValueError("EventPublisher needs a PUB socket")
        # A plain view of the same socket: send never blocks on PUB, so no future is needed.
        self._socket = zmq.Socket.shadow(socket.underlying)
        self._clock = clock

    def publish(self, topic: Topic | str, body: Mapping[str, Any]) -> None:
        """Send `body` (JSON-able; non-finite floats become null) under `topic`."""
        topic = str(topic)
        if not _TOPIC.match(topic):
            raise ValueError(f"topic {topic!r} must be dotted lower-case words")
        message = {"topic": topic, "at": self._clock(), **body}
        self._socket.send_multipart([topic.encode(), dumps(message)], flags=zmq.NOBLOCK)
