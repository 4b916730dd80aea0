"""One trial, end to end (docs/architecture.md "One trial, end to end"): place it, settle,
record, stream, tail, predict, score, and close the file.

The runner raises nothing for what goes wrong on the robot or the camera during a trial: every
outcome becomes a `TrialOutcome` whose result row goes into the journal, and whose `fault` tells
the engine to pause the campaign.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import structlog
from numpy.typing import NDArray

from drivers.ids.source import CameraError
from drivers.kawasaki.faults import KawasakiError
from drivers.kawasaki.planning import StreamPlan
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.robot import RunResult
from drivers.kawasaki.streamer import Feedback
from labd.journal.records import ClaimedItem, TrialResult, TrialStatus
from labd.recorder import Recorder, topics
from labd.recorder.modes import FrameSelector, ImageRecording
from labd.recorder.trial import RecorderError, TrialRecording
from labd.scheduler import active_settle
from labd.scheduler.actuation import MotionTrace
from labd.scheduler.capture import TrialCapture
from labd.scheduler.disk import DiskBudget, DiskError, disk_failure_reason, salvage
from labd.scheduler.frames import FramePump
from labd.scheduler.learning import LearningError, learning_measurement
from labd.scheduler.placement import (
    Placement,
    PlacementError,
    RepositionConfig,
    Workspace,
    place,
    reposition_recipe,
)
from labd.scheduler.prediction import predict, trial_metrics
from labd.scheduler.robot import MotionRun, StationRobot
from labd.scheduler.settle import SettleMonitor, SettleOutcome, wait_until_settled
from plans.models import MSDModel
from plans.recipe import Limits, Recipe

if TYPE_CHECKING:  # onnxruntime loads only where a learned model is configured
    from plans.models.learned import LearnedModel

log = structlog.get_logger("labd.trial")

PROGRESS_EVERY = 25
"""Feedback cycles between progress events (10 Hz at 4 ms)."""

FRAMES_CATCH_UP_S = 0.5
"""How long (s) a trial's recording waits, at its end, for the frames exposed before it to be
measured: the camera's 16 buffers are 89 ms at 180 fps, the channel behind them 64 frames."""


class Publish(Protocol):
    def __call__(self, topic: str, body: dict[str, Any]) -> None: ...


class PoseCheckError(KawasakiError):
    """The arm is not where a back-to-back trial can start: off the flask axis or turned."""


@dataclass(frozen=True)
class StationGeometry:
    """The flask axis (unit vector, base frame) and the home pose positions are measured from."""

    axis: NDArray[np.float64]
    home: Pose
    position_tolerance_m: float
    orientation_tolerance_rad: float

    def along(self, pose: Pose) -> float:
        """The projection of `pose` on the axis (m from home), unchecked."""
        return float((pose.position - self.home.position) @ self.axis)

    def position_of(self, pose: Pose) -> float:
        """Where `pose` is along the axis (m from home); raises PoseCheckError if off it."""
        offset = pose.position - self.home.position
        along = float(offset @ self.axis)
        off_axis = float(np.linalg.norm(offset - along * self.axis))
        if off_axis > self.position_tolerance_m:
            raise PoseCheckError(
                f"the arm is {off_axis * 1e3:.1f} mm off the flask axis (tolerance"
                f" {self.position_tolerance_m * 1e3:.1f} mm); home it before resuming")
        turned = pose.orientation_error(self.home)
        if turned > self.orientation_tolerance_rad:
            raise PoseCheckError(
                f"the tool is turned {np.degrees(turned):.2f}° from the home orientation"
                f" (tolerance {np.degrees(self.orientation_tolerance_rad):.2f}°); home it")
        return along


@dataclass
class TrialContext:
    """What a trial needs from the station; built once by the daemon."""

    robot: StationRobot
    recorder: Recorder
    model: MSDModel
    limits: Limits
    geometry: StationGeometry
    workspace: Workspace
    reposition: RepositionConfig
    publish: Publish
    config_snapshot: dict[str, Any]
    pump: FramePump | None = None
    settle_monitor: SettleMonitor | None = None
    calibration: dict[str, Any] | None = None
    disk: DiskBudget | None = None
    images: ImageRecording = field(default_factory=ImageRecording)
    vision_roi_offset: tuple[int, int] = (0, 0)
    last_motion_end_ns: int | None = None
    learned: LearnedModel | None = None  # predicts beside the analytic model (`model.learned`)
    simulated: bool = False  # the twin stands in for the station: active settling is on by default
    actuation_delay_s: float = 0.0  # stamps the prediction when a trial cannot measure its own
    settle_lead: active_settle.LeadBudget = field(default_factory=active_settle.LeadBudget)
    flask: active_settle.FlaskTracker = field(default_factory=active_settle.FlaskTracker)
    last_trial_motion: active_settle.MotionRecord | None = None  # what active settling fits


