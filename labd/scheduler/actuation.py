"""A trial's actuation delay: when, after its setpoints went out, the arm moved.

The trial's prediction is stamped with it (`labd.scheduler.trial`), so that the model's η and the
camera's are compared on the same motion. It is measured from the trial's own cycles
(`plans.delay`); a motion that says too little falls back to the configured
`robot.actuation_delay_s`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plans.delay import trial_delay


@dataclass(frozen=True)
class Actuation:
    """The delay (s) a trial's prediction is stamped with; `measured` False: the configured
    fallback; `fit_error_m`: the measurement's median absolute residual (m)."""

    delay_s: float
    measured: bool
    fit_error_m: float | None = None

    def detail(self) -> dict[str, Any]:
        """As the trial's result `details["actuation"]`."""
        return {"delay_s": self.delay_s, "measured": self.measured, "fit_error_m": self.fit_error_m}


@dataclass
class MotionTrace:
    """What a trial streamed and where the arm was: the commanded axis position of each sample
    in order, the time of the cycle that sent the first, and each cycle's fed-back position
    (m from the trial's start pose, which is `start_m` along the axis) at its time (ns)."""

    start_m: float = 0.0
    cycle_s: float = 0.004
    first_command_ns: int | None = None
    command_m: list[float] = field(default_factory=list)
    feedback_times_ns: list[int] = field(default_factory=list)
    feedback_m: list[float] = field(default_factory=list)

    def command(self, t_ns: int, s_m: float) -> None:
        """The next sample, sent in the cycle at `t_ns`."""
        if self.first_command_ns is None:
            self.first_command_ns = t_ns
        self.command_m.append(s_m)

    def feedback(self, t_ns: int, along_m: float) -> None:
        """The arm's position `along_m` (m along the axis, as `StationGeometry.along` gives)."""
        self.feedback_times_ns.append(t_ns)
        self.feedback_m.append(along_m - self.start_m)

    def actuation(self, fallback_s: float) -> Actuation:
        """The measured delay, or `fallback_s` when the motion cannot give one."""
        fit = None
        if self.first_command_ns is not None:
            fit = trial_delay(self.first_command_ns, np.array(self.command_m), self.cycle_s,
                              np.array(self.feedback_times_ns, dtype=np.int64),
                              np.array(self.feedback_m))
        if fit is None:
            return Actuation(fallback_s, measured=False)
        return Actuation(fit.delay_s, measured=True, fit_error_m=fit.residual_m)
