"""Waiting for the liquid to come to rest before a trial.

With a camera the measured η decides: |η| below the threshold for `hold_s`. Without one, the
model decides: the first mode's envelope decays as e^{−ζω₁t}, so `model_cycles`/(ζω₁) seconds
after the last motion the liquid is taken as settled.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from dataclasses import dataclass

from drivers.ids.source import Frame
from labd.vision.fit import SurfaceFit
from plans.campaign import SettleRule
from plans.models import MSDModel

POLL_S = 0.05


@dataclass(frozen=True)
class SettleOutcome:
    """How the wait ended: by `mode` (camera or model), after `waited_s`, or on timeout."""

    mode: str
    waited_s: float
    timed_out: bool
    last_abs_eta_m: float | None


class SettleMonitor:
    """A frame listener keeping the last few seconds of trusted η (m) on the host clock."""

    def __init__(self, horizon_s: float = 120.0) -> None:
        self._horizon_ns = int(horizon_s * 1e9)
        self._samples: deque[tuple[int, float]] = deque()

    def __call__(self, frame: Frame, fit: SurfaceFit) -> None:
        if fit.ok:
            self.add(frame.host_time_ns, fit.eta_m)

    def add(self, t_ns: int, eta_m: float) -> None:
        """One trusted η (m, signed) at host monotonic time `t_ns`."""
        self._samples.append((t_ns, eta_m))
        while self._samples and self._samples[0][0] < t_ns - self._horizon_ns:
            self._samples.popleft()

    def since(self, t_ns: int) -> tuple[list[int], list[float]]:
        """The trusted frames' times (ns) and η (m) from `t_ns` on (active settling's data)."""
        recent = [(t, eta) for t, eta in self._samples if t >= t_ns]
        return [t for t, _ in recent], [eta for _, eta in recent]

    def settled_for(self, threshold_m: float, now_ns: int) -> tuple[float, float | None]:
        """How long (s) |η| has stayed below `threshold_m` up to `now_ns`, and the last |η|."""
        if not self._samples:
            return 0.0, None
        last_t, last_signed = self._samples[-1]
        last_eta = abs(last_signed)
        if now_ns - last_t > 0.5e9:  # no trusted frame lately: nothing is known
            return 0.0, last_eta
        for t, eta in reversed(self._samples):
            if abs(eta) > threshold_m:
                return (now_ns - t) / 1e9, last_eta
        return (now_ns - self._samples[0][0]) / 1e9, last_eta


async def wait_until_settled(rule: SettleRule, *, monitor: SettleMonitor | None, model: MSDModel,
                             last_motion_end_ns: int | None) -> SettleOutcome:
    """Wait per `rule`; with mode "auto" the camera decides when there is one."""
    started = time.monotonic_ns()
    use_camera = rule.mode == "camera" or (rule.mode == "auto" and monitor is not None)
    if use_camera and monitor is None:
        raise ValueError("settle mode 'camera' needs a camera")
    if not use_camera:
        wait_s = 0.0
        if last_motion_end_ns is not None:
            target = last_motion_end_ns + int(model.settle_time(rule.model_cycles) * 1e9)
            wait_s = max(0.0, (target - started) / 1e9)
        await asyncio.sleep(wait_s)
        return SettleOutcome("model", wait_s, False, None)
    assert monitor is not None
    deadline = started + int(rule.timeout_s * 1e9)
    while True:
        now = time.monotonic_ns()
        quiet_s, last = monitor.settled_for(rule.threshold_m, now)
        if quiet_s >= rule.hold_s:
            return SettleOutcome("camera", (now - started) / 1e9, False, last)
        if now >= deadline:
            return SettleOutcome("camera", (now - started) / 1e9, True, last)
        await asyncio.sleep(POLL_S)
