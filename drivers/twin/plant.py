"""The twin's whole plant, offline: what its liquid does when the controller is sent a recipe.

In the simulated daemon the liquid follows the emulated servo's actual pose, not the setpoints
(`drivers.twin.world`). The servo (`drivers.kawasaki.emulator.servo.Servo`: critically damped,
second order, 12 Hz) lags the motion by 26.5 ms and smooths it, so the twin as a whole sloshes
less than its liquid truth fed the commanded acceleration: about 6 % less at the first mode's
3 Hz. `plant_eta` runs that chain offline with the daemon's own classes: each cycle's setpoint
through the servo's substeps, linear between setpoints as the emulator interpolates them, then
the actual position into a `TwinWorld`, η read once per cycle. The arm's joint space is left out:
the emulator filters joints and maps them to the pose, which along a straight line is the same
filter on the position to first order in the lag.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drivers.kawasaki.emulator.config import EmulatorConfig
from drivers.kawasaki.emulator.servo import Servo
from drivers.twin.liquid import LiquidTruth
from drivers.twin.world import TwinWorld

FloatArray = NDArray[np.float64]

REST_CYCLES = 16
"""Cycles at rest fed before the setpoints: the world's acceleration window starts full, as in
the daemon, whose controller ticks long before a motion."""


@dataclass(frozen=True)
class _OnAxis:
    """A pose at `s` (m) along the world's x axis (`drivers.twin.world.HasPosition`)."""

    s: float

    @property
    def position(self) -> FloatArray:
        return np.array([self.s, 0.0, 0.0])


def servo(emulator: EmulatorConfig, start_m: float = 0.0) -> Servo:
    """The emulator's servo, as `emulator` configures it, at rest at `start_m` (m)."""
    return Servo(np.array([start_m]), bandwidth_hz=emulator.servo_bandwidth_hz,
                 damping=emulator.servo_damping, dt=emulator.cycle / emulator.substeps)


def servo_positions(setpoints: ArrayLike, emulator: EmulatorConfig | None = None) -> FloatArray:
    """The servo's actual position (m) at the end of each cycle, for `setpoints` (m) one per
    `emulator.cycle`, starting at rest at the first."""
    emulator = emulator or EmulatorConfig()
    s = np.asarray(setpoints, dtype=np.float64)
    follower = servo(emulator, float(s[0]))
    n = emulator.substeps
    actual = np.empty_like(s)
    previous = s[0]
    for k, target in enumerate(s):
        for j in range(1, n + 1):
            follower.step(previous + (target - previous) * (j / n))
        actual[k] = follower.position[0]
        previous = target
    return actual


def plant_eta(truth: LiquidTruth, setpoints: ArrayLike,
              emulator: EmulatorConfig | None = None) -> FloatArray:
    """The twin's η (m) at each cycle when the controller is sent `setpoints` (m along the flask's
    axis, one per cycle, from rest): the emulated servo, then the liquid as `TwinWorld` feeds it.
    Hold the last setpoint for as long as η is wanted after the motion."""
    emulator = emulator or EmulatorConfig()
    s = np.asarray(setpoints, dtype=np.float64)
    actual = np.concatenate([np.full(REST_CYCLES, s[0]), servo_positions(s, emulator)])
    world = TwinWorld(truth, axis=(1.0, 0.0, 0.0), cycle_s=emulator.cycle)
    cycle_ns = round(emulator.cycle * 1e9)
    eta = np.empty(actual.size)
    # One cycle at a time, as the daemon's camera asks: the world keeps only the recent motion.
    for k, position in enumerate(actual):
        world.on_motion(k * cycle_ns, _OnAxis(float(position)))
        eta[k] = world.eta_at(k * cycle_ns)
    return eta[REST_CYCLES:]
