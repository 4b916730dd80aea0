"""The file-backed mock camera: frames from a labd MCAP recording or from a folder of images.

An MCAP file's `/camera/image` topic holds protobuf `foxglove.RawImage` (mono8) messages whose
log_time is the frame's time on the recording host's clock. The replay keeps each message's
`sequence` as the frame id (labd's recorder writes the camera frame id there; when a file has no
sequence numbers the frames are numbered in order), so gaps in the recording show up as drops
again. An image folder is read in file-name order, every image as Mono8, at `folder_rate`.

Frame k is delivered at t₀ + (t_k − t_first)/speed on the host monotonic clock, which is its
`host_time_ns`; with speed 0 the frames come as fast as the consumer reads them, at simulated
times with the same spacing. `device_time_ns` is the recorded time t_k (ns).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from numpy.typing import NDArray

from drivers.ids.config import CameraConfig, Roi
from drivers.ids.source import CameraError, CameraSettings, Emit, Frame, FrameSource

IMAGE_SUFFIXES = frozenset({".png", ".pgm", ".tif", ".tiff", ".bmp", ".jpg", ".jpeg"})
RAW_IMAGE_SCHEMA = "foxglove.RawImage"


@dataclass(frozen=True, slots=True)
class RecordedFrame:
    """One stored frame: its id, recorded time (ns) and Mono8 pixels."""

    frame_id: int
    time_ns: int
    image: NDArray[np.uint8]


def mcap_frames(path: Path, topic: str) -> Iterator[RecordedFrame]:
    """The mono8 `foxglove.RawImage` frames on `topic` of an MCAP file, in log-time order."""
    last_id = -1
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for schema, channel, message, image in reader.iter_decoded_messages(topics=[topic]):
            if schema is None or schema.name != RAW_IMAGE_SCHEMA:
                found = schema.name if schema else "no schema"
                raise CameraError(f"{path}: topic {channel.topic} holds {found}, "
                                  f"not {RAW_IMAGE_SCHEMA}")
            if image.encoding != "mono8":
                raise CameraError(f"{path}: frame at log_time {message.log_time} is "
                                  f"{image.encoding!r}; the camera replays mono8 only")
            if image.step < image.width or len(image.data) < image.step * image.height:
                raise CameraError(f"{path}: frame at log_time {message.log_time} has "
                                  f"{len(image.data)} bytes, too few for {image.width}×"
                                  f"{image.height} with step {image.step}")
            rows = np.frombuffer(image.data, dtype=np.uint8, count=image.step * image.height)
            pixels = rows.reshape(image.height, image.step)[:, : image.width]
            frame_id = message.sequence if message.sequence > last_id else last_id + 1
            last_id = frame_id
            yield RecordedFrame(frame_id, message.log_time, np.array(pixels))


def folder_frames(path: Path, rate_hz: float) -> Iterator[RecordedFrame]:
    """The images of a folder, in file-name order, read as Mono8, `rate_hz` apart."""
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    for index, file in enumerate(files):
        image = cv2.imread(str(file), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise CameraError(f"{file}: not a readable image")
        if image.dtype != np.uint8:
            raise CameraError(f"{file}: {image.dtype} pixels; the camera replays Mono8 only")
        if image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        yield RecordedFrame(index, round(index * 1e9 / rate_hz), image)


class ReplayCamera(FrameSource):
    """Plays `config.replay.path` back through the frame-source interface.

    The ROI cannot be changed on a recording: the applied settings report the recorded frame size
    and the rate measured from the first frames. `clock` is the host monotonic clock (ns).
    """

    def __init__(self, config: CameraConfig, *,
                 clock: Callable[[], int] = time.monotonic_ns) -> None:
        super().__init__(config)
        self._clock = clock
        self._path: Path | None = None
        self.wait_when_full = config.replay.speed == 0

    def _frames(self) -> Iterator[RecordedFrame]:
        assert self._path is not None
        replay = self.config.replay
        if self._path.is_dir():
            return folder_frames(self._path, replay.folder_rate)
        return mcap_frames(self._path, replay.topic)

    def _open(self) -> None:
        path = self.config.replay.path
        if path is None or not path.exists():
            raise CameraError(f"replay.path {path} does not exist")
        self._path = path

    def _apply(self, config: CameraConfig) -> CameraSettings:
        first: list[RecordedFrame] = []
        for frame in self._frames():
            first.append(frame)
            if len(first) == 2:
                break
        if not first:
            what = "image" if self._path and self._path.is_dir() else f"{config.replay.topic}"
            raise CameraError(f"{self._path}: no {what} frames to replay")
        height, width = first[0].image.shape
        rate = config.frame_rate
        if len(first) == 2 and first[1].time_ns > first[0].time_ns:
            rate = 1e9 / (first[1].time_ns - first[0].time_ns)
        self.wait_when_full = config.replay.speed == 0
        return CameraSettings(roi=Roi(x=config.roi.x, y=config.roi.y, width=width, height=height),
                              exposure_s=config.exposure_s, frame_rate=rate,
                              trigger=config.trigger)

    def _produce(self, emit: Emit, stopping: threading.Event) -> None:
        replay = self.config.replay
        start_ns = self._clock()
        pass_offset_ns, id_offset = 0, 0
        while True:
            first_ns: int | None = None
            last = RecordedFrame(-1, 0, np.empty((0, 0), np.uint8))
            for recorded in self._frames():
                if first_ns is None:
                    first_ns = recorded.time_ns
                elapsed_ns = recorded.time_ns - first_ns + pass_offset_ns
                if replay.speed > 0:
                    due_ns = start_ns + round(elapsed_ns / replay.speed)
                    wait_s = (due_ns - self._clock()) * 1e-9
                    if wait_s > 0 and stopping.wait(wait_s):
                        return
                else:
                    due_ns = start_ns + elapsed_ns
                if stopping.is_set():
                    return
                frame = Frame(frame_id=recorded.frame_id + id_offset,
                              device_time_ns=recorded.time_ns, host_time_ns=due_ns,
                              image=recorded.image, roi=self.settings.roi if self.settings
                              else self.config.roi, received_ns=due_ns)
                emit(frame)
                last = recorded
            if not replay.loop or first_ns is None:
                return
            period_ns = round(1e9 / self.settings.frame_rate) if self.settings else 0
            pass_offset_ns += last.time_ns - first_ns + period_ns
            id_offset += last.frame_id + 1

    def _close(self) -> None:
        self._path = None
