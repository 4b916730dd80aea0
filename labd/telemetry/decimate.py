"""Thin a sample stream to at most a given rate, by the samples' own timestamps."""

from __future__ import annotations


class Decimator:
    """Accepts a sample when its time reaches the next due time. Due times advance by exactly
    one period, so a 20 Hz stream thinned to 10 Hz keeps every other sample even with jitter,
    and over any long run the accepted rate never exceeds `rate_hz`. After a gap longer than a
    period the schedule restarts from the first sample past it (no burst to catch up)."""

    def __init__(self, rate_hz: float) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, not {rate_hz}")
        self.period_ns = round(1e9 / rate_hz)
        self._due_ns: int | None = None

    def accept(self, t_ns: int) -> bool:
        """True if the sample taken at `t_ns` (monotonic ns) is to be kept."""
        if self._due_ns is not None and t_ns < self._due_ns:
            return False
        late = self._due_ns is None or t_ns - self._due_ns >= self.period_ns
        self._due_ns = (t_ns if late else self._due_ns) + self.period_ns
        return True
