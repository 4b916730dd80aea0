"""What waits for the broker: a bounded FIFO that drops its oldest message when full."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class Message:
    """One MQTT publication, its payload already encoded (a snapshot of the event)."""

    topic: str
    payload: bytes
    qos: int
    retain: bool = False


class Outbox:
    """A FIFO of at most `capacity` messages. A message put into a full outbox pushes out the
    oldest one, and `dropped` counts every message lost that way."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, not {capacity}")
        self.capacity = capacity
        self.dropped = 0
        self._messages: deque[Message] = deque()

    def __len__(self) -> int:
        return len(self._messages)

    def put(self, message: Message) -> None:
        """Append `message`, dropping the oldest if the outbox is full."""
        if len(self._messages) == self.capacity:
            self._messages.popleft()
            self.dropped += 1
        self._messages.append(message)

    def take(self) -> Message | None:
        """Remove and return the oldest message, or None when empty."""
        return self._messages.popleft() if self._messages else None

    def put_back(self, message: Message) -> None:
        """Return a taken message whose delivery failed to the front. It is older than everything
        here, so if the outbox filled up meanwhile it is the one dropped."""
        if len(self._messages) == self.capacity:
            self.dropped += 1
            return
        self._messages.appendleft(message)