@dataclass
class TrialOutcome:
    """`requeue`: an aborted trial goes back to the queue; `retry`: a failed one may run again
    (False for a failure that would repeat, such as a recipe that does not fit); `fault`: the
    station is in trouble and the engine pauses the campaign with it."""

    result: TrialResult
    requeue: bool = False
    retry: bool = True
    fault: Exception | None = None
    end_position_m: float | None = None


@dataclass
class _Laps:
    """The wall time (s) of a trial's phases, kept in its result as `details["phases_s"]`: where
    the runner's time goes beyond the motion, the tail and the settle wait."""

    phases: dict[str, float]
    _last: float = field(default_factory=time.perf_counter)

    def lap(self, phase: str) -> None:
        now = time.perf_counter()
        self.phases[phase] = round(now - self._last, 6)
        self._last = now


@dataclass
class _Abort:
    reason: str
    requeue: bool


@dataclass
class TrialRunner:
    """Runs one claimed item; `abort()` stops it at the next 4 ms cycle."""

    ctx: TrialContext
    item: ClaimedItem
    revision: asyncio.Future[Recipe] | None = None  # a learning campaign's re-plan to run instead
    _run: MotionRun | None = None
    _abort: _Abort | None = None
    _tail: asyncio.Event = field(default_factory=asyncio.Event)
    _trace: MotionTrace = field(default_factory=MotionTrace)

    def abort(self, reason: str, *, requeue: bool) -> None:
        """Controlled stop: the stream stops, the file is closed, the trial is `aborted`."""
        if self._abort is None:
            self._abort = _Abort(reason, requeue)
        if self._run is not None:
            self._run.abort()
        self._tail.set()

    async def run(self) -> TrialOutcome:
        ctx, item = self.ctx, self.item
        started_wall = time.time()
        details: dict[str, Any] = {"attempt": item.attempt, "trial_index": item.trial_index,
                                   "phases_s": {}}
        laps = _Laps(details["phases_s"])
        try:
            pose = await ctx.robot.pose()
            placement = place(item.recipe, ctx.geometry.position_of(pose), ctx.workspace,
                              alternate=item.policy.alternate)
            details["mirrored"] = placement.mirrored
            if placement.reposition_to is not None:
                pose = await self._reposition(pose, placement, details)
            if self._abort is not None:
                return self._aborted_before_motion(started_wall, details)
            laps.lap("place")
            await self._settle_actively(pose, details)
            laps.lap("active_settle")
            # While the liquid settles: the learning loop's re-plan, if any, then the trial's IK.
            settling = asyncio.create_task(wait_until_settled(
                item.policy.settle, monitor=ctx.settle_monitor, model=ctx.model,
                last_motion_end_ns=ctx.last_motion_end_ns))
            try:
                if self.revision is not None:
                    placement = await self._revised(pose, details)
                planning = asyncio.create_task(ctx.robot.plan(placement.recipe, pose))
                try:
                    settle = await settling
                finally:
                    if not planning.done():
                        settled_ns = time.monotonic_ns()
                        await asyncio.wait([planning])
                        details["planning_wait_s"] = (time.monotonic_ns() - settled_ns) / 1e9
            finally:
                if not settling.done():  # the re-plan failed: stop waiting for the liquid
                    settling.cancel()
                    await asyncio.gather(settling, return_exceptions=True)
            plan = planning.result()
            details["settle"] = _settle_detail(settle)
            laps.lap("settle")
        except PlacementError as exc:
            # The recipe does not fit the workspace: no retry can change that, and the station
            # is fine, so the campaign carries on with its next trial.
            return self._failed_before_motion(started_wall, details, exc, retry=False)
        except KawasakiError as exc:
            return self._failed_before_motion(started_wall, details, exc, fault=exc)
        except LearningError as exc:
            return self._failed_before_motion(started_wall, details, exc, retry=False, fault=exc)
        if self._abort is not None:
            return self._aborted_before_motion(started_wall, details)
        return await self._record(placement.recipe, pose, plan, started_wall, details, laps)

    async def _settle_actively(self, pose: Pose, details: dict[str, Any]) -> None:
        """Damp the liquid with a short move back to `pose`, when active settling is on and the
        camera's estimate allows it (`labd.scheduler.active_settle`); the wait still follows."""
        ctx, rule = self.ctx, self.item.policy.settle
        if (ctx.settle_monitor is None or ctx.last_motion_end_ns is None
                or not active_settle.enabled(rule, simulated=ctx.simulated, has_camera=True)):
            return
        outcome = await active_settle.settle_actively(
            rule, monitor=ctx.settle_monitor, model=ctx.model, limits=ctx.limits,
            robot=ctx.robot, pose=pose, last_motion_end_ns=ctx.last_motion_end_ns,
            lead=ctx.settle_lead, flask=ctx.flask, motion=ctx.last_trial_motion,
            actuation_delay_s=ctx.actuation_delay_s)
        ctx.last_trial_motion = None
        if outcome.damped:
            ctx.last_motion_end_ns = time.monotonic_ns()
        details["active_settling"] = outcome.detail()

    async def _revised(self, pose: Pose, details: dict[str, Any]) -> Placement:
        """The learning loop's re-plan for this trial (it ran while the liquid settled), placed
        where the arm is; the same motion's placement, so it needs no reposition."""
        assert self.revision is not None
        waiting = time.perf_counter()
        recipe = await self.revision
        details["learn_revision_wait_s"] = time.perf_counter() - waiting
        placement = place(recipe, self.ctx.geometry.position_of(pose), self.ctx.workspace,
                          alternate=self.item.policy.alternate)
        if placement.reposition_to is not None:
            raise PlacementError(f"the re-planned recipe {recipe.name!r} does not start here")
        details["revised_to"] = recipe.name
        return placement

    async def _reposition(self, pose: Pose, placement: Placement,
                          details: dict[str, Any]) -> Pose:
        ctx = self.ctx
        distance = placement.reposition_to - ctx.geometry.position_of(pose)  # type: ignore[operator]
        recipe = reposition_recipe(distance, ctx.model, ctx.reposition, ctx.limits)
        details.update(repositioned_to_m=placement.reposition_to, reposition_s=recipe.duration)
        ctx.publish("trial.progress", {"item_id": self.item.item_id, "phase": "reposition",
                                       "distance_m": distance})
        log.info("trial.reposition", distance_m=distance, duration_s=recipe.duration)
        self._run = ctx.robot.run(recipe, pose)
        result = await self._run.wait()
        self._run = None
        ctx.last_motion_end_ns = time.monotonic_ns()
        if not result.completed:
            raise KawasakiError(f"reposition move stopped: {result.reason}")
        return await ctx.robot.pose()

    def _failed_before_motion(self, started_wall: float, details: dict[str, Any],
                              error: Exception, *, retry: bool = True,
                              fault: Exception | None = None) -> TrialOutcome:
        return TrialOutcome(TrialResult(status="failed", started_at=started_wall,
                                        finished_at=time.time(), error=str(error),
                                        details=details), retry=retry, fault=fault)

    def _aborted_before_motion(self, started_wall: float,
                               details: dict[str, Any]) -> TrialOutcome:
        assert self._abort is not None
        return TrialOutcome(TrialResult(status="aborted", started_at=started_wall,
                                        finished_at=time.time(), error=self._abort.reason,
                                        details=details), requeue=self._abort.requeue)

    async def _record(self, recipe: Recipe, start_pose: Pose, plan: StreamPlan,
                      started_wall: float, details: dict[str, Any],
                      laps: _Laps) -> TrialOutcome:
        ctx, item = self.ctx, self.item
        try:
            recording = ctx.recorder.open_trial(
                item.campaign, item.item_id, recipe.file_stem, recipe_json=recipe.to_json(),
                config=ctx.config_snapshot, calibration=ctx.calibration,
                models=({ctx.learned.name: ctx.learned.metadata()} if ctx.learned else None))
        except ValueError as exc:  # a name or metadata no file can take: the same every time
            error = ValueError(f"cannot record the trial: {exc}")
            return self._failed_before_motion(started_wall, details, error, retry=False)
        capture = TrialCapture(recording, FrameSelector(ctx.images, ctx.vision_roi_offset),
                               pump=ctx.pump)
        if ctx.pump is not None:
            ctx.pump.attach(capture)
        recording.event(time.monotonic_ns(), "started", item_id=item.item_id,
                        recipe=recipe.name, attempt=item.attempt, mirrored=details["mirrored"])
        ctx.publish("trial.started", {"item_id": item.item_id, "campaign": item.campaign,
                                      "recipe": recipe.name, "duration_s": recipe.duration,
                                      "attempt": item.attempt})
        fault: Exception | None = None
        result: RunResult | None = None
        camera_faults = ctx.pump.faults if ctx.pump is not None else 0
        laps.lap("open")
        try:
            result = await self._stream(recipe, start_pose, plan, recording)
            fault = result.fault
        except KawasakiError as exc:
            fault = exc
        laps.lap("motion")
        motion_end = time.monotonic_ns()
        ctx.last_motion_end_ns = motion_end
        ctx.last_trial_motion = None
        if result is not None and result.completed and result.send_times_ns.size:
            ctx.last_trial_motion = active_settle.MotionRecord(
                np.asarray(recipe.a), recipe.dt, int(result.send_times_ns[0]), motion_end)
        aborted = self._abort is not None
        if fault is None and not aborted:
            recording.event(motion_end, "motion_done", samples=recipe.n_samples)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(recipe.settle_s):
                    await self._tail.wait()
        else:
            why = self._abort.reason if self._abort is not None else str(fault)
            recording.event(motion_end, "aborted", reason=why)
        if ctx.pump is not None:
            # The frames exposed up to now may still be on their way (a late producer's buffers,
            # the vision's queue): the window's last ones would otherwise be a hole at its end.
            caught_up = await ctx.pump.caught_up(time.monotonic_ns(), FRAMES_CATCH_UP_S)
            ctx.pump.detach(capture)
            details["camera"] = {**capture.camera.summary(), "caught_up": caught_up}
            log.info("trial.camera", item_id=item.item_id, frames=capture.frames,
                     **details["camera"])
            if fault is None and not aborted and ctx.pump.faults > camera_faults:
                # The motion ran to its end, but the measurement has a hole: fail the trial
                # (the retry policy may run it again) and let the campaign pause on it.
                fault = CameraError(f"{ctx.pump.last_fault}; the trial's frames are incomplete")
                recording.event(time.monotonic_ns(), "fault", reason=str(fault))

        status: TrialStatus = ("aborted" if self._abort is not None
                               else "failed" if fault is not None else "done")
        error = (self._abort.reason if self._abort is not None
                 else str(fault) if fault is not None else None)
        laps.lap("tail")
        recording.event(time.monotonic_ns(), "finished", status=status)
        trial = self._score(recipe, result, capture, recording, details, status=status,
                            started_at=started_wall, error=error)
        laps.lap("score")
        try:
            path = await asyncio.wrap_future(
                recording.finish(trial.model_dump(mode="json"), status))
        except RecorderError as exc:
            # The disk failed the file (full, I/O error): the trial fails, the daemon goes on,
            # and the campaign pauses, since the next trial would meet the same disk.
            path = await salvage(recording.part_path)
            fault = DiskError(disk_failure_reason(exc))
            trial = trial.model_copy(update={"status": "failed", "error": str(fault)})
            log.error("trial.recording_failed", error=str(exc), kept=str(path))
        laps.lap("close")
        trial = trial.model_copy(update={"file_path": str(path), "details": {
            **trial.details, "phases_s": dict(laps.phases)}})
        aborted = self._abort if trial.status == "aborted" else None
        outcome = TrialOutcome(
            trial, requeue=aborted is not None and aborted.requeue,
            fault=fault if self._abort is None or trial.status == "failed" else None)
        with contextlib.suppress(KawasakiError):
            outcome.end_position_m = ctx.geometry.position_of(await ctx.robot.pose())
        ctx.publish("trial.finished", {"item_id": item.item_id, "status": trial.status,
                                       "file": str(path), **_public(trial)})
        return outcome

    async def _stream(self, recipe: Recipe, start_pose: Pose, plan: StreamPlan,
                      recording: TrialRecording) -> RunResult:
        ctx = self.ctx
        s, v, a = recipe.arrays
        self._trace = MotionTrace(start_m=ctx.geometry.along(start_pose), cycle_s=recipe.dt)
        self._run = ctx.robot.run(recipe, start_pose, plan)
        if self._abort is not None:
            self._run.abort()
        try:
            async with self._run as run:
                async for fb in run:
                    self._log_cycle(fb, s, v, a, recording)
                    if fb.sent % PROGRESS_EVERY == 0:
                        ctx.publish("trial.progress", {
                            "item_id": self.item.item_id, "phase": "motion",
                            "fraction": fb.sent / recipe.n_samples})
            assert run.result is not None
            return run.result
        finally:
            self._run = None

    def _log_cycle(self, fb: Feedback, s: NDArray[np.float64], v: NDArray[np.float64],
                   a: NDArray[np.float64], recording: TrialRecording) -> None:
        # the sample the driver sent in this cycle (at most one), as it reports it
        if fb.index is not None and fb.target is not None:
            i = fb.index
            recording.setpoint(fb.t_ns, topics.Setpoint(
                seq=fb.seq, s=float(s[i]), v=float(v[i]), a=float(a[i]),
                pose=_pose_message(fb.target)))
            self._trace.command(fb.t_ns, float(s[i]))
        self._trace.feedback(fb.t_ns, self.ctx.geometry.along(fb.actual_pose))
        recording.feedback(fb.t_ns, topics.Feedback(
            pose=_pose_message(fb.actual_pose), buffer_length=fb.buffer_length,
            rtc_switch=fb.rtc_switch, error_code=fb.error_code,
            seq=fb.seq if fb.seq >= 0 else None))

    def _score(self, recipe: Recipe, result: RunResult | None, capture: TrialCapture,
               recording: TrialRecording, details: dict[str, Any], *, status: TrialStatus,
               started_at: float, error: str | None) -> TrialResult:
        """The trial's result row: how it ended (given), its measurements and metrics."""
        ctx = self.ctx
        sent = result.samples_sent if result is not None else 0
        _, _, a = recipe.arrays
        # The prediction starts where the arm starts moving, `actuation.delay_s` after the
        # cycle that sent the first setpoint, not when it was sent.
        actuation = self._trace.actuation(ctx.actuation_delay_s)
        details["actuation"] = actuation.detail()
        first_ns = self._trace.first_command_ns
        start_ns = (time.monotonic_ns() if first_ns is None
                    else first_ns + round(actuation.delay_s * 1e9))
        commanded = a[:max(sent, 1)]
        prediction = predict(ctx.model, commanded, recipe.dt, start_ns, recipe.settle_s)
        series = {"analytic": prediction.eta_m.tolist()}
        learned = None
        if ctx.learned is not None:
            learned = predict(ctx.learned, commanded, recipe.dt, start_ns, recipe.settle_s)
            series[ctx.learned.name] = learned.eta_m.tolist()
        for k, t in enumerate(prediction.times_ns.tolist()):
            recording.model_eta(t, topics.ModelEta(**{name: v[k] for name, v in series.items()}))
        times, measured = capture.measured()
        if self.item.policy.learn is not None:
            details.update(learning_measurement(prediction.times_ns, times, measured))
        metrics = trial_metrics(prediction, times, measured)
        if learned is not None and ctx.learned is not None:
            # A learned model's figures ride in `metrics` under its name (labd.journal.results).
            learned_metrics = trial_metrics(learned, times, measured)
            if learned_metrics is not None:
                metrics = {**(metrics or {}), ctx.learned.name: learned_metrics}
            details["peak_eta_learned_m"] = learned.peak_m
        details.update(frames=capture.frames, frames_ok=len(capture.eta_m),
                       incomplete_frames=capture.incomplete, samples_sent=sent,
                       samples_total=recipe.n_samples)
        if capture.truth_m:
            truth_t = np.asarray(capture.truth_times_ns)
            ok = np.isin(truth_t, times)
            if ok.any():
                vision_error = measured - np.asarray(capture.truth_m)[ok]
                details["vision_error_rms_m"] = float(np.sqrt(np.mean(vision_error**2)))
        timing = result.timing if result is not None else None
        if timing is not None:
            details["stream"] = {"cycles": timing.cycles, "p50_s": timing.period_error_p50,
                                 "p99_s": timing.period_error_p99,
                                 "max_s": timing.period_error_max,
                                 "missed_cycles": timing.missed_cycles}
        details["recorder"] = {"dropped": recording.stats().messages_dropped}
        return TrialResult(
            status=status, started_at=started_at, finished_at=time.time(), error=error,
            peak_eta_measured_m=float(np.max(np.abs(measured))) if measured.size else None,
            peak_eta_predicted_m=prediction.peak_m, metrics=metrics or {},
            frame_drops=capture.drops,
            stream_jitter_p99_s=timing.period_error_p99 if timing is not None else None,
            details=details)


def _pose_message(pose: Pose) -> topics.PoseXyzoat:
    x, y, z, o, a, t = pose.to_xyzoat_mm_deg()
    return topics.PoseXyzoat(x_mm=x, y_mm=y, z_mm=z, o_deg=o, a_deg=a, t_deg=t)


def _settle_detail(outcome: SettleOutcome) -> dict[str, Any]:
    return {"mode": outcome.mode, "waited_s": outcome.waited_s, "timed_out": outcome.timed_out,
            "eta_at_start_m": outcome.last_abs_eta_m}


def _public(trial: TrialResult) -> dict[str, Any]:
    """The result's fields that go out with the `trial.finished` event."""
    return trial.model_dump(mode="json", include={
        "peak_eta_measured_m", "peak_eta_predicted_m", "metrics", "frame_drops",
        "stream_jitter_p99_s", "error"})
