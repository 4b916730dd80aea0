"""The emulated servo: each joint follows its reference through a critically damped
second-order low-pass, x'' = ω²·(r − x) − 2ζω·x', discretised exactly (zero-order hold).

With ω = 2π·f the steady tracking lag behind a ramp is 2ζ/ω (f = 12 Hz, ζ = 1: 26.5 ms).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class Servo:
    """Second-order tracking of joint references (rad), stepped at a fixed `dt` (s)."""

    def __init__(self, initial: FloatArray, *, bandwidth_hz: float = 12.0, damping: float = 1.0,
                 dt: float = 0.001) -> None:
        if not bandwidth_hz > 0 or not damping > 0 or not dt > 0:
            raise ValueError("bandwidth_hz, damping and dt must be > 0")
        omega = 2 * math.pi * bandwidth_hz
        system = np.array([[0.0, 1.0], [-(omega**2), -2 * damping * omega]])
        augmented = np.zeros((3, 3))
        augmented[:2, :2] = system
        augmented[1, 2] = omega**2
        # Imported here: the daemon's config imports this package, and `labd status` should not
        # pay the third of a second scipy.linalg takes to import.
        from scipy.linalg import expm

        discrete = expm(augmented * dt)
        self._a = discrete[:2, :2]
        self._b = discrete[:2, 2]
        self.dt = dt
        self.lag = 2 * damping / omega
        self.position = np.array(initial, dtype=float)
        self.velocity = np.zeros_like(self.position)

    def step(self, reference: FloatArray) -> None:
        """Advance one `dt` with the reference held constant over the step."""
        a, b = self._a, self._b
        position = a[0, 0] * self.position + a[0, 1] * self.velocity + b[0] * reference
        self.velocity = a[1, 0] * self.position + a[1, 1] * self.velocity + b[1] * reference
        self.position = position

    def stop(self) -> None:
        """Brake: hold the current position (an E-stop or hold stops the arm where it is)."""
        self.velocity[:] = 0.0

    def reset(self, position: FloatArray) -> None:
        self.position = np.array(position, dtype=float)
        self.velocity = np.zeros_like(self.position)
