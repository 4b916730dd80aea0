"""Active settling in the scheduler (`labd.scheduler.active_settle`) with a fake arm: the damping
move runs when the camera's frames give a trusted estimate, and the scheduler falls back to
waiting when the camera goes silent or the frames make no sense."""

from __future__ import annotations

import asyncio
import time
from functools import cache
from typing import Any, cast

import numpy as np
import pytest

from drivers.kawasaki.planning import StreamPlan
from drivers.kawasaki.pose import Pose
from labd.scheduler import active_settle
from labd.scheduler.active_settle import (
    RETRY_S,
    STARTUP_GUESS_S,
    FlaskTracker,
    LeadBudget,
    MotionRecord,
    MoveCheck,
    enabled,
    frames_on_grid,
    settle_actively,
)
from labd.scheduler.settle import SettleMonitor
from plans.campaign import SettleRule
from plans.models import EXAMPLE_TANK, MSDModel
from plans.models.scaled import ScaledMSDModel
from plans.ocp import OCPProblem, plan
from plans.recipe import Limits, Recipe
from plans.settling.damping import plan_damping_move
from plans.settling.decide import SettleDecision, decide
from plans.settling.identify import LINEAR_PEAK, FlaskFit
from tests.test_run_engine import HOME, FakeRobot

MODEL = MSDModel(tank=EXAMPLE_TANK)
CAMERA_DT = 1 / 180
RULE = SettleRule(mode="camera", threshold_m=0.0005, hold_s=0.2)
LEAD_S = 3.0  # generous: the test must not depend on how fast this machine plans


@cache
def _state_after_fast_move() -> np.ndarray:
    recipe = plan(OCPProblem(goal="time", distance=0.6, eta_max=0.005, settle=0.0))
    _, state = MODEL.simulate(np.asarray(recipe.a), recipe.dt, return_state=True)
    return state


def _sloshing_frames(monitor: SettleMonitor, end_ns: int, seconds: float,
                     silent_after: int | None = None) -> None:
    """Frames of the model's free decay after the 0.6 m time-optimal move, from `end_ns`."""
    state = _state_after_fast_move()
    n = round(seconds / CAMERA_DT)
    eta = MODEL.simulate(np.zeros(n), CAMERA_DT, initial_state=state)
    eta += np.random.default_rng(2).normal(0.0, 1e-4, n)
    for k in range(n if silent_after is None else silent_after):
        monitor.add(end_ns + int(k * CAMERA_DT * 1e9), float(eta[k]))


def test_active_settling_is_on_by_default_in_simulation_only_and_needs_the_camera() -> None:
    assert enabled(SettleRule(), simulated=True, has_camera=True)
    assert not enabled(SettleRule(), simulated=False, has_camera=True)
    assert enabled(SettleRule(active=True), simulated=False, has_camera=True)
    assert not enabled(SettleRule(active=False), simulated=True, has_camera=True)
    assert not enabled(SettleRule(mode="model"), simulated=True, has_camera=True)
    assert not enabled(SettleRule(), simulated=True, has_camera=False)


def test_frames_on_the_grid_mark_the_gaps() -> None:
    start = 1_000_000_000
    times = [start + int(k * CAMERA_DT * 1e9) for k in (0, 1, 2, 6, 7)]
    grid = frames_on_grid(times, [0.0, 1.0, 2.0, 6.0, 7.0], start, CAMERA_DT)
    assert len(grid) == 8
    np.testing.assert_allclose(grid[[0, 1, 2, 6, 7]], [0.0, 1.0, 2.0, 6.0, 7.0], atol=1e-6)
    assert np.isnan(grid[4])
    assert frames_on_grid([], [], start, CAMERA_DT).size == 0


