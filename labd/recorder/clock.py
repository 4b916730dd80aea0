"""The trial's one time base: a (wall, monotonic) pair taken when the trial opens.

Producers stamp everything with `time.monotonic_ns()`; the file's `log_time` is wall-clock ns
since the Unix epoch, `log_time = wall0_ns + (t_monotonic_ns − mono0_ns)`. Taking the pair once
keeps the whole trial on one clock that cannot jump (NTP steps the wall clock, never the
monotonic one) while still putting real dates on the messages.
"""

from __future__ import annotations

import operator
import time
from dataclasses import dataclass

_UINT64_MAX = 2**64 - 1


@dataclass(frozen=True)
class TrialClock:
    """Maps monotonic ns to the file's wall-clock log_time ns."""

    wall0_ns: int
    mono0_ns: int

    @classmethod
    def now(cls) -> TrialClock:
        """Sample the pair, the monotonic reading taken as the midpoint around the wall one so
        the pairing error is at most half the sampling gap (tens of ns)."""
        before = time.monotonic_ns()
        wall = time.time_ns()
        after = time.monotonic_ns()
        return cls(wall0_ns=wall, mono0_ns=(before + after) // 2)

    def log_time(self, t_monotonic_ns: int) -> int:
        """The log_time (wall ns) of a monotonic instant; raises if it is not an integer or
        falls outside MCAP's unsigned 64-bit time."""
        if isinstance(t_monotonic_ns, bool):
            raise TypeError("t_ns must be an integer of monotonic ns, got a bool")
        try:
            t = operator.index(t_monotonic_ns)
        except TypeError:
            raise TypeError(f"t_ns must be an integer of monotonic ns, got "
                            f"{type(t_monotonic_ns).__name__}") from None
        log_time = self.wall0_ns + (t - self.mono0_ns)
        if not 0 <= log_time <= _UINT64_MAX:
            raise ValueError(f"t_ns = {t} maps to log_time {log_time}, outside 0…2⁶⁴−1 ns")
        return log_time
