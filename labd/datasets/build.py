"""`labd dataset build`: trials recorded as MCAP files, read in parallel, into one dataset file.

Each file is read on its own (`labd.datasets.mcap_trial.read_trial`) by a worker: this process
(`workers = 1`), a local process pool (the default), or the workers of a Dask distributed
cluster (`scheduler = "tcp://HOST:8786"`), each reading its own files. Results come back in the
inputs' order, a window at a time, and only this process writes, so every way of running gives
the same file. A trial from another tank, fluid or dt than the file's stops the build; a file
that is not a readable MCAP does too, unless `skip_bad`, when it is counted as skipped.
"""

from __future__ import annotations

import multiprocessing
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

from labd.datasets.mcap_trial import (
    DEFAULT_QUALITY,
    Extracted,
    McapInputError,
    Quality,
    Skipped,
    read_trial,
)
from labd.datasets.writer import DatasetWriter
from labd.vision.config import VisionConfig

WINDOW = 64
"""Files in flight at once: bounds memory, while keeping every worker busy."""

BAD_FILE = "unreadable file"


@dataclass
class BuildReport:
    """What a build did: trials written, skipped by reason, and notes on recovered files."""

    written: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    skipped_files: list[Skipped] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    bytes_read: int = 0
    seconds: float = 0.0


def find_inputs(paths: Iterable[str | Path]) -> list[Path]:
    """The MCAP files named, and those under the folders named (any depth), sorted, once each.
    Unfinished `.mcap.part` files are not trials yet and are left out."""
    found: set[Path] = set()
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            found.update(p for p in path.rglob("*.mcap") if p.is_file())
        elif path.is_file():
            found.add(path)
        else:
            raise FileNotFoundError(f"{path}: no such file or folder")
    return sorted(found)


def read_one(path: Path, quality: Quality, reextract: bool,
             vision: VisionConfig | None) -> Extracted | Skipped:
    """`read_trial`, with an unreadable file reported as `Skipped(reason=BAD_FILE)` so that a
    worker never dies on one; the caller decides whether that stops the build."""
    try:
        return read_trial(path, quality=quality, reextract=reextract, vision=vision)
    except (McapInputError, OSError) as exc:
        return Skipped(str(path), BAD_FILE, str(exc))


Reader = Callable[[Sequence[Path]], list[Extracted | Skipped]]


def build(files: Sequence[Path], writer: DatasetWriter, *, quality: Quality = DEFAULT_QUALITY,
          reextract: bool = False, vision: VisionConfig | None = None, workers: int = 2,
          scheduler: str | None = None, skip_bad: bool = False,
          progress: Callable[[int, int], None] | None = None) -> BuildReport:
    """Read `files` (in that order) into `writer`; see the module docstring."""
    read = partial(read_one, quality=quality, reextract=reextract, vision=vision)
    report = BuildReport()
    started = time.perf_counter()
    with _Readers(read, workers, scheduler) as read_window:
        for start in range(0, len(files), WINDOW):
            batch = []
            for outcome in read_window(files[start:start + WINDOW]):
                report.bytes_read += outcome.bytes_read
                report.notes.extend(f"{_source(outcome)}: {note}" for note in outcome.notes)
                if isinstance(outcome, Skipped):
                    if outcome.reason == BAD_FILE and not skip_bad:
                        raise McapInputError(outcome.detail)
                    report.skipped[outcome.reason] += 1
                    report.skipped_files.append(outcome)
                    continue
                writer.require_same_setup(outcome.tank, outcome.fluid, outcome.dt,
                                          outcome.trial.info.source)
                batch.append(outcome.trial)
            writer.add(batch)
            report.written += len(batch)
            if progress is not None:
                progress(min(start + WINDOW, len(files)), len(files))
    report.seconds = time.perf_counter() - started
    return report


def _source(outcome: Extracted | Skipped) -> str:
    return outcome.source if isinstance(outcome, Skipped) else outcome.trial.info.source


class _Readers:
    """A context giving `read_window(paths) -> outcomes in order` on the chosen workers."""

    def __init__(self, read: Callable[[Path], Extracted | Skipped], workers: int,
                 scheduler: str | None) -> None:
        self._read = read
        self._workers = workers
        self._scheduler = scheduler
        self._close: Callable[[], None] = lambda: None

    def __enter__(self) -> Reader:
        read = self._read
        if self._scheduler is not None:
            from distributed import Client  # only a cluster build needs dask

            client = Client(self._scheduler, set_as_default=False)
            self._close = client.close
            return lambda paths: client.gather(client.map(read, list(paths), pure=False))
        if self._workers <= 1:
            return lambda paths: [read(p) for p in paths]
        # spawn, not fork: the workers start clean, whatever threads this process holds.
        pool = ProcessPoolExecutor(self._workers, mp_context=multiprocessing.get_context("spawn"))
        self._close = pool.shutdown
        return lambda paths: list(pool.map(read, paths))

    def __exit__(self, *exc_info: object) -> None:
        self._close()


def iter_skipped(report: BuildReport) -> Iterator[str]:
    """One line per skipped file, for the command's output."""
    for skipped in report.skipped_files:
        yield f"{skipped.source}: skipped ({skipped.reason}): {skipped.detail}"
