"""The frame-source interface every camera implements, and the `Frame` it delivers.

A source is used as

    async with source:                      # open
        await source.configure(roi=..., exposure_s=0.002, frame_rate=180.0)
        await source.start()
        async for frame in source: ...      # until stop(), or the end of a recording
        await source.stop()

Times are integers in ns. `device_time_ns` is the camera's own clock; `host_time_ns` is the same
instant on the host's `time.monotonic_ns()` clock, mapped through timestamp latches
(`drivers.ids.clock`). Frames arrive from a producer thread through a bounded channel
(`drivers.ids.channel`); this module counts what went missing on the way (`DropReport`).
"""

from __future__ import annotations

import asyncio
import dataclasses
import threading
from abc import ABC, abstractmethod
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Self

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from drivers.ids.channel import ChannelClosedError, FrameChannel
from drivers.ids.config import CameraConfig, Roi, TriggerMode


class CameraError(Exception):
    """A camera fault a person can act on; the message says what and what to do."""


class NoCameraError(CameraError):
    """No camera could be opened: no GenTL producer, no device, or not the configured serial."""


class FrameRateUnreachableError(CameraError):
    """The requested frame rate is above what the camera reaches at this ROI and exposure."""

    def __init__(self, requested_hz: float, max_hz: float, roi: Roi, exposure_s: float) -> None:
        self.requested_hz, self.max_hz = requested_hz, max_hz
        super().__init__(
            f"frame_rate = {requested_hz:g} fps is not reachable with ROI {roi.width}×{roi.height}"
            f" and exposure {exposure_s * 1e3:g} ms: the camera's maximum is {max_hz:.2f} fps."
            " Lower frame_rate, shrink roi.height, or shorten exposure_s."
        )


class FrameTimeoutError(CameraError):
    """No frame arrived within the configured timeout."""


class EndOfStreamError(CameraError):
    """The source has no more frames (a recording ended, or the source was stopped)."""


@dataclass(frozen=True, slots=True)
class DropReport:
    """What was lost, seen at one delivered frame.

    `missing` frames were lost right before this one (a gap in frame ids, whatever the cause), so
    they are ids frame_id − missing … frame_id − 1. The totals are cumulative since `start`:
    `missing_total` (every gap), `incomplete_total` (delivered but not filled completely),
    `underruns_total` (the driver had no free buffer, the IDS NumUnderruns counter) and
    `overflow_total` (frames dropped because the consumer fell behind the channel).
    """

    missing: int = 0
    missing_total: int = 0
    incomplete_total: int = 0
    underruns_total: int = 0
    overflow_total: int = 0


@dataclass(frozen=True, slots=True)
class FrameTruth:
    """Exact ground truth beside a synthetic frame: the wall height `eta_m` (m) the frame shows,
    the host monotonic time `time_ns` it really shows it at, and `render`, the renderer's own record
    of what it drew (the surface line in pixels)."""

    eta_m: float
    time_ns: int
    render: Any = None


@dataclass(frozen=True, slots=True)
class Frame:
    """One Mono8 image with its identity and times.

    `image` has shape (roi.height, roi.width) and dtype uint8. `received_ns` is when the frame
    reached the driver on the host clock (after transfer), for latency figures; `host_time_ns` is
    when it was exposed. `underruns` is the driver's own cumulative underrun counter as the
    producer read it; `drops` is filled in at delivery (`FrameSource.next_frame`).
    """

    frame_id: int
    device_time_ns: int
    host_time_ns: int
    image: NDArray[np.uint8]
    roi: Roi
    received_ns: int = 0
    incomplete: bool = False
    underruns: int = 0
    drops: DropReport = DropReport()
    truth: FrameTruth | None = None


@dataclass(frozen=True, slots=True)
class CameraSettings:
    """What the camera actually runs with after configuration (increments applied)."""

    roi: Roi
    exposure_s: float
    frame_rate: float
    trigger: TriggerMode
    max_frame_rate: float | None = None


Emit = Callable[[Frame], bool]
"""The producer's hand-off: returns False when the frame was dropped or the source stopped."""


