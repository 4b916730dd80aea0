"""The simulated world: the flask's actual motion drives the liquid truth, which the camera sees.

    world = TwinWorld(LiquidTruth(model), axis=(1.0, 0.0, 0.0))
    emulator.add_motion_listener(world.on_motion)     # the servo's actual pose, every 4 ms tick
    camera = SyntheticCamera(config, world.eta_at, tank_length_m=model.tank.length)

The pose is projected on the flask axis to s(t) = (p(t) − p₀)·u, p₀ being the first pose seen
(the liquid only feels accelerations, so the origin does not matter). The actual pose, not the
setpoint, is what moves the liquid, so the servo's tracking lag reaches the truth too.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from drivers.twin.liquid import LiquidTruth, LiquidTwin


class HasPosition(Protocol):
    """A pose with a base-frame position (m), like `drivers.kawasaki.pose.Pose`."""

    @property
    def position(self) -> NDArray[np.float64]: ...


class TwinWorld:
    """Liquid truth following a moving flask whose axis is the unit vector `axis` (base frame)."""

    def __init__(self, truth: LiquidTruth, axis: Sequence[float], *, window: int = 7) -> None:
        direction = np.asarray(axis, dtype=np.float64).reshape(-1)
        norm = float(np.linalg.norm(direction))
        if direction.shape != (3,) or not np.isfinite(norm) or norm == 0.0:
            raise ValueError(f"axis must be a non-zero 3-vector, got {tuple(axis)!r}")
        self.axis = direction / norm
        self.liquid = LiquidTwin(truth, window=window)
        self._origin: NDArray[np.float64] | None = None
        self.last_s_m = 0.0

    def on_motion(self, t_ns: int, pose: HasPosition) -> None:
        """The emulator's motion listener: the flask's actual pose at host monotonic `t_ns`."""
        position = np.asarray(pose.position, dtype=np.float64)
        if self._origin is None:
            self._origin = position
        self.last_s_m = float((position - self._origin) @ self.axis)
        self.liquid.add_motion(t_ns, self.last_s_m)

    def eta_at(self, t_ns: int) -> float:
        """The true wall height η (m) at host monotonic `t_ns` (for the synthetic camera)."""
        return self.liquid.eta_at(t_ns)
