"""Timing statistics of an RT stream: period error, lateness against deadlines, missed cycles."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class TimingStats:
    """All times in s. Period error is (interval between two cycle starts) − (interval scheduled
    between their deadlines). The schedule is the period, plus a FIFO nudge or skipped slots when
    the streamer moved a deadline on purpose, so only the loop's own timing error counts as jitter
    (a nudge of period/8 otherwise reads as 0.5 ms of jitter)."""

    cycles: int
    period_error_p50: float  # of |error|
    period_error_p99: float
    period_error_max: float
    lateness_p50: float  # cycle start − its absolute deadline
    lateness_p99: float
    lateness_max: float
    missed_cycles: int  # deadlines whose whole slot passed before the cycle ran

    @classmethod
    def from_cycles(cls, starts_ns: NDArray[np.int64], deadlines_ns: NDArray[np.int64],
                    missed_cycles: int) -> TimingStats:
        starts = np.asarray(starts_ns, dtype=np.int64)
        deadlines = np.asarray(deadlines_ns, dtype=np.int64)
        if starts.size < 2:
            return cls(int(starts.size), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, missed_cycles)
        error = np.abs(np.diff(starts) - np.diff(deadlines)) / 1e9
        late = (starts - deadlines) / 1e9
        return cls(cycles=int(starts.size),
                   period_error_p50=float(np.percentile(error, 50)),
                   period_error_p99=float(np.percentile(error, 99)),
                   period_error_max=float(error.max()),
                   lateness_p50=float(np.percentile(late, 50)),
                   lateness_p99=float(np.percentile(late, 99)),
                   lateness_max=float(late.max()),
                   missed_cycles=missed_cycles)

    def summary(self) -> str:
        ms = 1e3
        return (f"{self.cycles} cycles, |period error| p50 {self.period_error_p50 * ms:.3f} ms,"
                f" p99 {self.period_error_p99 * ms:.3f} ms, max {self.period_error_max * ms:.3f}"
                f" ms, lateness p99 {self.lateness_p99 * ms:.3f} ms, missed {self.missed_cycles}")
