"""Reading the trial files and drawing their figures in worker processes.

Both are CPU-bound Python (decompressing and parsing every message; laying out and rasterising
text), so threads would not help, and a 50-trial night is a minute of it on one core. The pool
uses spawn, not fork: the daemon, which may start a report, has threads, and a forked child can
inherit a lock that one of them held. `workers = 1` does everything in this process.
"""

from __future__ import annotations

import functools
import multiprocessing
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from types import TracebackType

from labd.report.campaign import Trial
from labd.report.figures import TrialPlotter
from labd.report.page import trial_figures
from labd.report.trial_file import TrialFile, read_trial_file


@functools.cache
def _plotter() -> TrialPlotter:
    """One plotter per process: its figures are reused from trial to trial."""
    return TrialPlotter()


def _draw(trial: Trial) -> dict[str, bytes]:
    return trial_figures(trial, _plotter())


class ReportWorkers:
    """`read_files` and `draw` over `workers` processes; use as a context manager."""

    def __init__(self, workers: int = 1) -> None:
        if workers < 1:
            raise ValueError(f"workers must be ≥ 1, got {workers}")
        self.workers = workers
        self._pool: ProcessPoolExecutor | None = None

    def __enter__(self) -> ReportWorkers:
        if self.workers > 1:
            self._pool = ProcessPoolExecutor(self.workers,
                                             mp_context=multiprocessing.get_context("spawn"))
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 trace: TracebackType | None) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=error is not None)
            self._pool = None

    def read_files(self, paths: Sequence[str | None]) -> list[TrialFile]:
        """Every trial's file, in order (see `read_trial_file`)."""
        if self._pool is None or len(paths) < 2:
            return [read_trial_file(path) for path in paths]
        return list(self._pool.map(read_trial_file, paths, chunksize=self._chunk(len(paths))))

    def draw(self, trials: Sequence[Trial]) -> dict[int, dict[str, bytes]]:
        """The figures of every readable trial, keyed by `id(trial)`."""
        readable = [trial for trial in trials if trial.file.readable]
        if self._pool is None or len(readable) < 2:
            drawn = [_draw(trial) for trial in readable]
        else:
            drawn = list(self._pool.map(_draw, readable, chunksize=self._chunk(len(readable))))
        return {id(trial): figures for trial, figures in zip(readable, drawn, strict=True)}

    def _chunk(self, count: int) -> int:
        return max(1, count // (4 * self.workers))