class FrameSource(ABC):
    """The async interface of every camera. Subclasses implement the `_open`…`_produce` hooks.

    Frames are produced on a thread, by `_produce(emit, stopping)`, which returns when `stopping`
    is set (or when a recording ends). `next_frame` and `async for` deliver them in order with
    their `DropReport`.
    """

    wait_when_full = False
    """Real-time sources drop frames the consumer has no room for; simulated ones wait."""

    def __init__(self, config: CameraConfig) -> None:
        self.config = config
        self.settings: CameraSettings | None = None
        self._opened = False
        self._channel: FrameChannel[Frame] | None = None
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._last_id: int | None = None
        self._missing_total = 0
        self._incomplete_total = 0

    async def __aenter__(self) -> Self:
        await self.open()
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    async def open(self) -> None:
        """Open the device or file and apply the configuration given at construction."""
        if self._opened:
            return
        await asyncio.to_thread(self._open)
        self._opened = True
        try:
            await self.configure()
        except BaseException:
            await self.close()
            raise

    async def configure(self, **changes: Any) -> CameraSettings:
        """Change `roi`, `exposure_s`, `frame_rate` or `trigger` (keyword, config units) while
        stopped, and return what the camera applied. Nothing changes if a value is refused."""
        if not self._opened:
            raise CameraError("open the camera before configuring it")
        if self.running:
            raise CameraError("stop the camera before configuring it")
        allowed = {"roi", "exposure_s", "frame_rate", "trigger"}
        if unknown := set(changes) - allowed:
            raise ValueError(f"configure() takes {sorted(allowed)}; unknown: {sorted(unknown)}")
        merged = self.config.model_dump()
        for key, value in changes.items():
            merged[key] = value.model_dump() if isinstance(value, Roi) else value
        try:
            config = CameraConfig.model_validate(merged)
        except ValidationError as exc:
            raise ValueError(f"camera configuration refused: {exc}") from None
        try:
            self.settings = await asyncio.to_thread(self._apply, config)
        except BaseException:
            if self.settings is not None:  # put back what ran before the refused change
                await asyncio.to_thread(self._apply, self.config)
            raise
        self.config = config
        return self.settings

    @property
    def running(self) -> bool:
        return self._thread is not None

    async def start(self) -> None:
        """Start acquisition; frames queue up until read."""
        if not self._opened:
            raise CameraError("open the camera before starting it")
        if self.running:
            return
        self._channel = FrameChannel(self.config.queue_size, wait_when_full=self.wait_when_full)
        self._stopping.clear()
        self._last_id = None
        self._missing_total = self._incomplete_total = 0
        await asyncio.to_thread(self._begin)
        self._thread = threading.Thread(target=self._run, args=(self._channel,),
                                        name=f"{type(self).__name__}-acquisition", daemon=True)
        self._thread.start()

    async def stop(self) -> None:
        """Stop acquisition and wait for the producer thread to end. Unread frames are dropped."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stopping.set()
        if self._channel is not None:
            self._channel.close()
        self._interrupt()
        await asyncio.to_thread(thread.join)
        await asyncio.to_thread(self._end)

    async def close(self) -> None:
        """Stop if running and release the device or file."""
        await self.stop()
        if self._opened:
            self._opened = False
            await asyncio.to_thread(self._close)

    async def next_frame(self, timeout_s: float | None = None) -> Frame:
        """The next frame, with its drop report. Raises EndOfStreamError when there are no more, and
        FrameTimeoutError after `timeout_s` (default: the config's frame_timeout_s) without one."""
        if self._channel is None:
            raise CameraError("start the camera before reading frames")
        wait = self.config.frame_timeout_s if timeout_s is None else timeout_s
        try:
            # asyncio.timeout, not wait_for: 3.11's wait_for can swallow a cancellation that
            # lands as a frame arrives, and the consumer's task would never stop.
            async with asyncio.timeout(wait):
                frame = await self._channel.get()
        except TimeoutError:
            raise FrameTimeoutError(f"no frame within {wait:g} s (frame_timeout_s)") from None
        except ChannelClosedError as exc:
            if exc.__cause__ is not None:
                raise CameraError(f"acquisition failed: {exc.__cause__}") from exc.__cause__
            raise EndOfStreamError("the frame source has no more frames") from None
        return self._account(frame)

    def __aiter__(self) -> AsyncIterator[Frame]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[Frame]:
        while True:
            try:
                yield await self.next_frame()
            except EndOfStreamError:
                return

    def _account(self, frame: Frame) -> Frame:
        missing = 0
        if self._last_id is not None and frame.frame_id > self._last_id:
            missing = frame.frame_id - self._last_id - 1
        self._last_id = frame.frame_id
        self._missing_total += missing
        self._incomplete_total += frame.incomplete
        report = DropReport(
            missing=missing,
            missing_total=self._missing_total,
            incomplete_total=self._incomplete_total,
            underruns_total=frame.underruns,
            overflow_total=self._channel.overflows if self._channel else 0,
        )
        return dataclasses.replace(frame, drops=report)

    def _run(self, channel: FrameChannel[Frame]) -> None:
        try:
            self._produce(channel.put, self._stopping)
        except BaseException as exc:  # handed to the consumer, which re-raises it
            channel.finish(exc)
        else:
            channel.finish()

    # Hooks. All but _produce run in a worker thread through asyncio.to_thread, so they may block.

    @abstractmethod
    def _open(self) -> None:
        """Open the device or file."""

    @abstractmethod
    def _apply(self, config: CameraConfig) -> CameraSettings:
        """Apply a validated configuration; raise without changing anything if it cannot be."""

    def _begin(self) -> None:  # noqa: B027 - optional hook: most sources need no set-up
        """Prepare acquisition (announce buffers, start the device) before `_produce` runs."""

    @abstractmethod
    def _produce(self, emit: Emit, stopping: threading.Event) -> None:
        """Produce frames with `emit` until `stopping` is set or the source is exhausted."""

    def _interrupt(self) -> None:  # noqa: B027 - optional hook
        """Wake a producer blocked in a driver call (it then sees `stopping`)."""

    def _end(self) -> None:  # noqa: B027 - optional hook
        """Undo `_begin` after the producer thread has returned."""

    @abstractmethod
    def _close(self) -> None:
        """Release the device or file."""