async def _settle_after_a_fast_move(**options: Any) -> tuple[Any, FakeRobot]:
    """settle_actively on 0.3 s of frames of the liquid after a fast move, and the robot."""
    monitor, robot = SettleMonitor(), FakeRobot()
    _state_after_fast_move()
    end = time.monotonic_ns() - int(0.3e9)
    _sloshing_frames(monitor, end, 0.3)
    outcome = await settle_actively(RULE, monitor=monitor, model=MODEL, limits=Limits(),
                                    robot=robot, pose=HOME, last_motion_end_ns=end,
                                    lead=LeadBudget(ceiling_s=LEAD_S), **options)
    return outcome, robot


async def test_a_trusted_estimate_runs_a_damping_move_back_to_the_pose() -> None:
    outcome, robot = await _settle_after_a_fast_move()
    assert outcome.damped, outcome.reason
    assert robot.runs == ["damping"] and outcome.move_s > 0
    assert robot.position.distance_to(HOME) < 1e-9  # back where it started


async def test_the_move_is_planned_for_where_the_arm_starts_after_its_delay(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Before any flask fit, the arm is taken to follow its setpoints 54 ms late, and to send
    the first one STARTUP_GUESS_S after `run()`: the move sent when the planning budget ends
    (counted from when planning started, the last frame's age added) is planned for the
    liquid's state that much later."""
    leads: list[float] = []

    def spy(*args: Any, lead_s: float, **kwargs: Any) -> Any:
        leads.append(lead_s)
        return decide(*args, lead_s=lead_s, **kwargs)

    monkeypatch.setattr(active_settle, "decide", spy)
    outcome, _ = await _settle_after_a_fast_move(actuation_delay_s=0.054)
    assert outcome.damped, outcome.reason
    age = outcome.rounds[0]["frame_age_s"]
    assert outcome.rounds[0]["lead_s"] == pytest.approx(LEAD_S + age, abs=1e-3)
    assert leads == [pytest.approx(LEAD_S + age + STARTUP_GUESS_S + 0.054, abs=1e-3)]


class PlanningRobot(FakeRobot):
    """A fake arm that records the joint-target plans made and the plan each run is given."""

    def __init__(self) -> None:
        super().__init__()
        self.planned: list[str] = []
        self.ran_with: list[object] = []

    async def plan(self, recipe: Recipe, start_pose: Pose) -> StreamPlan:
        self.planned.append(recipe.name)
        return cast(StreamPlan, f"plan of {recipe.name}")

    def run(self, recipe: Recipe, start_pose: Pose, plan: StreamPlan | None = None) -> Any:
        self.ran_with.append(plan)
        return super().run(recipe, start_pose, plan)


async def test_the_moves_joint_targets_are_made_within_the_lead_and_its_start_is_timed() -> None:
    """The IK (one controller call per sample) runs before the planned start, not after it,
    and how long the arm then took to send the first setpoint is kept for the next move."""
    monitor, robot, flask = SettleMonitor(), PlanningRobot(), FlaskTracker()
    end = time.monotonic_ns() - int(0.3e9)
    _sloshing_frames(monitor, end, 0.3)
    outcome = await settle_actively(RULE, monitor=monitor, model=MODEL, limits=Limits(),
                                    robot=robot, pose=HOME, last_motion_end_ns=end,
                                    lead=LeadBudget(ceiling_s=LEAD_S), flask=flask)
    assert outcome.damped, outcome.reason
    assert robot.planned == ["damping"] and robot.ran_with == ["plan of damping"]
    assert len(flask.startups) == 1 and outcome.startup_error_s is not None
    assert outcome.startup_error_s == pytest.approx(flask.startups[0] - STARTUP_GUESS_S)


async def test_the_trials_own_record_fits_the_flask_the_move_is_planned_on(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A flask that rings 5 % slower and 20 % higher than the model and answers 56 ms after a
    setpoint is sent: the first trial's record (its motion and tail) is fitted before the first
    decision, and the move is planned on that flask and for that delay."""
    truth = ScaledMSDModel(tank=EXAMPLE_TANK, frequency_scale=0.95, damping_scale=0.55,
                           gain_scale=1.2)
    recipe = plan(OCPProblem(goal="time", distance=0.6, eta_max=0.005, settle=0.0))
    acc = np.asarray(recipe.a)
    lag, tail = round(0.056 / recipe.dt), 1.2
    eta = truth.simulate(np.concatenate([np.zeros(lag), acc, np.zeros(round(tail / recipe.dt))]),
                         recipe.dt)
    first_send = time.monotonic_ns() - int((acc.size * recipe.dt + tail) * 1e9)
    frame_t = np.arange(0.0, (eta.size - 1) * recipe.dt, CAMERA_DT)
    frames = np.interp(frame_t, np.arange(eta.size) * recipe.dt, eta)
    frames += np.random.default_rng(8).normal(0.0, 1e-4, frames.size)
    monitor = SettleMonitor()
    for t, value in zip(frame_t, frames, strict=True):
        monitor.add(first_send + int(t * 1e9), float(value))
    end = first_send + int(acc.size * recipe.dt * 1e9)
    seen: list[tuple[Any, float]] = []

    def spy(model: Any, *args: Any, lead_s: float, **kwargs: Any) -> Any:
        seen.append((model, lead_s))
        return decide(model, *args, lead_s=lead_s, **kwargs)

    monkeypatch.setattr(active_settle, "decide", spy)
    flask = FlaskTracker()
    outcome = await settle_actively(
        RULE, monitor=monitor, model=MODEL, limits=Limits(), robot=FakeRobot(), pose=HOME,
        last_motion_end_ns=end, lead=LeadBudget(ceiling_s=LEAD_S), flask=flask,
        motion=MotionRecord(acc, recipe.dt, first_send, end), actuation_delay_s=0.026)
    fit = flask.fits.current
    assert fit is not None and outcome.flask["fit"] is not None
    assert fit.frequency_scale == pytest.approx(0.95, rel=0.01)
    assert fit.delay_s == pytest.approx(0.056, abs=0.004)
    (model, lead_s), = seen
    assert model.omega[0] == pytest.approx(truth.omega[0], rel=0.01)
    assert lead_s == pytest.approx(outcome.rounds[0]["lead_s"] + STARTUP_GUESS_S + fit.delay_s,
                                   abs=1e-3)


def _measured_move(flask: FlaskTracker, truth: MSDModel, late_s: float, delay_s: float,
                   wave: float = 1.0) -> Any:
    """A damping move planned on `flask`'s model from `wave` × the fast move's slosh (as the
    camera sees it), run on `truth` `late_s` after the instant planned for, and measured."""
    planned_on = flask.model(MODEL)
    seen_eta = wave * MODEL.eta_gain[:, None] * _state_after_fast_move()
    state = seen_eta / planned_on.eta_gain[:, None]
    move = plan_damping_move(planned_on, state, threshold_m=2.5e-4)
    assert move is not None
    dt = move.recipe.dt
    drive = np.concatenate([np.zeros(round(late_s / dt)), np.asarray(move.recipe.a),
                            np.zeros(round(0.6 / dt))])
    eta = truth.simulate(drive, dt, initial_state=seen_eta / truth.eta_gain[:, None])
    feel = 10_000_000_000
    monitor = SettleMonitor()
    noise = np.random.default_rng(3).normal(0.0, 1e-4, eta.size)
    for k in range(0, eta.size, 2):  # 125 fps, about the camera's
        monitor.add(feel + int(k * dt * 1e9), float(eta[k] + noise[k]))
    check = MoveCheck(move, feel, 0.0, getattr(planned_on, "gain_scale", 1.0), delay_s,
                      feel + int(move.duration_s * 1e9))
    return flask.measure(check, monitor)


def test_a_measured_move_gives_the_gain_and_delay_the_next_move_is_planned_on() -> None:
    """Every record sloshed too far for its gain to be fitted (the nominal gain stands, 20 %
    low) and the fitted delay is 10 ms short: one move's measured response corrects both, and
    the trial fit's frequency and damping stay."""
    truth = ScaledMSDModel(tank=EXAMPLE_TANK, frequency_scale=0.95, damping_scale=0.55,
                           gain_scale=1.2)
    flask = FlaskTracker()
    flask.fits.add(FlaskFit(0.95, 0.55, 0.69, 0.05, 0.9, linear=False))
    assert flask.model(MODEL).eta_gain[0] == pytest.approx(MODEL.eta_gain[0])
    response = _measured_move(flask, truth, late_s=0.012, delay_s=0.05)
    assert response is not None and response.gain_ratio == pytest.approx(1.2, rel=0.04)
    model = flask.model(MODEL)
    assert model.eta_gain[0] == pytest.approx(truth.eta_gain[0], rel=0.04)
    assert model.omega[0] == pytest.approx(truth.omega[0], rel=1e-6)
    assert flask.delay_s(0.026) == pytest.approx(0.062, abs=0.003)
    assert flask.detail()["moves_measured"] == 1
    # The next move, planned on what was measured, is measured on target.
    again = _measured_move(flask, truth, late_s=0.0, delay_s=flask.delay_s(0.026))
    assert again is not None and again.gain_ratio == pytest.approx(1.0, abs=0.04)


def test_a_move_on_a_hardened_large_wave_is_not_measured() -> None:
    """A wave beyond the linear model's range (a shallow fill's first mode hardens) answers a
    move otherwise: its response does not count towards the gain."""
    flask = FlaskTracker()
    peak = float(np.max(np.abs(MODEL.simulate(np.zeros(200), 0.004,
                                              initial_state=_state_after_fast_move()))))
    wave = 1.2 * LINEAR_PEAK * EXAMPLE_TANK.fill_height / peak
    assert _measured_move(flask, MODEL, late_s=0.0, delay_s=0.05, wave=wave) is None
    assert not flask.responses and flask.model(MODEL) is MODEL


async def test_when_the_camera_goes_silent_the_scheduler_falls_back_to_waiting() -> None:
    monitor, robot = SettleMonitor(), FakeRobot()
    _state_after_fast_move()
    end = time.monotonic_ns() - int(0.3e9)
    _sloshing_frames(monitor, end, 0.3, silent_after=8)
    outcome = await settle_actively(RULE, monitor=monitor, model=MODEL, limits=Limits(),
                                    robot=robot, pose=HOME, last_motion_end_ns=end,
                                    lead=LeadBudget(ceiling_s=LEAD_S))
    assert not outcome.damped and "camera silent" in outcome.reason
    assert robot.runs == []


async def test_frames_that_stopped_coming_are_not_planned_on() -> None:
    """Enough frames, but the last one is 0.6 s old: the camera is silent now, and the state
    they give is too old to plan a move on."""
    monitor, robot = SettleMonitor(), FakeRobot()
    end = time.monotonic_ns() - int(0.9e9)
    _sloshing_frames(monitor, end, 0.3)
    outcome = await settle_actively(RULE, monitor=monitor, model=MODEL, limits=Limits(),
                                    robot=robot, pose=HOME, last_motion_end_ns=end,
                                    lead=LeadBudget(ceiling_s=LEAD_S))
    assert not outcome.damped and outcome.reason.startswith("wait: camera silent")
    assert robot.runs == [] and len(outcome.rounds) == 1


async def test_frames_the_model_cannot_explain_fall_back_to_waiting() -> None:
    monitor, robot = SettleMonitor(), FakeRobot()
    end = time.monotonic_ns() - int(0.3e9)
    for k in range(54):
        monitor.add(end + int(k * CAMERA_DT * 1e9), 0.003 * (-1) ** (k // 3))
    outcome = await settle_actively(RULE, monitor=monitor, model=MODEL, limits=Limits(),
                                    robot=robot, pose=HOME, last_motion_end_ns=end,
                                    lead=LeadBudget(ceiling_s=LEAD_S))
    # Poor, then (the frames stop) silent: nothing moves either way.
    assert not outcome.damped and "poor estimate" in outcome.rounds[0]["reason"]
    assert robot.runs == []


@pytest.mark.parametrize("first", ["wait: poor estimate (made up)",
                                   "wait: only 17 trusted frames (camera silent?)"])
async def test_a_poor_estimate_or_a_lagging_camera_is_retried_while_the_camera_is_live(
        first: str) -> None:
    """A slosh the model does not explain at first, or too few frames from a vision pipeline
    that fell behind, is decided on again a moment later, with the frames that came since,
    and damped then."""
    monitor, robot = SettleMonitor(), FakeRobot()
    state = _state_after_fast_move()
    end = time.monotonic_ns()
    decisions: list[str] = []

    decay = MODEL.simulate(np.zeros(round(10.0 / CAMERA_DT)), CAMERA_DT, initial_state=state)

    async def camera() -> None:  # the liquid's free decay, frame by frame, as it happens
        while True:
            now = time.monotonic_ns()
            monitor.add(now, float(decay[min(round((now - end) / 1e9 / CAMERA_DT),
                                             decay.size - 1)]))
            await asyncio.sleep(CAMERA_DT)

    def poor_then_real(*args: Any, **kwargs: Any) -> Any:
        if not decisions:
            decisions.append("poor")
            return SettleDecision(None, first)
        decisions.append("real")
        return decide(*args, **kwargs)

    feeder = asyncio.create_task(camera())
    try:
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(active_settle, "decide", poor_then_real)
            outcome = await settle_actively(RULE, monitor=monitor, model=MODEL,
                                            limits=Limits(), robot=robot, pose=HOME,
                                            last_motion_end_ns=end,
                                            lead=LeadBudget(ceiling_s=LEAD_S))
    finally:
        feeder.cancel()
    assert decisions[:2] == ["poor", "real"]
    assert outcome.rounds[0]["reason"] == first
    assert outcome.damped, outcome.rounds
    assert robot.runs[0] == "damping"


class SlowFirstPlanRobot(FakeRobot):
    """A fake arm whose first joint-target plan takes `stall_s` (a stalled host), the rest none."""

    def __init__(self, stall_s: float) -> None:
        super().__init__()
        self.stall_s = stall_s
        self.plans = 0

    async def plan(self, recipe: Recipe, start_pose: Pose) -> StreamPlan:
        self.plans += 1
        if self.plans == 1:
            await asyncio.sleep(self.stall_s)
        return await super().plan(recipe, start_pose)


async def test_an_overrun_is_decided_again_at_once_with_a_longer_lead(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Planning that overran its budget does not run the stale move, nor fall back to a long
    passive wait: the next decision follows at once, on fresh frames, with the budget grown to
    cover the slow planning, and its move runs."""
    monitor, robot = SettleMonitor(), SlowFirstPlanRobot(stall_s=0.4)
    state = _state_after_fast_move()
    end = time.monotonic_ns()
    decay = MODEL.simulate(np.zeros(round(10.0 / CAMERA_DT)), CAMERA_DT, initial_state=state)

    async def camera() -> None:
        while True:
            now = time.monotonic_ns()
            monitor.add(now, float(decay[min(round((now - end) / 1e9 / CAMERA_DT),
                                             decay.size - 1)]))
            await asyncio.sleep(CAMERA_DT)

    pauses: list[float] = []
    sleep = asyncio.sleep

    async def recorded(seconds: float, *args: Any) -> Any:
        if seconds == RETRY_S:
            pauses.append(seconds)
        return await sleep(seconds, *args)

    monkeypatch.setattr(asyncio, "sleep", recorded)
    lead = LeadBudget(ceiling_s=LEAD_S)
    lead.add(0.1)  # a budget of 0.2 s, which the stalled plan overruns
    feeder = asyncio.create_task(camera())
    try:
        outcome = await settle_actively(RULE, monitor=monitor, model=MODEL, limits=Limits(),
                                        robot=robot, pose=HOME, last_motion_end_ns=end,
                                        lead=lead)
    finally:
        feeder.cancel()
    first, second = outcome.rounds[:2]
    assert first["reason"].startswith("wait: planning overran") and first["late_s"] > 0
    assert first["move_s"] == 0.0
    assert second["lead_s"] >= 2 * first["planning_s"]  # the budget covers the stall twice
    assert second["reason"].startswith("damp") and second["late_s"] <= 0
    assert outcome.damped and robot.runs[0] == "damping"
    assert pauses == []  # no retry pause between them


async def test_liquid_already_still_is_not_observed_nor_planned_for() -> None:
    """A recording tail often lets the liquid settle by itself: then nothing runs, at once."""
    monitor, robot = SettleMonitor(), FakeRobot()
    end = time.monotonic_ns() - int(1.0e9)
    for k in range(180):
        monitor.add(end + int(k * CAMERA_DT * 1e9), 1e-5)
    lead = LeadBudget(ceiling_s=LEAD_S)
    outcome = await settle_actively(RULE, monitor=monitor, model=MODEL, limits=Limits(),
                                    robot=robot, pose=HOME, last_motion_end_ns=end, lead=lead)
    assert not outcome.damped and outcome.reason == "wait: already settled"
    assert outcome.planning_s == 0.0 and robot.runs == [] and not lead.recent


def test_the_lead_follows_the_planning_times_seen() -> None:
    lead = LeadBudget()
    assert lead.lead_s == 0.6  # nothing seen yet: the generous ceiling
    for planning_s in (0.05, 0.12, 0.04):
        lead.add(planning_s)
    assert lead.lead_s == 0.24  # twice the slowest of the recent ones
    lead.add(0.01)
    assert lead.lead_s == 0.24
    for _ in range(5):
        lead.add(0.01)
    assert lead.lead_s == 0.15  # the floor, once the slow one has aged out
    lead.add(2.0)
    assert lead.lead_s == 0.6  # never beyond the ceiling


@pytest.mark.slow
def test_the_simulated_daemon_damps_between_trials_and_still_confirms_the_settle(
        tmp_path) -> None:
    """Two back-to-back 0.6 m time-optimal moves (with alternate, the second runs back) on the
    twin: before the second, the daemon runs the damping decision from the camera's frames and
    records it; the camera wait still decides when the trial starts."""
    from plans.campaign import CampaignPolicy
    from tests.daemon_helpers import item_states, running, wait_for

    recipe = plan(OCPProblem(goal="time", distance=0.6, eta_max=0.005, settle=0.0))
    recipe = recipe.model_copy(update={"settle_s": 0.3})
    policy = CampaignPolicy(alternate=True, settle=SettleRule(mode="camera", threshold_m=0.001,
                                                              hold_s=0.2, timeout_s=30.0))
    with running(tmp_path) as (daemon, client):
        ids = client.add(recipes=[recipe.model_copy(update={"name": "fast-a"}),
                                  recipe.model_copy(update={"name": "fast-b"})],
                         name="active", policy=policy)["item_ids"]
        wait_for(lambda: set(item_states(client, ids)) <= {"done", "failed", "aborted"}, 180,
                 "the campaign", daemon)
        details = [client.call("queue.get", {"id": i}) for i in ids]
    assert [d["item"]["state"] for d in details] == ["done", "done"]
    second = details[1]["results"][-1]["details"]
    assert "active_settling" in second, second
    decision = second["active_settling"]
    assert decision["reason"].startswith(("damp", "wait")), decision
    assert second["settle"]["mode"] == "camera"  # the camera confirms either way
