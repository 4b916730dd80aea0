"""The simulated world: the flask's actual motion drives the liquid truth, which the camera sees.

    world = TwinWorld(LiquidTruth(model), axis=(1.0, 0.0, 0.0))
    emulator.add_motion_listener(world.on_motion)     # the servo's actual pose, every 4 ms tick
    camera = SyntheticCamera(config, world.eta_at, tank_length_m=model.tank.length)

The pose is projected on the flask axis to s(t) = (p(t) − p₀)·u, p₀ being the first pose seen
(the liquid only feels accelerations, so the origin does not matter). The actual pose, not the
setpoint, is what moves the liquid, so the servo's tracking lag reaches the truth too.

The emulator's servo advances one fixed cycle per tick, but a tick's timestamp is when its thread
woke up, late by anything from microseconds to tens of milliseconds on a loaded machine, and late
ticks then come in a burst. Differentiating positions on those stamps twice would invent huge
accelerations, so `TickClock` puts each tick back on its schedule: tick k at t₀ + k·cycle, with
t₀ the lower envelope of the recent stamps (a tick is never early).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from drivers.twin.liquid import LiquidTruth, LiquidTwin


class HasPosition(Protocol):
    """A pose with a base-frame position (m), like `drivers.kawasaki.pose.Pose`."""

    @property
    def position(self) -> NDArray[np.float64]: ...


class TickClock:
    """The scheduled time (ns) of each tick of a clock with period `cycle_s` (s), from wake-up
    stamps that are late by a varying amount.

    The schedule's origin is the lowest stamp − k·cycle over the last `window` ticks, which
    follows a slow drift of the ticking clock. A stamp more than `restart_s` behind its schedule
    means the ticking restarted (the emulator stalled and reset its schedule): the clock starts
    over from it.
    """

    def __init__(self, cycle_s: float, *, window: int = 250, restart_s: float = 0.25) -> None:
        if not cycle_s > 0:
            raise ValueError(f"cycle_s must be a positive period in s, got {cycle_s}")
        self.cycle_ns = cycle_s * 1e9
        self.restart_ns = restart_s * 1e9
        self._offsets: deque[float] = deque(maxlen=window)
        self._count = 0

    def scheduled(self, stamp_ns: int) -> int:
        """The scheduled time (ns) of the tick stamped `stamp_ns`, the next in sequence."""
        offset = stamp_ns - self._count * self.cycle_ns
        if self._offsets and offset - min(self._offsets) > self.restart_ns:
            self._offsets.clear()
            self._count = 0
            offset = float(stamp_ns)
        self._offsets.append(offset)
        scheduled = min(self._offsets) + self._count * self.cycle_ns
        self._count += 1
        return round(scheduled)


class TwinWorld:
    """Liquid truth following a moving flask whose axis is the unit vector `axis` (base frame),
    sampled by a controller ticking every `cycle_s` (s); `wait_for_motion_s` is the liquid's
    (`LiquidTwin`), for a live controller whose ticks a host stall can hold back."""

    def __init__(self, truth: LiquidTruth, axis: Sequence[float], *, cycle_s: float = 0.004,
                 window: int = 7, wait_for_motion_s: float = 0.0) -> None:
        direction = np.asarray(axis, dtype=np.float64).reshape(-1)
        norm = float(np.linalg.norm(direction))
        if direction.shape != (3,) or not np.isfinite(norm) or norm == 0.0:
            raise ValueError(f"axis must be a non-zero 3-vector, got {tuple(axis)!r}")
        self.axis = direction / norm
        self.liquid = LiquidTwin(truth, window=window, wait_for_motion_s=wait_for_motion_s)
        self.ticks = TickClock(cycle_s)
        self._origin: NDArray[np.float64] | None = None
        self.last_s_m = 0.0
        self.last_t_ns: int | None = None

    def on_motion(self, t_ns: int, pose: HasPosition) -> None:
        """The emulator's motion listener: the flask's actual pose at one tick, stamped with host
        monotonic `t_ns` when the tick ran."""
        position = np.asarray(pose.position, dtype=np.float64)
        if self._origin is None:
            self._origin = position
        self.last_s_m = float((position - self._origin) @ self.axis)
        self.last_t_ns = self.ticks.scheduled(t_ns)
        self.liquid.add_motion(self.last_t_ns, self.last_s_m)

    def eta_at(self, t_ns: int) -> float:
        """The true wall height η (m) at host monotonic `t_ns` (for the synthetic camera)."""
        return self.liquid.eta_at(t_ns)
