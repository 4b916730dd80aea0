"""The frame pump: every camera frame is measured once and handed to whoever listens.

Listeners are the open trial's capture (which records the image and its η), the settle monitor
and the live η publisher. The vision runs on a worker thread of its own, so the event loop stays
free for the API, the stream's feedback and the recorder while a frame is measured, and each
frame goes to it as soon as it arrives, up to `IN_FLIGHT` ahead of the fan-out.

Each frame's vision time is kept for the open trial's figures (`labd.scheduler.capture`): the
worker's wall time (`last_vision_s`, without the wait for the worker) and its own CPU time
(`last_vision_cpu_s`); the two part where the vision waited for a core or the GIL.

A camera that goes silent (a host stall, a USB hiccup) or fails does not stop the pump, let alone
the daemon: each fault is counted with its message (`faults`, `last_fault`), a failed
acquisition is restarted after `RESTART_BACKOFF_S`, and a trial that saw a fault fails with it.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import structlog

from drivers.ids.source import CameraError, EndOfStreamError, Frame, FrameSource, FrameTimeoutError
from labd.vision.extractor import SurfaceExtractor
from labd.vision.fit import SurfaceFit

log = structlog.get_logger("labd.frames")

FrameListener = Callable[[Frame, SurfaceFit], None]

RESTART_BACKOFF_S = 1.0

IN_FLIGHT = 8
"""Frames handed to the vision's worker ahead of the one being fanned out. Measuring one frame
at a time, the worker waited for the event loop between frames: a frame reached it only after
the previous one's fan-out and two loop turns, and through the loaded daemon a frame's
exposure-to-η latency reached 370 ms (p99 70–120 ms per trial). Ahead of the loop, the worker
measures while the loop fans out, and a loop that was held up finds the frames it owes already
measured."""

Measured = tuple[SurfaceFit, float, float]
"""A frame's fit and its extraction's wall and CPU time (s)."""


class FramePump:
    """Reads `camera` until cancelled, measures each frame with `extractor`, fans out."""

    def __init__(self, camera: FrameSource, extractor: SurfaceExtractor) -> None:
        self.camera = camera
        self.extractor = extractor
        self._listeners: list[FrameListener] = []
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="labd-vision")
        self.frames_seen = 0
        self.last_fit: SurfaceFit | None = None
        self.faults = 0  # camera faults so far (no frame in time, acquisition failed)
        self.last_fault: str | None = None
        self.last_vision_s = 0.0  # the frame being fanned out: its extraction's wall time (s)
        self.last_vision_cpu_s = 0.0  # … and the vision thread's CPU time for it (s)
        self._last_exposure_ns: int | None = None
        self._waiters: list[tuple[int, asyncio.Future[None]]] = []

    def attach(self, listener: FrameListener) -> None:
        self._listeners.append(listener)

    def detach(self, listener: FrameListener) -> None:
        if listener in self._listeners:
            self._listeners.remove(listener)

    async def run(self) -> None:
        """Start the camera and pump frames until cancelled or the source ends."""
        await self.camera.start()
        measuring: asyncio.Queue[tuple[Frame, Future[Measured]] | None] = asyncio.Queue()
        slots = asyncio.Semaphore(IN_FLIGHT)
        reader = asyncio.create_task(self._read(measuring, slots), name="frames-read")
        try:
            while (item := await measuring.get()) is not None:
                frame, pending = item
                fit, self.last_vision_s, self.last_vision_cpu_s = await asyncio.wrap_future(
                    pending)
                slots.release()
                self.frames_seen += 1
                self.last_fit = fit
                for listener in tuple(self._listeners):
                    listener(frame, fit)
                self._last_exposure_ns = frame.host_time_ns
                self._wake(frame.host_time_ns)
            await reader  # the source ended, or the reader failed: its error, if any
        finally:
            reader.cancel()
            await asyncio.gather(reader, return_exceptions=True)
            await self.camera.stop()

    async def _read(self, measuring: asyncio.Queue[tuple[Frame, Future[Measured]] | None],
                    slots: asyncio.Semaphore) -> None:
        """Hand each frame to the vision's worker as soon as it arrives, up to `IN_FLIGHT`
        ahead of the one being fanned out, and queue it for the fan-out; None at the end."""
        try:
            while True:
                try:
                    frame = await self.camera.next_frame()
                except EndOfStreamError:
                    log.info("camera.end_of_stream")
                    return
                except FrameTimeoutError as exc:
                    self._fault(exc)
                    continue
                except CameraError as exc:
                    self._fault(exc)
                    await self._restart()
                    continue
                await slots.acquire()
                measuring.put_nowait((frame, self._executor.submit(self._measure, frame)))
        finally:
            measuring.put_nowait(None)

    async def caught_up(self, t_ns: int, timeout_s: float) -> bool:
        """Wait until a frame exposed at or after host monotonic `t_ns` (ns) has been fanned out,
        and with it every frame before it that is still on its way (late behind the camera's
        buffers or the vision); False if none came within `timeout_s` (s)."""
        if self._last_exposure_ns is not None and self._last_exposure_ns >= t_ns:
            return True
        waiter = asyncio.get_running_loop().create_future()
        entry = (t_ns, waiter)
        self._waiters.append(entry)
        try:
            async with asyncio.timeout(timeout_s):
                await waiter
            return True
        except TimeoutError:
            return False
        finally:
            if entry in self._waiters:
                self._waiters.remove(entry)

    def _wake(self, exposure_ns: int) -> None:
        for t_ns, waiter in tuple(self._waiters):
            if t_ns <= exposure_ns and not waiter.done():
                waiter.set_result(None)

    def _measure(self, frame: Frame) -> Measured:
        """On the vision's worker: the frame's fit, and the extraction's wall and CPU time (s)."""
        started, started_cpu = time.perf_counter(), time.thread_time()
        fit = self.extractor.extract(frame.image)
        return fit, time.perf_counter() - started, time.thread_time() - started_cpu

    def _fault(self, error: CameraError) -> None:
        self.faults += 1
        self.last_fault = f"camera: {error}"
        log.warning("camera.fault", error=str(error), faults=self.faults)

    async def _restart(self) -> None:
        await asyncio.sleep(RESTART_BACKOFF_S)
        try:
            await self.camera.stop()
            await self.camera.start()
        except CameraError as exc:
            self._fault(exc)

    def close(self) -> None:
        self._executor.shutdown(wait=True, cancel_futures=True)
