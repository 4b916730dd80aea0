"""A trial being recorded: a non-blocking front for the event loop, a writer thread behind it.

The loop-side calls (`image`, `setpoint`, …) check their input, stamp it onto the trial's time
base and put it on a queue; they never touch the disk and never wait. The writer thread
serialises (protobuf, JSON), compresses (lz4, inside the mcap Writer) and writes, flushing a
chunk at least every `flush_interval_s` while data is pending.

The queue is bounded by bytes, not by count: a frame weighs 768 kB and a setpoint a few hundred
bytes. If the writer ever falls behind by more than the budget, new messages are dropped and
counted, so the loop is never blocked by a slow disk; at the default 512 MiB that is about 3.5 s
of 180 fps ROI frames. Frames may not use the last 1/8 of the budget (at most 16 MiB), so when
frames overflow, the small measurement topics are still recorded.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, TypeVar

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel

from labd.recorder import metadata, topics
from labd.recorder.clock import TrialClock
from labd.recorder.mcap_file import TrialFile
from labd.recorder.modes import Band

DEFAULT_QUEUE_BYTES: Final = 512 * 1024 * 1024
DEFAULT_FLUSH_INTERVAL_S: Final = 0.1
_JSON_MESSAGE_BYTES: Final = 512  # budget charge for a JSON message, before it is serialised
# Part of the budget only small JSON messages may use: if frames ever overflow the queue, the
# setpoints, feedback and η (the trial's measurements) still get through.
_JSON_RESERVE_BYTES: Final = 16 * 1024 * 1024
_UINT32: Final = 2**32
_BATCH_REST_S: Final = 0.005  # writer rest between passes over the queue (s)
_WAKE_UP_SLACK_NS: Final = 10_000_000  # a thread on a busy 2-core machine wakes a few ms late


class RecordingClosedError(RuntimeError):
    """A message or a second finish arrived after `finish`/`abort`."""


Tap = Callable[[str, int, Any], None]
"""Called on the loop with (topic, log time ns, payload) for every message a recording accepts;
the payload is the pydantic message or the Mono8 array the file gets. It must not block (the
live view's `offer`)."""


class RecorderError(RuntimeError):
    """The writer thread failed (disk full, I/O error…); the `.part` is left for recovery."""


@dataclass(frozen=True)
class RecordingStats:
    """A snapshot of one recording. Sizes in bytes, times in s.

    `written` counts messages handed to the file per topic, `dropped` those refused because the
    queue's byte budget was full (or the writer had failed), `lost` those queued but never
    written because the writer failed. `file_bytes` is the file's size at the last flush (once
    finished, its final size), `payload_bytes` the serialised messages before compression.
    `max_flush_latency_s` is the longest any message waited from its call until its chunk
    reached the OS. `writer_cpu_s` is the writer thread's own CPU time.
    """

    path: Path
    state: str
    written: dict[str, int]
    dropped: dict[str, int]
    lost: int
    queued_messages: int
    queued_bytes: int
    queue_high_water_messages: int
    queue_high_water_bytes: int
    payload_bytes: int
    file_bytes: int
    flushes: int
    flushed_messages: int
    max_flush_latency_s: float
    writer_cpu_s: float
    error: str | None

    @property
    def messages_dropped(self) -> int:
        return sum(self.dropped.values())

    @property
    def messages_written(self) -> int:
        return sum(self.written.values())


@dataclass(slots=True)
class _Entry:
    topic: str
    log_time: int
    sequence: int | None
    payload: NDArray[np.uint8] | BaseModel
    charge: int
    queued_ns: int


@dataclass(slots=True)
class _Finish:
    trial_row: dict[str, str]
    future: Future[Path]


@dataclass
class _WriterCounters:
    """Written by the writer thread only; the loop reads them for `stats()`."""

    written: Counter[str] = field(default_factory=Counter)
    lost: int = 0
    payload_bytes: int = 0
    file_bytes: int = 0
    flushes: int = 0
    flushed_messages: int = 0
    max_flush_latency_ns: int = 0
    cpu_s: float = 0.0


class TrialRecording:
    """One trial's recording. Create it with `Recorder.open_trial`; every method here is safe to
    call from the event loop (none blocks on the disk)."""

    def __init__(self, trial_file: TrialFile, clock: TrialClock, *, queue_bytes: int,
                 flush_interval_s: float, image_frame: str, tap: Tap | None = None) -> None:
        self.clock = clock
        self._tap = tap
        self._file = trial_file
        self._queue_budget = queue_bytes
        self._image_budget = queue_bytes - min(_JSON_RESERVE_BYTES, queue_bytes // 8)
        self._flush_interval_ns = int(flush_interval_s * 1e9)
        self._image_frame = image_frame
        self._queue: queue.SimpleQueue[_Entry | _Finish] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._queued_bytes = 0
        self._queued_messages = 0
        self._high_water_bytes = 0
        self._high_water_messages = 0
        self._dropped: Counter[str] = Counter()
        self._sequences: Counter[str] = Counter()
        self._finish_future: Future[Path] | None = None
        self._error: BaseException | None = None
        self._counters = _WriterCounters()
        # Writer-thread state: when the oldest message not yet flushed was queued (None: nothing
        # pending), and how long recent flushes took (the chunk is compressed then).
        self._oldest_pending_ns: int | None = None
        self._flush_cost_ns = 0
        self._cpu_start_s = 0.0
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f"mcap-writer {trial_file.final_path.name}")
        self._thread.start()

    # ----- loop side -------------------------------------------------------------------------

    @property
    def path(self) -> Path:
        """The file's final `.mcap` path (while recording, the data is in `path` + `.part`)."""
        return self._file.final_path

    @property
    def part_path(self) -> Path:
        return self._file.part_path

    @property
    def finished(self) -> Future[Path] | None:
        """The future of `finish`/`abort` once one was called, else None."""
        return self._finish_future

    def image(self, t_ns: int, frame_id: int, image: NDArray[np.uint8]) -> bool:
        """Queue one camera frame: `t_ns` its host time (monotonic ns), `frame_id` the camera's
        frame counter (stored as the message's sequence), `image` a 2-D uint8 Mono8 array.

        The array is kept, not copied: the caller must not write into it afterwards. Returns
        False if it was dropped because the writer is behind by the whole queue budget."""
        log_time = self.clock.log_time(t_ns)
        sequence = _non_negative_int(frame_id, "frame_id")
        if not isinstance(image, np.ndarray):
            raise TypeError(f"image must be a numpy array, got {type(image).__name__}")
        if image.dtype != np.uint8 or image.ndim != 2 or 0 in image.shape:
            raise ValueError(f"image must be a non-empty 2-D uint8 (Mono8) array, got "
                             f"dtype {image.dtype} shape {image.shape}")
        return self._put(topics.CAMERA_IMAGE, log_time, sequence % _UINT32, image, image.nbytes,
                         self._image_budget)

    def band(self, t_ns: int, frame_id: int, band: Band, frame_shape: tuple[int, int]) -> bool:
        """Queue the band of a frame (recording mode `band`): its pixels on `/camera/band` and
        where they came from on `/camera/band_geometry`, both stamped like the frame. The
        pixels are kept, not copied. Returns False if the pixels were dropped."""
        sequence = _non_negative_int(frame_id, "frame_id")
        pixels = band.pixels
        if pixels.dtype != np.uint8 or pixels.ndim != 2 or 0 in pixels.shape:
            raise ValueError(f"band must be a non-empty 2-D uint8 array, got dtype "
                             f"{pixels.dtype} shape {pixels.shape}")
        geometry = topics.BandGeometry(
            frame_id=sequence, image_slope=band.image_slope, intercept_px=band.intercept_px,
            half_height_px=band.half_height_px, frame_height=frame_shape[0],
            frame_width=frame_shape[1])
        if not self._put(topics.CAMERA_BAND, self.clock.log_time(t_ns), sequence % _UINT32,
                         pixels, pixels.nbytes, self._image_budget):
            return False
        return self._put_json(topics.CAMERA_BAND_GEOMETRY, t_ns, geometry, sequence % _UINT32)

    def setpoint(self, t_ns: int, setpoint: topics.Setpoint | dict[str, Any]) -> bool:
        """Queue a setpoint (a `topics.Setpoint`, or its fields, which are validated); its `seq`
        is the message sequence."""
        message = _typed(topics.Setpoint, setpoint)
        return self._put_json(topics.ROBOT_SETPOINT, t_ns, message, message.seq % _UINT32)

    def feedback(self, t_ns: int, feedback: topics.Feedback | dict[str, Any]) -> bool:
        """Queue a controller read-back (a `topics.Feedback`, or its fields)."""
        return self._put_json(topics.ROBOT_FEEDBACK, t_ns, _typed(topics.Feedback, feedback))

    def eta(self, t_ns: int, surface: topics.SurfaceEta | dict[str, Any]) -> bool:
        """Queue one frame's measured surface (a `topics.SurfaceEta`, or its fields). `t_ns`
        should be the frame's host time so η lines up with its image; `frame_id` is the
        sequence. None values (what the vision pipeline reports for NaN) are left out of the
        message."""
        message = _typed(topics.SurfaceEta, surface)
        return self._put_json(topics.SLOSH_ETA, t_ns, message, message.frame_id % _UINT32)

    def model_eta(self, t_ns: int, predictions: topics.ModelEta | dict[str, Any]) -> bool:
        """Queue the models' predicted η (m): a `topics.ModelEta`, or its fields, e.g.
        {"analytic": …, "enhanced": …}."""
        return self._put_json(topics.MODEL_ETA, t_ns, _typed(topics.ModelEta, predictions))

    def event(self, t_ns: int, kind: str, **detail: Any) -> bool:
        """Queue a trial event: `kind` one of started, motion_done, settled, aborted, fault,
        finished; `detail` any JSON values (finite numbers only)."""
        message = topics.TrialEvent.model_validate({"kind": kind, "detail": detail})
        return self._put_json(topics.TRIAL_EVENT, t_ns, message)

    def finish(self, trial_row: dict[str, Any], status: str) -> Future[Path]:
        """Close the file: add the trial row (with `status`) as metadata, write the index, fsync,
        rename `.part` → `.mcap`. Returns a future of the final path (in asyncio:
        `await asyncio.wrap_future(recording.finish(row, "completed"))`); it raises
        RecorderError if the writer failed. A row that is not JSON raises here, before anything
        changes, naming the key."""
        if not isinstance(status, str) or not status:
            raise ValueError(f"status must be a non-empty string, got {status!r}")
        row = metadata.encode({**trial_row, "status": status}, "trial_row")
        with self._lock:
            if self._finish_future is not None:
                raise RecordingClosedError(f"{self.path.name} is already finished")
            future: Future[Path] = Future()
            self._finish_future = future
        self._queue.put(_Finish(row, future))
        return future

    def abort(self, reason: str) -> Future[Path]:
        """Finish now with status "aborted": an `aborted` event carrying `reason`, then the file
        closed as by `finish`. Idempotent: once finishing, returns the existing future, so a
        daemon shutdown can abort whatever is still open."""
        with self._lock:
            existing = self._finish_future
        if existing is not None:
            return existing
        try:
            self.event(time.monotonic_ns(), topics.TrialEventKind.ABORTED, reason=reason)
            return self.finish({"reason": reason}, "aborted")
        except RecordingClosedError:  # a finish() from another thread came first
            assert self._finish_future is not None
            return self._finish_future

    def stats(self) -> RecordingStats:
        counters = self._counters
        with self._lock:
            queued_messages, queued_bytes = self._queued_messages, self._queued_bytes
            high_messages, high_bytes = self._high_water_messages, self._high_water_bytes
            dropped = dict(self._dropped)
        return RecordingStats(
            path=self.path, state=self._state(), written=dict(counters.written), dropped=dropped,
            lost=counters.lost, queued_messages=queued_messages, queued_bytes=queued_bytes,
            queue_high_water_messages=high_messages, queue_high_water_bytes=high_bytes,
            payload_bytes=counters.payload_bytes, file_bytes=counters.file_bytes,
            flushes=counters.flushes, flushed_messages=counters.flushed_messages,
            max_flush_latency_s=counters.max_flush_latency_ns / 1e9,
            writer_cpu_s=counters.cpu_s,
            error=None if self._error is None else repr(self._error))

    def _state(self) -> str:
        if self._error is not None:
            return "failed"
        if self._finish_future is None:
            return "recording"
        return "finished" if self._finish_future.done() else "finishing"

    def _put_json(self, topic: str, t_ns: int, message: BaseModel,
                  sequence: int | None = None) -> bool:
        return self._put(topic, self.clock.log_time(t_ns), sequence, message, _JSON_MESSAGE_BYTES,
                         self._queue_budget)

    def _put(self, topic: str, log_time: int, sequence: int | None,
             payload: NDArray[np.uint8] | BaseModel, charge: int, budget: int) -> bool:
        with self._lock:
            if self._finish_future is not None:
                raise RecordingClosedError(f"{self.path.name} is finished; {topic} refused")
            if self._error is not None or self._queued_bytes + charge > budget:
                self._dropped[topic] += 1
                return False
            self._queued_bytes += charge
            self._queued_messages += 1
            self._high_water_bytes = max(self._high_water_bytes, self._queued_bytes)
            self._high_water_messages = max(self._high_water_messages, self._queued_messages)
            if sequence is None:
                sequence = self._sequences[topic] % _UINT32
                self._sequences[topic] += 1
        self._queue.put(_Entry(topic, log_time, sequence, payload, charge, time.monotonic_ns()))
        if self._tap is not None:
            # A watcher's failure must never cost the trial its recording.
            with contextlib.suppress(Exception):
                self._tap(topic, log_time, payload)
        return True

    # ----- writer thread ---------------------------------------------------------------------

    def _run(self) -> None:
        self._cpu_start_s = time.thread_time()
        try:
            self._file.open()
        except Exception as exc:  # reported through stats and the finish future
            self._fail(exc)
        while True:
            try:
                item = self._queue.get(timeout=self._until_flush_s())
            except queue.Empty:
                item = None
            while item is not None:  # drain everything queued, then rest
                if isinstance(item, _Finish):
                    self._complete(item)
                    return
                if self._write(item) and self._oldest_pending_ns is None:
                    self._oldest_pending_ns = item.queued_ns
                if self._until_flush_s() == 0.0:
                    self._flush()
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    item = None
            if self._until_flush_s() == 0.0:
                self._flush()
            # Rest a little so a few ms of messages are written in one pass: ~200 wake-ups a
            # second instead of one per message (~1,100/s), each competing for the GIL.
            time.sleep(min(_BATCH_REST_S, self._until_flush_s() or _BATCH_REST_S))

    def _until_flush_s(self) -> float | None:
        """Seconds until the pending chunk is due (0.0: now), or None when nothing is pending.

        The interval counts from when the oldest pending message was queued, not written, and
        the flush starts early by what recent ones took, so the bound holds end to end even when
        the writer is behind."""
        if self._oldest_pending_ns is None:
            return None
        lead_ns = min(self._flush_cost_ns + _WAKE_UP_SLACK_NS, self._flush_interval_ns // 2)
        due_ns = self._oldest_pending_ns + self._flush_interval_ns - lead_ns
        return max(0.0, (due_ns - time.monotonic_ns()) / 1e9)

    def _write(self, entry: _Entry) -> bool:
        counters = self._counters
        try:
            if self._error is not None:
                counters.lost += 1
                return False
            assert entry.sequence is not None
            if isinstance(entry.payload, np.ndarray):
                size = self._file.write_image(entry.log_time, entry.sequence, entry.payload,
                                              self._image_frame, entry.topic)
            else:
                size = self._file.write_json(entry.topic, entry.log_time, entry.sequence,
                                             entry.payload)
            counters.written[entry.topic] += 1
            counters.payload_bytes += size
            return True
        except Exception as exc:  # the disk or the writer failed: keep the loop unaffected
            counters.lost += 1
            self._fail(exc)
            return False
        finally:
            with self._lock:
                self._queued_bytes -= entry.charge
                self._queued_messages -= 1

    def _flush(self) -> None:
        """Close the chunk of the messages written since the last flush."""
        oldest_ns = self._oldest_pending_ns
        if oldest_ns is None or self._error is not None:
            return
        self._oldest_pending_ns = None
        counters = self._counters
        started_ns = time.monotonic_ns()
        try:
            counters.file_bytes = self._file.flush()
        except Exception as exc:
            self._fail(exc)
            return
        done_ns = time.monotonic_ns()
        # A slowly forgetting maximum: one quick flush must not cancel the lead a slow one set.
        self._flush_cost_ns = max(done_ns - started_ns, self._flush_cost_ns * 7 // 8)
        counters.flushes += 1
        counters.cpu_s = time.thread_time() - self._cpu_start_s
        counters.flushed_messages = sum(counters.written.values())
        counters.max_flush_latency_ns = max(counters.max_flush_latency_ns, done_ns - oldest_ns)

    def _complete(self, finish: _Finish) -> None:
        if self._error is None:
            try:
                self._flush()
                final = self._file.finish(finish.trial_row)
                self._counters.file_bytes = final.stat().st_size
                self._counters.cpu_s = time.thread_time() - self._cpu_start_s
                finish.future.set_result(final)
                return
            except Exception as exc:
                self._fail(exc)
        error = RecorderError(f"recording {self.part_path.name} failed: {self._error!r}; the "
                              ".part is left for recovery")
        error.__cause__ = self._error
        finish.future.set_exception(error)

    def _fail(self, exc: BaseException) -> None:
        with self._lock:
            if self._error is None:
                self._error = exc
        self._file.abandon()


M = TypeVar("M", bound=BaseModel)


def _typed(model: type[M], message: M | dict[str, Any]) -> M:
    """A message the scheduler built (validated when it was made) as it is; fields, validated."""
    return message if isinstance(message, model) else model.model_validate(message)


def _non_negative_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    if value < 0:
        raise ValueError(f"{name} must be ≥ 0, got {value}")
    return int(value)
