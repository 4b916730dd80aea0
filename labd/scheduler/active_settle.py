"""Active settling between trials: damp the liquid with a short move instead of waiting.

After a trial the camera keeps measuring η. A moment after the motion ended (`OBSERVE_S`; a
trial's recording tail usually covers it), the frames since then go to `plans.settling.decide`:
a Kalman filter estimates the modal state (or, for a slosh too large for the linear model, the
frames' own free-decay fit), and if the estimate is trusted and a damping move that returns to
the same pose beats the free decay, the move is streamed at the instant it was planned for. The
camera wait that follows (`wait_until_settled`) confirms the settle; whenever anything is
doubtful (too few frames, the camera silent, a poor estimate) nothing moves and the wait alone
does the job, as before. A move whose planning overran its lead does not run; the decision is
taken again at once, on fresh frames, with a lead grown by that planning time.

A damping move works only if it meets the wave in phase, so the timing is measured, not assumed
(`FlaskTracker`):

- the flask's first mode (frequency, damping, gain, and the delay from a setpoint's send to the
  liquid's answer) is fitted from each trial's own record (`plans.settling.identify`), and the
  median of the last few fits is the model the observer and the move are planned on;
- the move's joint targets are computed inside the planning lead, not after it: the IK costs one
  controller call per sample, which used to start the move 30–40 ms late, unplanned for;
- what is left between `run()` and the first setpoint (RTC start, the switch) is timed on every
  move, and the next move is planned for its median;
- the lead counts from when planning starts: the last frame's age then (10–90 ms of rendering
  and vision on the loaded twin) is measured and added, not left to eat the planning budget.

Every round's lead, frame age, planning time and lateness are kept in the trial's result
(`details.active_settling.rounds`) and logged, an overrun as a warning.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial
from statistics import median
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
from plans.settling.damping import DampingMove
from plans.settling.decide import decide
from plans.settling.identify import (
    LINEAR_PEAK,
    FitHistory,
    FlaskFit,
    MoveResponse,
    fit_flask,
    fit_move_response,
)

log = structlog.get_logger("labd.settle")

OBSERVE_S = 0.3
"""s of frames after the motion's end before the observer reads them (about one period)."""

OBSERVE_WINDOW_S = 0.6
"""The observer reads at most the last this many s of frames (about two periods)."""

MAX_MOVES = 4
"""Damping moves per hook: another while the last left residual, and no more than this. A large
slosh takes three or four: the first, planned on its free decay, leaves about a quarter of the
wave, the second (linear by then) most of the rest, and a third or fourth what is left above
`RESIDUAL_SHARE` of the threshold."""

RETRY_S = 0.5
"""s to let a slosh the model did not explain decay before the next decision."""

POOR = "wait: poor estimate"
OVERRAN = "wait: planning overran"
FEW_FRAMES = "wait: only"
"""The decisions worth taking again while the camera is live: a poor estimate `RETRY_S` later
(the slosh decays into the model's range), an overrun at once (its planning time has grown the
lead meanwhile, and the liquid does not wait: each overrun used to cost a passive wait of up to
10 s), and too few frames `FRAMES_RETRY_S` later (the vision pipeline fell behind, as it does
while the first trial's flask fit runs)."""

FRAMES_RETRY_S = 0.2
"""s for a camera that delivered too few frames to catch up before the next decision."""

RETRY_PAUSES_S = {OVERRAN: 0.0, POOR: RETRY_S, FEW_FRAMES: FRAMES_RETRY_S}

RETRY_BUDGET_S = 4.0
"""s after the hook's start past which a poor estimate is not retried: a large slosh (the twin's
hardening shifts its frequency by several % above ~10 mm) decays into the linear model's range
within that, and beyond it the camera wait alone does as well."""

RESIDUAL_SHARE = 0.8
"""A move that leaves a measured |η| above this share of the threshold gets another round (whose
decision may still be to wait). The measure is the frames' raw peak over `OBSERVE_S`, the
camera's noise on top: at 0.5 the noise alone (0.1 mm σ) started rounds that moved on waves of
0.2 mm the camera would have passed at once (offline, the sloshier demo then waited 2.18 s a
trial, against 1.41 s at 0.8)."""

LEAD_S = 0.6
"""s from the start of planning to the damping move's start: the planning budget before any
planning time has been seen, and its ceiling. The move is planned for the state at that instant
(the last frame's age plus this), and is not run if the planning took longer."""

