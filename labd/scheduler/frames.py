"""The frame pump: every camera frame is measured once and handed to whoever listens.

Listeners are the open trial's capture (which records the image and its η), the settle monitor
and the live η publisher. The vision runs on a worker thread of its own, so the event loop stays
free for the API, the stream's feedback and the recorder while a frame is measured.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import structlog

from drivers.ids.source import EndOfStreamError, Frame, FrameSource
from labd.vision.extractor import SurfaceExtractor
from labd.vision.fit import SurfaceFit

log = structlog.get_logger("labd.frames")

FrameListener = Callable[[Frame, SurfaceFit], None]


class FramePump:
    """Reads `camera` until cancelled, measures each frame with `extractor`, fans out."""

    def __init__(self, camera: FrameSource, extractor: SurfaceExtractor) -> None:
        self.camera = camera
        self.extractor = extractor
        self._listeners: list[FrameListener] = []
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="labd-vision")
        self.frames_seen = 0
        self.last_fit: SurfaceFit | None = None

    def attach(self, listener: FrameListener) -> None:
        self._listeners.append(listener)

    def detach(self, listener: FrameListener) -> None:
        if listener in self._listeners:
            self._listeners.remove(listener)

    async def run(self) -> None:
        """Start the camera and pump frames until cancelled or the source ends."""
        loop = asyncio.get_running_loop()
        await self.camera.start()
        try:
            while True:
                try:
                    frame = await self.camera.next_frame()
                except EndOfStreamError:
                    log.info("camera.end_of_stream")
                    return
                fit = await loop.run_in_executor(self._executor, self.extractor.extract,
                                                 frame.image)
                self.frames_seen += 1
                self.last_fit = fit
                for listener in tuple(self._listeners):
                    listener(frame, fit)
        finally:
            await self.camera.stop()

    def close(self) -> None:
        self._executor.shutdown(wait=True, cancel_futures=True)
