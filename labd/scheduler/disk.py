"""The data disk: is there room for the next trial, and what to do when a trial ran out of it.

A trial's file is mostly camera frames, and camera noise hardly compresses (lz4 saves ~20 %),
so its size is close to frame bytes × frame rate × recording time. Before each trial the engine
compares the free space with that estimate plus a margin and, when it is short, pauses the
campaign with the reason "disk" instead of starting a trial that would fill the disk. A trial that
still runs out of space fails; its partial file is recovered on the spot when the disk has room
for the copy, and otherwise left as `.part` for the start-up recovery.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import structlog

from labd.recorder.naming import recovering_path
from labd.recorder.recovery import recover_part
from plans.recipe import Recipe

log = structlog.get_logger("labd.disk")

MiB = 1024 * 1024

JSON_BYTES_PER_S = 400_000
"""Setpoints, feedback, η and model topics (250 Hz and 180 Hz of ~300-byte JSON), generously."""

ESTIMATE_SAFETY = 1.25
"""The estimate is multiplied by this: lz4 may save nothing, and the settle wait can run long."""


class DiskError(RuntimeError):
    """The data disk is short of space or failed a write; the campaign pauses with reason
    "disk: …"."""


@dataclass(frozen=True)
class DiskBudget:
    """How much a trial will write and whether the disk under `data_dir` has room for it.

    `image_bytes_per_s`: the camera bytes the recorder stores per second (what the recording
    mode keeps of width × height × frame rate); `margin_bytes`: space always left free."""

    data_dir: Path
    image_bytes_per_s: float
    margin_bytes: int
    free_bytes: Callable[[Path], int] = lambda path: shutil.disk_usage(path).free

    def expected_bytes(self, recipe: Recipe) -> int:
        """The trial's file size (bytes), over-estimated: motion plus `settle_s` recorded."""
        seconds = recipe.duration + recipe.settle_s
        rate = self.image_bytes_per_s + JSON_BYTES_PER_S
        return int(seconds * rate * ESTIMATE_SAFETY)

    def shortfall(self, recipe: Recipe) -> str | None:
        """None if the trial fits, else the pause reason, naming both figures."""
        needed = self.expected_bytes(recipe) + self.margin_bytes
        free = self.free_bytes(self.data_dir)
        if free >= needed:
            return None
        return (f"disk: {free / MiB:.0f} MiB free in {self.data_dir}, the next trial "
                f"({recipe.name}) needs about {self.expected_bytes(recipe) / MiB:.0f} MiB plus "
                f"the {self.margin_bytes / MiB:.0f} MiB margin (recorder.min_free_mib); free "
                "some space or lower the recording's size, then run.resume")


def disk_failure_reason(error: BaseException) -> str:
    """The pause reason for a recording the disk failed, naming the OS error."""
    cause: BaseException | None = error
    while cause is not None and not isinstance(cause, OSError):
        cause = cause.__cause__
    if isinstance(cause, OSError) and cause.errno == errno.ENOSPC:
        return ("disk: the data disk is full (No space left on device); the trial's recording "
                "stopped. Free some space, then run.resume")
    detail = str(cause) if cause is not None else str(error)
    return f"disk: writing the trial's recording failed ({detail})"


async def salvage(part: Path) -> Path:
    """Make a failed recording readable now if the disk has room for the copy; returns the
    recovered file, or the `.part` left for the start-up recovery."""
    if not part.exists():
        return part
    try:
        return await asyncio.to_thread(recover_part, part)
    except OSError as exc:
        with contextlib.suppress(OSError):
            recovering_path(part).unlink(missing_ok=True)
        log.warning("recording.kept_for_recovery", part=str(part), error=str(exc))
        return part