FRESH_NS = 100_000_000
"""A camera whose last trusted frame is older than this (ns) is not trusted to say "settled"."""

SILENT_NS = 500_000_000
"""A camera whose last trusted frame is older than this (ns) is silent: nothing is planned on
its frames, and a poor estimate is not retried. Frames reach the hook 10–90 ms after they were
taken on the loaded twin (rendering and vision), so `FRESH_NS` would call a live camera silent
after a trial's recording, the very moment a large slosh needs the retry."""

MIN_LEAD_S = 0.15
"""The shortest lead (s), whatever the planning times seen."""

LEAD_MARGIN = 2.0
"""The lead is this many times the slowest recent planning time."""

STARTUP_GUESS_S = 0.03
"""s from `run()` to the first setpoint before any damping move has been timed (the RTC start
and switch over the controller's channels, with the joint targets already computed)."""


@dataclass
class LeadBudget:
    """The planning budget (s) of the next damping move, from the planning times seen: twice
    the slowest of the last few, within [MIN_LEAD_S, LEAD_S]; the move's lead is the last
    frame's age when planning starts plus this. A fixed, generous lead is idle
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
class MotionRecord:
    """A trial's motion as streamed: its accelerations `acc` (m/s² along the flask axis, every
    `dt` s, as placed: mirrored if the trial was), when its first setpoint was sent and when the
    stream ended (host monotonic ns)."""

    acc: np.ndarray
    dt: float
    first_send_ns: int
    end_ns: int


@dataclass(frozen=True)
class MoveCheck:
    """What a damping move that ran was planned on, to measure its response by: `move` (its
    model and start state), the instant (host ns) the liquid was to feel its first sample, how
    much later (s) its first setpoint went out than planned for, the flask's gain scaling and
    delay (s) it was planned with, and when (host ns) the liquid stopped feeling it (the last
    setpoint's send plus that delay): the frames from then on are a free decay again."""

    move: DampingMove
    feel_ns: int
    start_error_s: float
    gain_scale: float
    delay_s: float
    free_from_ns: int


@dataclass
class FlaskTracker:
    """What active settling measures across trials: the flask's fitted first mode, how long the
    arm takes from `run()` to its first setpoint, and what the damping moves did.

    The trial records give the frequency and damping; the moves' measured responses
    (`plans.settling.identify.fit_move_response`, the median of the last few), once there are
    any, give the gain and the delay: they are measured at the amplitudes damping works at and
    on the moves themselves, where a trial's record may have sloshed too far for its gain to be
    fitted (on the sloshier twin's demo, every record fitted before the last trial sloshed
    13–26 mm, and the nominal gain stood; the moves measure the flask's at 1.06–1.09 × that,
    with the wave's hardening at 5–10 mm in it). One per station (the daemon's context)."""

    fits: FitHistory = field(default_factory=FitHistory)
    startups: deque[float] = field(default_factory=lambda: deque(maxlen=5))
    responses: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=5))
    """(gain scaling, delay s) per measured move, each absolute (the move's own times its
    measured ratio and shift)."""
    _pending: asyncio.Task[FlaskFit | None] | None = None

    @property
    def startup_s(self) -> float:
        return median(self.startups) if self.startups else STARTUP_GUESS_S

    def model(self, nominal: MSDModel) -> MSDModel:
        """The model to observe and plan on: the fitted one with the moves' measured gain,
        else `nominal`."""
        fit = self.fits.current
        if self.responses:
            gain = median(g for g, _ in self.responses)
            fit = replace(fit or FlaskFit(1.0, 1.0, 1.0, 0.0, 0.0), gain_scale=gain)
        return nominal if fit is None else fit.model(nominal)

    def delay_s(self, actuation_delay_s: float) -> float:
        """s from a setpoint's send to the liquid's answer: the moves' measured one, else the
        fitted one, else the arm's own delay."""
        if self.responses:
            return median(d for _, d in self.responses)
        fit = self.fits.current
        return actuation_delay_s if fit is None else fit.delay_s

    def measure(self, check: MoveCheck, monitor: SettleMonitor) -> MoveResponse | None:
        """The response of the move `check` describes, from the frames since the liquid was to
        feel it; kept if the wave stayed small enough for the linear model (a hardened large
        slosh answers a move differently)."""
        times, eta = monitor.since(check.feel_ns)
        model = check.move.model
        if not eta or max(abs(e) for e in eta) > LINEAR_PEAK * model.tank.fill_height:
            return None
        t = (np.asarray(times, dtype=np.float64) - check.feel_ns) / 1e9
        response = fit_move_response(model, check.move.start_state,
                                     np.asarray(check.move.recipe.a), check.move.recipe.dt, t,
                                     np.asarray(eta), move_start_s=check.start_error_s)
        if response is not None:
            self.responses.append((check.gain_scale * response.gain_ratio,
                                   check.delay_s + response.shift_s))
        return response

    def record(self, nominal: MSDModel, motion: MotionRecord,
               monitor: SettleMonitor) -> Callable[[], FlaskFit | None]:
        """The fit of `motion` on the frames seen so far (before any damping move, which the
        record does not hold), as a call to make later."""
        times, eta = monitor.since(motion.first_send_ns)
        t = (np.asarray(times, dtype=np.float64) - motion.first_send_ns) / 1e9
        return partial(fit_flask, nominal, motion.acc, motion.dt, t, np.asarray(eta),
                       motion.acc.size * motion.dt)

    def start_fit(self, fit: Callable[[], FlaskFit | None]) -> None:
        """Run `fit` in a worker thread; the result joins the history when `collect` finds it
        done. One fit at a time: a trial whose predecessor's fit still runs is not fitted."""
        if self._pending is not None and not self._pending.done():
            return
        self._pending = asyncio.create_task(asyncio.to_thread(fit))

    async def collect(self, *, wait: bool) -> None:
        """Add a finished fit to the history; with `wait`, wait for a running one first."""
        task = self._pending
        if task is None or not (wait or task.done()):
            return
        self._pending = None
        try:
            fit = await task
        except (ValueError, np.linalg.LinAlgError) as exc:  # a degenerate record: no fit
            log.warning("settle.fit_failed", error=str(exc))
            return
        if fit is not None:
            self.fits.add(fit)

    def detail(self) -> dict[str, Any]:
        fit = self.fits.current
        return {"startup_s": self.startup_s,
                "fit": None if fit is None else {k: round(v, 4) for k, v in vars(fit).items()},
                "fits": {"linear": len(self.fits.fits), "rough": len(self.fits.rough)},
                "moves_measured": len(self.responses),
                "move_gain_scale": (round(median(g for g, _ in self.responses), 4)
                                    if self.responses else None),
                "move_delay_s": (round(median(d for _, d in self.responses), 4)
                                 if self.responses else None)}


