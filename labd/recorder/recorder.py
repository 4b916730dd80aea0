"""The recorder: opens one MCAP file per trial and recovers what a crash left behind."""

from __future__ import annotations

import asyncio
import math
from concurrent.futures import Future
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType

from labd.recorder import metadata, naming
from labd.recorder.clock import TrialClock
from labd.recorder.mcap_file import OpeningRecords, TrialFile
from labd.recorder.recovery import recover
from labd.recorder.trial import (
    DEFAULT_FLUSH_INTERVAL_S,
    DEFAULT_QUEUE_BYTES,
    Tap,
    TrialRecording,
)


class Recorder:
    """Writes each trial to `<data_dir>/<campaign>/<UTC time>_<seq>_<recipe>.mcap`.

    `queue_bytes` is each recording's backlog budget (bytes) before it drops messages,
    `flush_interval_s` the longest a written message waits before its chunk goes to the OS,
    `image_frame` the coordinate frame named in every RawImage. `compression` is lz4 by
    contract (docs/architecture.md); it is a parameter so the benchmark can measure zstd against it.
    `tap`, if given, sees every message a recording accepts (see `TrialRecording`).
    """

    def __init__(self, data_dir: Path, *, queue_bytes: int = DEFAULT_QUEUE_BYTES,
                 flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
                 image_frame: str = "camera",
                 compression: CompressionType = CompressionType.LZ4,
                 tap: Tap | None = None) -> None:
        if isinstance(queue_bytes, bool) or not isinstance(queue_bytes, int) or queue_bytes <= 0:
            raise ValueError(f"queue_bytes must be a positive integer, got {queue_bytes!r}")
        if not (isinstance(flush_interval_s, int | float)
                and math.isfinite(flush_interval_s) and 0 < flush_interval_s <= 10):
            raise ValueError(f"flush_interval_s must be in (0, 10] s, got {flush_interval_s!r}")
        if not image_frame:
            raise ValueError("image_frame must be a non-empty coordinate frame name")
        self.data_dir = Path(data_dir)
        self._queue_bytes = queue_bytes
        self._flush_interval_s = flush_interval_s
        self._image_frame = image_frame
        self._compression = compression
        self._tap = tap
        self._open: set[TrialRecording] = set()

    def open_trial(self, campaign: str, seq: int, recipe_name: str, *, recipe_json: str,
                   config: dict[str, Any], calibration: dict[str, Any] | None,
                   started_monotonic_ns: int | None = None,
                   models: dict[str, Any] | None = None) -> TrialRecording:
        """Start recording a trial; returns at once (the file is created by the writer thread).

        `seq` is the trial's number in the campaign; `recipe_json` the recipe exactly as run
        (stored as metadata and as the `recipe.json` attachment); `config` and `calibration` go
        into metadata (None: no calibration), and so do the learned `models`' cards by name.
        `started_monotonic_ns`, if given, is the instant whose UTC time names the file (default:
        now). Raises ValueError, naming the argument,
        for a bad name or anything that is not JSON."""
        clock = TrialClock.now()
        started_ns = clock.mono0_ns if started_monotonic_ns is None else started_monotonic_ns
        started_wall_ns = clock.log_time(started_ns)
        if isinstance(seq, bool) or not isinstance(seq, int):
            raise TypeError(f"seq must be an integer, got {type(seq).__name__}")
        stem = naming.trial_stem(started_wall_ns, seq, recipe_name)
        final = naming.campaign_dir(self.data_dir, campaign) / (stem + naming.FINAL_SUFFIX)
        recipe = metadata.parse_json_object(recipe_json, "recipe_json")
        opening = OpeningRecords(
            recipe_json=recipe_json,
            recipe=metadata.encode(recipe, "recipe_json"),
            config=metadata.encode(config, "config"),
            calibration=metadata.encode(
                {"available": False} if calibration is None
                else {"available": True, **calibration}, "calibration"),
            versions=metadata.encode(dict(metadata.software_versions()), "versions"),
            clock=metadata.encode({"wall0_ns": clock.wall0_ns, "mono0_ns": clock.mono0_ns,
                                   "started_wall_ns": started_wall_ns,
                                   "campaign": campaign, "seq": seq,
                                   "recipe_name": recipe_name}, "clock"),
            attachment_time_ns=started_wall_ns,
            models=metadata.encode(models, "models") if models else None,
        )
        self._forget_closed()  # else every finished trial stays referenced: a slow leak
        recording = TrialRecording(TrialFile(final, opening, compression=self._compression),
                                   clock, queue_bytes=self._queue_bytes,
                                   flush_interval_s=self._flush_interval_s,
                                   image_frame=self._image_frame, tap=self._tap)
        self._open.add(recording)
        return recording

    @property
    def open_recordings(self) -> tuple[TrialRecording, ...]:
        """Recordings whose file is not yet closed."""
        self._forget_closed()
        return tuple(self._open)

    def recover(self) -> list[Path]:
        """Recover every `.part` under `data_dir` not being written by this recorder (see
        `labd.recorder.recovery`); blocking, so run it before the loop or in a thread."""
        self._forget_closed()
        return recover(self.data_dir, skip=[r.part_path for r in self._open])

    def abort_all(self, reason: str) -> list[Future[Path]]:
        """Abort every open recording (see `TrialRecording.abort`); futures of their paths."""
        return [recording.abort(reason) for recording in self.open_recordings]

    async def shutdown(self, reason: str = "daemon shutdown") -> list[Path]:
        """Abort whatever is still open and wait until every file is closed and renamed."""
        futures = [asyncio.wrap_future(f) for f in self.abort_all(reason)]
        results = await asyncio.gather(*futures, return_exceptions=True)
        self._forget_closed()
        return [r for r in results if isinstance(r, Path)]

    def _forget_closed(self) -> None:
        self._open = {r for r in self._open if r.finished is None or not r.finished.done()}
