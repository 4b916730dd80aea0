"""Device clock → host clock: a straight-line fit over recent timestamp latches.

A latch reads the camera's clock (ns) between two host `time.monotonic_ns()` readings. The
midpoint of that pair is the host time of the reading, and half its width bounds the error. The
device oscillator runs at a slightly different rate from the host's, tens of ppm, which over a
one-minute trial is milliseconds, so the fit estimates an offset and a rate, not an offset alone.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Latch:
    """One reading of the device clock `device_ns`, taken between `host_before_ns` and
    `host_after_ns` on the host's monotonic clock."""

    device_ns: int
    host_before_ns: int
    host_after_ns: int

    @property
    def host_ns(self) -> float:
        return 0.5 * (self.host_before_ns + self.host_after_ns)

    @property
    def uncertainty_ns(self) -> float:
        return 0.5 * (self.host_after_ns - self.host_before_ns)


class ClockMap:
    """Maps device timestamps (ns) to the host monotonic clock (ns) from the last `window` latches.

    With one latch the map is a pure offset; from two on, offset and rate are fitted by least
    squares, each latch weighted by the inverse square of its uncertainty (a latch that was slow to
    read says less about when it happened).
    """

    def __init__(self, window: int = 32) -> None:
        if window < 2:
            raise ValueError(f"window must be at least 2 latches, got {window}")
        self._latches: deque[Latch] = deque(maxlen=window)
        self._device_ref = 0
        self._host_ref = 0.0
        self._rate = 1.0

    @property
    def ready(self) -> bool:
        """True once at least one latch has been added."""
        return bool(self._latches)

    @property
    def latches(self) -> int:
        return len(self._latches)

    @property
    def drift_ppm(self) -> float:
        """How much faster the host clock runs than the device clock, in parts per million."""
        return (self._rate - 1.0) * 1e6

    def add(self, latch: Latch) -> None:
        """Add one latch and refit."""
        if latch.host_after_ns < latch.host_before_ns:
            raise ValueError("a latch's host_after_ns must not precede host_before_ns")
        self._latches.append(latch)
        self._refit()

    def to_host(self, device_ns: int) -> int:
        """The host monotonic time (ns) at which the device clock read `device_ns`."""
        if not self._latches:
            raise RuntimeError("the clock map has no latch yet; add one before mapping")
        return round(self._host_ref + self._rate * (device_ns - self._device_ref))

    def _refit(self) -> None:
        latches = self._latches
        self._device_ref = latches[-1].device_ns
        if len(latches) == 1:
            self._host_ref, self._rate = latches[-1].host_ns, 1.0
            return
        d = np.array([x.device_ns - self._device_ref for x in latches], dtype=np.float64)
        h = np.array([x.host_ns for x in latches], dtype=np.float64)
        w = 1.0 / np.array([max(x.uncertainty_ns, 1.0) for x in latches]) ** 2
        h_ref = float(np.average(h, weights=w))
        d_mean = float(np.average(d, weights=w))
        spread = float(np.sum(w * (d - d_mean) ** 2))
        if spread <= 0.0:  # all latches at one device time: nothing to say about the rate
            self._host_ref, self._rate = h_ref, 1.0
            return
        self._rate = float(np.sum(w * (d - d_mean) * (h - h_ref)) / spread)
        self._host_ref = h_ref - self._rate * d_mean