@dataclass(frozen=True)
class ActiveSettleOutcome:
    """Whether a damping move ran, why (not), and its duration (s)."""

    damped: bool
    reason: str
    move_s: float = 0.0
    planning_s: float = 0.0
    flask: dict[str, Any] = field(default_factory=dict)
    startup_error_s: float | None = None
    """How much later (s) than planned for the (last) move's first setpoint went out."""
    rounds: list[dict[str, Any]] = field(default_factory=list)
    """Each round's decision and timing (`RoundTiming.detail`), in order."""
    check: MoveCheck | None = None
    """The move that ran, to measure its response by (not part of the record)."""

    def detail(self) -> dict[str, Any]:
        return {"damped": self.damped, "reason": self.reason, "move_s": self.move_s,
                "planning_s": self.planning_s, "flask": self.flask,
                "startup_error_s": self.startup_error_s, "rounds": self.rounds}


@dataclass(frozen=True)
class RoundTiming:
    """Where one round's time went (s): the lead it was planned with, the age of the last frame
    when planning started, the planning (observer, decision and joint targets), and how late
    the move was ready against its planned start (`late_s` > 0: it overran and did not run;
    None when no move was planned)."""

    reason: str
    lead_s: float = 0.0
    frame_age_s: float = 0.0
    planning_s: float = 0.0
    late_s: float | None = None
    move_s: float = 0.0

    def detail(self) -> dict[str, Any]:
        return {"reason": self.reason, "lead_s": round(self.lead_s, 4),
                "frame_age_s": round(self.frame_age_s, 4),
                "planning_s": round(self.planning_s, 4),
                "late_s": None if self.late_s is None else round(self.late_s, 4),
                "move_s": round(self.move_s, 4)}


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
                          flask: FlaskTracker | None = None,
                          motion: MotionRecord | None = None,
                          actuation_delay_s: float = 0.0) -> ActiveSettleOutcome:
    """Observe, decide, and run a damping move back to `pose` if it is worth it. Decide again
    `RETRY_S` later while the estimate is poor (a slosh the model does not explain may decay
    into one it does), and at once when the planning overran its lead, for up to
    `RETRY_BUDGET_S`, while the camera is live; and again after a move that left more than
    `RESIDUAL_SHARE` of the threshold (at most `MAX_MOVES` moves).

    `lead` keeps the planning times across trials (a fresh one budgets `LEAD_S`), `flask` the
    fitted flask and the arm's start-up times; `motion` is the trial that just ended, fitted if
    nothing moved since. Until a fit exists, the liquid is taken to answer `actuation_delay_s`
    (s) after a setpoint is sent, on the nominal `model`."""
    lead = lead if lead is not None else LeadBudget()
    flask = flask if flask is not None else FlaskTracker()
    observe_end = last_motion_end_ns + int(OBSERVE_S * 1e9)
    await asyncio.sleep(max(0.0, (observe_end - time.monotonic_ns()) / 1e9))
    await flask.collect(wait=False)
    fit = None
    if motion is not None and motion.end_ns == last_motion_end_ns:
        fit = flask.record(model, motion, monitor)
        if flask.fits.empty:  # the first trial: its own fit, awaited, beats the nominal model
            flask.start_fit(fit)
            fit = None
    rounds: list[ActiveSettleOutcome] = []
    since, moves = last_motion_end_ns, 0
    retry_until = time.monotonic_ns() + int(RETRY_BUDGET_S * 1e9)
    while True:
        outcome = await _one_round(rule, monitor=monitor, model=model, limits=limits,
                                   robot=robot, pose=pose, since_ns=since,
                                   camera_dt=camera_dt, lead=lead, flask=flask,
                                   actuation_delay_s=actuation_delay_s)
        rounds.append(outcome)
        if outcome.damped:
            moves += 1
            # The liquid is free once the last setpoint has reached it, before the stream's
            # end is confirmed (about 0.2 s later): the next look counts from then.
            since = outcome.check.free_from_ns if outcome.check else time.monotonic_ns()
            if moves >= MAX_MOVES:
                break
            await asyncio.sleep(max(0.0, (since - time.monotonic_ns()) / 1e9 + OBSERVE_S))
            if outcome.check is not None:
                response = flask.measure(outcome.check, monitor)
                outcome.rounds[-1]["response"] = None if response is None else {
                    "gain_ratio": round(response.gain_ratio, 4),
                    "shift_s": round(response.shift_s, 4), "r2": round(response.r2, 4)}
            _, eta = monitor.since(since)
            if not eta or max(abs(e) for e in eta) <= RESIDUAL_SHARE * rule.threshold_m:
                break
            continue
        pause = next((pause for prefix, pause in RETRY_PAUSES_S.items()
                      if outcome.reason.startswith(prefix)), None)
        if (pause is None or not _live(monitor)
                or time.monotonic_ns() + int(pause * 1e9) >= retry_until):
            break
        await asyncio.sleep(pause)
    if fit is not None:
        # Off the critical path: while the camera wait confirms the settle.
        flask.start_fit(fit)
    return _combined(rounds, flask)


