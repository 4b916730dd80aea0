"""Active settling between trials: damp the liquid with a short move instead of waiting.

After a trial the camera keeps measuring η. A moment after the motion ended (`OBSERVE_S`), the
frames since then go to `plans.settling.decide`: a Kalman filter estimates the modal state, and
if the estimate is trusted and a damping move that returns to the same pose beats the free decay,
the move is streamed at the instant it was planned for. The camera wait that follows
(`wait_until_settled`) confirms the settle; whenever anything is doubtful (too few frames, the
camera silent, a poor estimate, planning that overran the lead) nothing moves and the wait alone
does the job, as before.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import structlog

from drivers.kawasaki.faults import KawasakiError
from drivers.kawasaki.pose import Pose
from labd.scheduler.robot import StationRobot
from labd.scheduler.settle import SettleMonitor
from plans.campaign import SettleRule
from plans.models import MSDModel
from plans.recipe import Limits
from plans.settling.decide import decide

log = structlog.get_logger("labd.settle")

OBSERVE_S = 0.3
"""s of frames after the motion's end that the observer reads (about one sloshing period)."""

LEAD_S = 0.6
"""s from the last frame read to the damping move's start: the planning budget before any
planning time has been seen, and its ceiling. The move is planned for the state at that instant,
and is not run if the planning took longer."""

FRESH_NS = 100_000_000
"""A camera whose last trusted frame is older than this (ns) is not trusted to say "settled"."""

MIN_LEAD_S = 0.15
"""The shortest lead (s), whatever the planning times seen."""

LEAD_MARGIN = 2.0
"""The lead is this many times the slowest recent planning time."""


@dataclass
class LeadBudget:
    """The lead (s) the next damping move is planned with, from the planning times seen: twice
    the slowest of the last few, within [MIN_LEAD_S, LEAD_S]. A fixed, generous lead is idle
    time on every damped trial (the observer and planner take 0.03–0.2 s in the daemon); a
    planning run that overruns a tighter one only makes that trial wait, as before. `ceiling_s`
    is the lead with no planning time seen yet, and the longest."""

    ceiling_s: float = LEAD_S
    recent: deque[float] = field(default_factory=lambda: deque(maxlen=5))

    @property
    def lead_s(self) -> float:
        if not self.recent:
            return self.ceiling_s
        return min(self.ceiling_s, max(MIN_LEAD_S, LEAD_MARGIN * max(self.recent)))

    def add(self, planning_s: float) -> None:
        self.recent.append(planning_s)


@dataclass(frozen=True)
class ActiveSettleOutcome:
    """Whether a damping move ran, why (not), and its duration (s)."""

    damped: bool
    reason: str
    move_s: float = 0.0
    planning_s: float = 0.0

    def detail(self) -> dict[str, Any]:
        return {"damped": self.damped, "reason": self.reason, "move_s": self.move_s,
                "planning_s": self.planning_s}


def enabled(rule: SettleRule, *, simulated: bool, has_camera: bool) -> bool:
    """Active settling is on when asked for, or by default in simulation; it needs the camera."""
    wanted = rule.active if rule.active is not None else simulated
    return wanted and has_camera and rule.mode != "model"


def frames_on_grid(times_ns: list[int], eta_m: list[float], start_ns: int,
                   dt: float) -> np.ndarray:
    """The frames as a series every `dt` s from `start_ns`, NaN where no frame is near (a gap of
    more than 1.5 periods: dropped or refused frames)."""
    if not times_ns:
        return np.zeros(0)
    t = (np.asarray(times_ns, dtype=np.float64) - start_ns) / 1e9
    grid = np.arange(0.0, t[-1] + dt / 2, dt)
    values = np.interp(grid, t, np.asarray(eta_m))
    nearest = np.abs(t[np.clip(np.searchsorted(t, grid), 0, len(t) - 1)] - grid)
    previous = np.abs(t[np.clip(np.searchsorted(t, grid) - 1, 0, len(t) - 1)] - grid)
    values[np.minimum(nearest, previous) > 1.5 * dt] = np.nan
    return values


async def settle_actively(rule: SettleRule, *, monitor: SettleMonitor, model: MSDModel,
                          limits: Limits, robot: StationRobot, pose: Pose,
                          last_motion_end_ns: int, camera_dt: float = 1 / 180,
                          lead: LeadBudget | None = None,
                          actuation_delay_s: float = 0.0) -> ActiveSettleOutcome:
    """Observe, decide, and run a damping move back to `pose` if it is worth it; `lead` keeps
    the planning times across trials (a fresh one budgets `LEAD_S`). The arm follows its
    setpoints `actuation_delay_s` (s) late (`labd.scheduler.actuation`): the move is planned
    for the state that much after the planning budget, and sent when the budget ends."""
    lead = lead if lead is not None else LeadBudget()
    arm_starts_s = lead.lead_s + actuation_delay_s  # after the last frame
    observe_end = last_motion_end_ns + int(OBSERVE_S * 1e9)
    await asyncio.sleep(max(0.0, (observe_end - time.monotonic_ns()) / 1e9))
    times, eta = monitor.since(last_motion_end_ns)
    now = time.monotonic_ns()
    if times and now - times[-1] < FRESH_NS and \
            monitor.settled_for(rule.threshold_m, now)[0] >= rule.hold_s:
        # Still by the camera's own rule, and the camera is live (a trial's recording tail often
        # sees to that): the wait that follows returns at once, and observing and planning
        # would only cost time.
        return ActiveSettleOutcome(False, "wait: already settled")
    frames = frames_on_grid(times, eta, last_motion_end_ns, camera_dt)
    last_frame_ns = times[-1] if times else time.monotonic_ns()
    # The estimate is for the last frame; the model propagates it to where the arm will start.
    send_at = last_frame_ns + int(lead.lead_s * 1e9)
    started = time.perf_counter()
    decision = await asyncio.to_thread(decide, model, frames, camera_dt,
                                       threshold_m=rule.threshold_m, lead_s=arm_starts_s,
                                       limits=limits)
    planning = time.perf_counter() - started
    lead.add(planning)
    if decision.move is None:
        return ActiveSettleOutcome(False, decision.reason, planning_s=planning)
    late = time.monotonic_ns() - send_at
    if late > 0:
        return ActiveSettleOutcome(False, f"wait: planning overran the {lead.lead_s:g} s lead "
                                          f"by {late / 1e9:.2f} s", planning_s=planning)
    await asyncio.sleep((send_at - time.monotonic_ns()) / 1e9)
    move = decision.move
    log.info("settle.damping", duration_s=move.duration_s, free_decay_s=move.free_decay_s)
    result = await robot.run(move.recipe, pose).wait()
    if not result.completed:
        raise KawasakiError(f"damping move stopped: {result.reason}")
    return ActiveSettleOutcome(True, decision.reason, move.duration_s, planning)
