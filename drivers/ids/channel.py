"""A bounded hand-off of frames from one producer thread to an asyncio consumer.

Cameras deliver frames on their own thread (the IDS wait call blocks, rendering is CPU work), but
the daemon consumes them in asyncio. The channel holds at most `capacity` frames. When it is full a
real-time producer must not wait, or the driver's own buffers overflow; it drops the frame and the
channel counts it (`overflows`). A simulated or replayed source instead waits for room, so that
"as fast as possible" never loses a frame.
"""

from __future__ import annotations

import asyncio
import threading
from typing import Generic, TypeVar

T = TypeVar("T")

_POLL_S = 0.05
"""How often a waiting producer re-checks whether the channel was closed (s)."""


class _End:
    def __init__(self, error: BaseException | None) -> None:
        self.error = error


class ChannelClosedError(Exception):
    """The producer finished; carries its error, if it failed, as `__cause__`."""


class FrameChannel(Generic[T]):
    """Frames from a thread (`put`, `finish`) to a coroutine (`get`). Create it inside the loop."""

    def __init__(self, capacity: int, *, wait_when_full: bool) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self._loop = asyncio.get_running_loop()
        self._queue: asyncio.Queue[T | _End] = asyncio.Queue()
        self._slots = threading.Semaphore(capacity)
        self._wait = wait_when_full
        self._closed = threading.Event()
        self.overflows = 0

    def put(self, item: T) -> bool:
        """Offer one frame from the producer thread; False if it was dropped or the channel closed.

        A waiting producer blocks until there is room or the channel closes.
        """
        if self._wait:
            while not self._slots.acquire(timeout=_POLL_S):
                if self._closed.is_set():
                    return False
        elif not self._slots.acquire(blocking=False):
            self.overflows += 1
            return False
        if self._closed.is_set():
            return False
        return self._post(item)

    def finish(self, error: BaseException | None = None) -> None:
        """Mark the end of the stream (from the producer thread), with the error that ended it."""
        self._post(_End(error))

    def close(self) -> None:
        """Stop accepting frames and release a producer blocked in `put`."""
        self._closed.set()

    async def get(self) -> T:
        """The next frame; at the end, raises ChannelClosedError caused by the producer's error."""
        item = await self._queue.get()
        if isinstance(item, _End):
            self._queue.put_nowait(item)  # every later get sees the end too
            raise ChannelClosedError("the frame source has stopped") from item.error
        self._slots.release()
        return item

    def _post(self, item: T | _End) -> bool:
        try:
            self._loop.call_soon_threadsafe(self._queue.put_nowait, item)
        except RuntimeError:  # the event loop is closed: nobody is listening any more
            return False
        return True