def _live(monitor: SettleMonitor) -> bool:
    """True unless the camera is silent: a retry has new frames to read."""
    times, _ = monitor.since(time.monotonic_ns() - SILENT_NS)
    return bool(times)


def _combined(rounds: list[ActiveSettleOutcome], flask: FlaskTracker) -> ActiveSettleOutcome:
    """The hook's outcome over its rounds: damped if any round moved, the last round's reason,
    the moves' and the planning's total times, and every round's timing."""
    moves = [r for r in rounds if r.damped]
    return ActiveSettleOutcome(
        bool(moves), rounds[-1].reason if not moves else moves[-1].reason,
        sum(r.move_s for r in moves), sum(r.planning_s for r in rounds), flask=flask.detail(),
        startup_error_s=moves[-1].startup_error_s if moves else None,
        rounds=[timing for r in rounds for timing in r.rounds])


def _ended(timing: RoundTiming, flask: FlaskTracker, *, damped: bool = False,
           startup_error_s: float | None = None,
           check: MoveCheck | None = None) -> ActiveSettleOutcome:
    """A round's outcome, logged: an overrun is a warning, for it costs a passive wait."""
    detail = timing.detail()
    if timing.late_s is not None and timing.late_s > 0:
        log.warning("settle.overran", **detail)
    else:
        log.info("settle.round", **detail)
    return ActiveSettleOutcome(damped, timing.reason, timing.move_s if damped else 0.0,
                               timing.planning_s, flask=flask.detail(),
                               startup_error_s=startup_error_s, rounds=[detail], check=check)


