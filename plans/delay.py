"""The actuation delay of one trial: how long after a setpoint is sent the arm is where it says.

The arm follows its commands late: the controller's RTC FIFO holds `depth` samples before it
applies the first, and the servo tracks its reference through a low-pass. Both are measured here
as one pure delay d (s), fitted to what a trial recorded: the fed-back axis position against the
commanded one shifted by d, s_fb(t) ≈ s_cmd(t − d) + c (c absorbs a small offset between the two
position readings). For a servo that tracks a smooth motion through a low-pass, the best pure
delay is the servo's group delay (2ζ/ω for a second-order one).

The fit minimises the mean absolute residual, not the squared one: a reading the controller
published late (a stalled host, a busy link) is off by centimetres during a fast move, and a
few of them would pull a least-squares delay by several milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

MAX_DELAY_S = 0.25
"""The longest delay searched (s): eight times the simulation's, far beyond any sane servo."""
MIN_STROKE_M = 1e-3
"""A motion whose commanded position never leaves ±1 mm of its start says too little."""
MIN_DURATION_S = 0.1
"""A motion shorter than 0.1 s (25 samples at 4 ms) says too little."""
MAX_RELATIVE_RESIDUAL = 0.02
"""The fit's median absolute residual, as a fraction of the commanded stroke, beyond which the
fit is poor (the median, so that late readings do not fail it)."""
FEEDBACK_AGE_CYCLES = 0.5
"""How old a fed-back position is, on average, when it is stamped (controller cycles): the
controller publishes its cyclic data once a cycle and the streamer reads it once a cycle at an
unrelated phase. Feedback times are taken this much earlier before the fit (measured on the
emulator: 2.5 to 3.7 ms of a 4 ms cycle, the rest being the loopback's transport)."""
_COARSE_STEP_S = 0.0005


@dataclass(frozen=True)
class DelayFit:
    """The fitted delay (s), the fit's median absolute residual (m), and the commanded stroke
    (m)."""

    delay_s: float
    residual_m: float
    stroke_m: float


def estimate_delay(cmd_times_ns: NDArray[np.int64], s_cmd: FloatArray,
                   fb_times_ns: NDArray[np.int64], s_fb: FloatArray, *,
                   max_delay_s: float = MAX_DELAY_S) -> DelayFit | None:
    """The pure delay d in (0, `max_delay_s`) (s) that best maps the commanded positions `s_cmd`
    (m, at `cmd_times_ns`) onto the fed-back ones `s_fb` (m, at `fb_times_ns`, the same clock),
    resolved well below a sample; None when the motion is too small or too short, or the fit is
    poor or lands on the edge of the range searched."""
    if len(cmd_times_ns) < 2:
        return None
    origin = int(cmd_times_ns[0])
    t_cmd = (np.asarray(cmd_times_ns, dtype=np.int64) - origin) / 1e9
    s_cmd = np.asarray(s_cmd, dtype=np.float64)
    if t_cmd[-1] < MIN_DURATION_S:
        return None
    stroke = float(np.max(np.abs(s_cmd - s_cmd[0])))
    if stroke < MIN_STROKE_M:
        return None
    t_fb = (np.asarray(fb_times_ns, dtype=np.int64) - origin) / 1e9
    s_fb = np.asarray(s_fb, dtype=np.float64)
    inside = (t_fb >= 0.0) & np.isfinite(s_fb)
    t_fb, s_fb = t_fb[inside], s_fb[inside]
    if t_fb.size < 2 or t_fb[-1] < MIN_DURATION_S:
        return None

    def cost(delay: float) -> float:
        error = s_fb - np.interp(t_fb - delay, t_cmd, s_cmd)  # held at both ends: at rest
        return float(np.mean(np.abs(error - np.median(error))))

    grid = np.arange(0.0, max_delay_s + _COARSE_STEP_S / 2, _COARSE_STEP_S)
    best = int(np.argmin([cost(d) for d in grid]))
    if best in (0, grid.size - 1):
        # On an edge: the arm lags more than the range searched, or never followed, or seems to
        # follow at once, which no FIFO and servo do (the feedback then says nothing useful).
        return None
    # scipy here, not at import: `labd status` imports this module and must start fast
    from scipy.optimize import minimize_scalar

    low, high = grid[best - 1], grid[best + 1]
    refined = minimize_scalar(cost, bounds=(low, high), method="bounded",
                              options={"xatol": 1e-6})
    delay = float(refined.x)
    error = s_fb - np.interp(t_fb - delay, t_cmd, s_cmd)
    residual = float(np.median(np.abs(error - np.median(error))))
    if residual > MAX_RELATIVE_RESIDUAL * stroke:
        return None
    return DelayFit(delay_s=delay, residual_m=residual, stroke_m=stroke)


def trial_delay(first_command_ns: int, s_cmd: FloatArray, dt: float,
                fb_times_ns: NDArray[np.int64], s_fb: FloatArray) -> DelayFit | None:
    """A trial's actuation delay (`estimate_delay`) from the controller's point of view: its
    setpoints `s_cmd` (m) play one per `dt` (s) from the cycle that sent the first, at
    `first_command_ns`, whenever the streamer sent them (it sends faster while the FIFO fills),
    and each feedback reading at `fb_times_ns` was published `FEEDBACK_AGE_CYCLES` earlier.

    A prediction stamped at `first_command_ns` + d, one sample per `dt`, then lies on the arm's
    motion."""
    s_cmd = np.asarray(s_cmd, dtype=np.float64)
    command_times = first_command_ns + np.round(np.arange(s_cmd.size) * dt * 1e9).astype(np.int64)
    age_ns = round(FEEDBACK_AGE_CYCLES * dt * 1e9)
    return estimate_delay(command_times, s_cmd, np.asarray(fb_times_ns, dtype=np.int64) - age_ns,
                          s_fb)