async def _one_round(rule: SettleRule, *, monitor: SettleMonitor, model: MSDModel,
                     limits: Limits, robot: StationRobot, pose: Pose, since_ns: int,
                     camera_dt: float, lead: LeadBudget, flask: FlaskTracker,
                     actuation_delay_s: float) -> ActiveSettleOutcome:
    """One decision on the frames since `since_ns` (at most the last `OBSERVE_WINDOW_S`), and
    the move if it is worth it."""
    times, eta = monitor.since(since_ns)
    now = time.monotonic_ns()
    if times and now - times[-1] < FRESH_NS and \
            monitor.settled_for(rule.threshold_m, now)[0] >= rule.hold_s:
        # Still by the camera's own rule, and the camera is live (a trial's recording tail often
        # sees to that): the wait that follows returns at once, and observing and planning
        # would only cost time.
        return _ended(RoundTiming("wait: already settled"), flask)
    if flask.fits.empty:
        await flask.collect(wait=True)
        times, eta = monitor.since(since_ns)
    started = time.perf_counter()
    # The recent frames alone: the liquid's state now is in them, and the frames of a larger
    # slosh before would only make the linear model look wrong.
    window_start = max(since_ns, (times[-1] if times else now) - int(OBSERVE_WINDOW_S * 1e9))
    first = next((k for k, t in enumerate(times) if t >= window_start), len(times))
    frames = frames_on_grid(times[first:], eta[first:], window_start, camera_dt)
    planning_start = time.monotonic_ns()
    last_frame_ns = times[-1] if times else planning_start
    frame_age_s = (planning_start - last_frame_ns) / 1e9
    if frame_age_s > SILENT_NS / 1e9:
        return _ended(RoundTiming(f"wait: camera silent (last frame {frame_age_s:.2f} s old)",
                                  frame_age_s=frame_age_s), flask)
    # The budget counts from now, not from the frame: the frame's age (rendering and vision,
    # more after a trial's recording) is known here, and left out it became the overruns.
    lead_s = frame_age_s + lead.lead_s
    # The estimate is for the last frame; the model propagates it to when the liquid feels the
    # move's first sample: the frame's age and the planning lead, the arm's start-up, then the
    # fitted delay.
    send_at = last_frame_ns + int(lead_s * 1e9)
    startup = flask.startup_s
    delay_s = flask.delay_s(actuation_delay_s)
    answers_s = lead_s + startup + delay_s
    decision = await asyncio.to_thread(decide, flask.model(model), frames, camera_dt,
                                       threshold_m=rule.threshold_m, lead_s=answers_s,
                                       limits=limits)
    plan = None
    if decision.move is not None:
        plan = await robot.plan(decision.move.recipe, pose)
    planning = time.perf_counter() - started
    lead.add(planning)
    timing = RoundTiming(decision.reason, lead_s, frame_age_s, planning)
    if decision.move is None:
        return _ended(timing, flask)
    move = decision.move
    late = time.monotonic_ns() - send_at
    if late > 0:
        timing = replace(timing, reason=f"{OVERRAN} the {lead_s:.3f} s lead by "
                                        f"{late / 1e9:.3f} s", late_s=late / 1e9)
        return _ended(timing, flask)
    timing = replace(timing, late_s=late / 1e9, move_s=move.duration_s)
    await asyncio.sleep((send_at - time.monotonic_ns()) / 1e9)
    log.info("settle.damping", duration_s=move.duration_s, free_decay_s=move.free_decay_s)
    called = time.monotonic_ns()
    result = await robot.run(move.recipe, pose, plan).wait()
    if not result.completed:
        raise KawasakiError(f"damping move stopped: {result.reason}")
    error = None
    if result.send_times_ns.size:
        took = (int(result.send_times_ns[0]) - called) / 1e9
        flask.startups.append(took)
        error = took - startup
    last_send = int(result.send_times_ns[-1]) if result.send_times_ns.size else called
    check = MoveCheck(move, last_frame_ns + int(answers_s * 1e9),
                      (error or 0.0) + (called - send_at) / 1e9,
                      getattr(move.model, "gain_scale", 1.0), delay_s,
                      last_send + int(delay_s * 1e9))
    return _ended(timing, flask, damped=True, startup_error_s=error, check=check)
