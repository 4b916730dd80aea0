"""`Robot`: the async facade the scheduler uses, over the command channel and KRNX.

    async with Robot.for_emulator(emulator) as robot:  # or Robot(CommandClient(…), CtypesKrnx(…))
        await robot.home()
        async with robot.run(recipe, start_pose=await robot.pose()) as trial:
            async for feedback in trial:                 # one Feedback per 4 ms cycle
                ...
        trial.result                                     # RunResult: completed / aborted + why

Problems found before anything moves (a recipe over the limits, E-stop, an error, the robot not
at the start pose) raise typed exceptions. A fault during the stream ends the iteration and is
in `trial.result.fault`; the robot program is held.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import threading
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Self

import numpy as np
import structlog
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from drivers.kawasaki.command_client import Backoff, CommandClient, ControllerStatus
from drivers.kawasaki.faults import (
    KawasakiError,
    NotReadyError,
    PoseMismatchError,
    StreamFault,
)
from drivers.kawasaki.krnx import KrnxApi, RtcInfo
from drivers.kawasaki.planning import StreamPlan, check_recipe, unit_axis
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.rt_process import ProcessKrnx
from drivers.kawasaki.startup import ControllerCheck, check_controller, restore
from drivers.kawasaki.streamer import Feedback, StepLimits, StreamResult, StreamStatus
from drivers.kawasaki.streaming import Streaming, streaming_for
from drivers.kawasaki.timing import TimingStats
from plans.recipe import Limits, Recipe

if TYPE_CHECKING:
    from drivers.kawasaki.emulator import Emulator

log = structlog.get_logger(__name__)

ALL_ARM_AXES = 0b111111
RTC_BASE_TOLERANCE = 1e-3  # rad between the planned base joints and those at RTC start


class RobotConfig(BaseModel):
    """How the driver runs trials. Lengths in m, angles in rad, times in s."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    axis: tuple[float, float, float] = Field(default=(0.0, 1.0, 0.0),
                                             description="unit motion axis, base frame")
    buffer_depth: int = Field(default=1, ge=1, le=16, description="RTC FIFO depth (samples)")
    joint_step_limit: float = Field(default=0.02, gt=0, le=0.5,
                                    description="largest joint change per cycle (rad)")
    cartesian_step_limit: float = Field(default=0.010, gt=0, le=0.1,
                                        description="largest tool move per cycle (m)")
    pose_tolerance: float = Field(default=1e-3, gt=0, le=0.05,
                                  description="allowed distance from the start pose (m)")
    orientation_tolerance: float = Field(default=0.01, gt=0, le=0.5,
                                         description="allowed orientation error (rad)")
    rtc_switch_timeout: float = Field(default=5.0, gt=0, le=60,
                                      description="wait for RTC_SW after RTC START (s)")
    home_timeout: float = Field(default=60.0, gt=0, le=600, description="HOME motion (s)")
    robot: int = Field(default=0, ge=0, le=7, description="KRNX robot number")
    robot_model: str = Field(default="MC004N", min_length=1, max_length=15,
                             description="krnx_GetRobotName must start with this")
    limits: Limits = Limits()

    def step_limits(self) -> StepLimits:
        return StepLimits(joint=self.joint_step_limit, cartesian=self.cartesian_step_limit)


@dataclass(frozen=True)
class RobotStatus:
    controller: ControllerStatus
    pose: Pose


@dataclass(frozen=True)
class RunResult:
    """How a trial's stream ended. Times in s, send times in monotonic ns."""

    status: StreamStatus
    fault: StreamFault | None
    samples_sent: int
    samples_total: int
    timing: TimingStats
    send_times_ns: NDArray[np.int64]
    seqs: NDArray[np.int64]
    start_pose: Pose
    end_pose: Pose | None

    @property
    def completed(self) -> bool:
        return self.status is StreamStatus.COMPLETED

    @property
    def reason(self) -> str | None:
        return None if self.fault is None else str(self.fault)


class Robot:
    def __init__(self, command: CommandClient, krnx: KrnxApi,
                 config: RobotConfig | None = None) -> None:
        self.command = command
        self.krnx = krnx
        self.streaming: Streaming = streaming_for(krnx)
        self.config = config or RobotConfig()
        unit_axis(self.config.axis)
        self.controller: ControllerCheck | None = None  # set by connect()

    @classmethod
    def for_emulator(cls, emulator: Emulator, config: RobotConfig | None = None, *,
                     rt_process: bool = False) -> Robot:
        """A robot wired to an in-process `Emulator`'s loopback ports; with `rt_process`, the
        KRNX client and the streamer run in a child process (`ProcessKrnx`)."""
        from drivers.kawasaki.emulator_client import EmulatorKrnx

        command = CommandClient(*emulator.command_address,
                                backoff=Backoff(initial=0.02, maximum=0.5))
        host, port = emulator.rtc_address
        krnx: KrnxApi = (ProcessKrnx(functools.partial(EmulatorKrnx, host, port)) if rt_process
                         else EmulatorKrnx(host, port))
        return cls(command, krnx, config)

    async def __aenter__(self) -> Self:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def connect(self) -> None:
        """Connect both channels, then check the arm (startup.check_controller)."""
        await self.command.connect()
        await asyncio.to_thread(self.krnx.open)
        self.controller = await asyncio.to_thread(
            check_controller, self.krnx, self.config.robot, self.config.robot_model)

    async def close(self) -> None:
        await self.command.close()
        try:
            if self.controller is not None:
                await asyncio.to_thread(restore, self.krnx, self.controller)
                self.controller = None
        except KawasakiError as exc:  # the link may be the reason for closing
            log.warning("kawasaki.close.restore_failed", error=str(exc))
        finally:
            await asyncio.to_thread(self.krnx.close)

    async def status(self) -> RobotStatus:
        return RobotStatus(await self.command.status(), await self.pose())

    async def pose(self) -> Pose:
        """The actual tool pose, from the RT cyclic data."""
        motion = await asyncio.to_thread(self.krnx.get_cur_motion_data_ex, self.config.robot)
        return Pose.from_krnx(motion.xyzoat)

    async def reset(self) -> None:
        """Clear a controller error and end any robot program (the arm stays where it is)."""
        status = await self.command.status()
        if status.error_code:
            await self.command.ereset()
        await self.command.reset()
        await asyncio.to_thread(self.krnx.old_comp_clear, self.config.robot)

    async def home(self) -> None:
        """Move to the home pose (AS `HOME` → `JMOVE #home`) and wait until it is there."""
        await self._require_ready("home")
        await self.command.home()
        try:
            async with asyncio.timeout(self.config.home_timeout):
                while (status := await self.command.status()).busy:
                    await asyncio.sleep(0.05)
        except TimeoutError:
            await self.command.hold()
            raise NotReadyError(f"HOME did not finish within {self.config.home_timeout} s;"
                                " the robot was held") from None
        if status.error_code or status.held:
            raise NotReadyError(f"HOME stopped: {'; '.join(status.problems())}")

    def run(self, recipe: Recipe, start_pose: Pose, plan: StreamPlan | None = None) -> TrialRun:
        """Stream `recipe` from `start_pose`; iterate the result for feedback (see TrialRun).

        `plan`, from `plan()`, saves the IK at the start; it is used only if the arm is still
        where the plan was made for, else the trial plans afresh."""
        return TrialRun(self, recipe, start_pose, plan)

    async def plan(self, recipe: Recipe, start_pose: Pose) -> StreamPlan:
        """The trial's joint targets (IK through the controller), from the arm at rest now.

        IK takes one KRNX call per sample, so a scheduler calls this while the liquid settles."""
        check_recipe(recipe, self.config.limits)
        motion = await asyncio.to_thread(self.krnx.get_cur_motion_data_ex, self.config.robot)
        return await self._plan(recipe, start_pose, motion.ang_ref)

    async def _plan(self, recipe: Recipe, start_pose: Pose,
                    base: Sequence[float]) -> StreamPlan:
        config = self.config
        return await asyncio.to_thread(self.streaming.plan, recipe, start_pose, config.axis,
                                       base, config.robot)

    async def _require_ready(self, what: str) -> ControllerStatus:
        status = await self.command.status()
        if problems := status.problems():
            raise NotReadyError(f"cannot {what}: " + "; ".join(problems))
        return status


def _plan_fits(plan: StreamPlan, recipe: Recipe, start_pose: Pose,
               base: Sequence[float]) -> bool:
    """Whether a plan made earlier is the one this trial would make now."""
    return (plan.n_samples == recipe.n_samples
            and np.array_equal(plan.s, np.asarray(recipe.s))
            and plan.start_pose.distance_to(start_pose) < 1e-9
            and plan.start_pose.orientation_error(start_pose) < 1e-9
            and np.allclose(plan.base_joints, np.asarray(base, dtype=float), rtol=0, atol=1e-9))


class TrialRun:
    """One trial's stream. `async for feedback in trial` (or `async with` for cleanup on break);
    afterwards `trial.result` holds the RunResult. `abort()` stops it at the next cycle."""

    def __init__(self, robot: Robot, recipe: Recipe, start_pose: Pose,
                 plan: StreamPlan | None = None) -> None:
        self.robot, self.recipe, self.start_pose = robot, recipe, start_pose
        self._plan = plan
        robot.streaming.new_stream()  # from here on an abort() holds, even before the stream
        self.result: RunResult | None = None
        self._generator = self._generate()

    def __aiter__(self) -> AsyncIterator[Feedback]:
        return self

    async def __anext__(self) -> Feedback:
        return await self._generator.__anext__()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        """Abort if still streaming, and wait until the robot is held."""
        self.abort()
        await self._generator.aclose()

    def abort(self) -> None:
        self.robot.streaming.stop_stream()

    async def wait(self) -> RunResult:
        """Run to the end, discarding the feedback, and return the result."""
        async for _ in self:
            pass
        assert self.result is not None
        return self.result

    async def _generate(self) -> AsyncIterator[Feedback]:
        robot, config = self.robot, self.robot.config
        krnx, command, number = robot.krnx, robot.command, config.robot
        check_recipe(self.recipe, config.limits)
        status = await robot._require_ready("start a trial")
        if status.rtc or status.program != "-":
            raise NotReadyError(f"robot program {status.program} is running (RTC {status.rtc});"
                                " send RESET first")
        motion = await asyncio.to_thread(krnx.get_cur_motion_data_ex, number)
        self._check_start_pose(Pose.from_krnx(motion.xyzoat))
        base = motion.ang_ref
        plan = self._plan
        if plan is None or not _plan_fits(plan, self.recipe, self.start_pose, base):
            plan = await robot._plan(self.recipe, self.start_pose, base)
        await asyncio.to_thread(self._prepare_rtc)
        await command.rtc_start()
        thread: threading.Thread | None = None
        try:
            await self._wait_for_rtc_switch()
            await self._check_rtc_base(base)
            loop = asyncio.get_running_loop()
            queue: asyncio.Queue[Feedback | StreamResult | BaseException] = asyncio.Queue()
            thread = threading.Thread(target=self._stream_worker, args=(plan, loop, queue),
                                      name="kawasaki-rt", daemon=True)
            thread.start()
            while isinstance(item := await queue.get(), Feedback):
                yield item
            if isinstance(item, BaseException):
                raise item
            stream = item
        except BaseException:  # the consumer broke off, was cancelled, or the relay failed
            self.abort()
            if thread is not None:
                await asyncio.to_thread(thread.join, 1.0)
            await self._hold()
            raise
        if stream.status is StreamStatus.COMPLETED:
            try:
                await command.rtc_stop()
            except KawasakiError as exc:  # the motion is done; make sure the program stops
                log.warning("kawasaki.trial.rtc_stop_failed", error=str(exc))
                await self._hold()
        else:
            log.warning("kawasaki.trial.aborted", recipe=self.recipe.name, reason=stream.reason)
            await self._hold()
        end_pose = None
        with contextlib.suppress(KawasakiError):
            end_pose = await robot.pose()
        self.result = RunResult(status=stream.status, fault=stream.fault,
                                samples_sent=stream.samples_sent, samples_total=plan.n_samples,
                                timing=stream.timing, send_times_ns=stream.send_times_ns,
                                seqs=stream.seqs, start_pose=self.start_pose, end_pose=end_pose)

    def _stream_worker(self, plan: StreamPlan, loop: asyncio.AbstractEventLoop,
                       queue: asyncio.Queue[Feedback | StreamResult | BaseException]) -> None:
        """The RT stream (`Robot.streaming`: in this thread, or in the RT process)."""
        config = self.robot.config

        def post(item: Feedback | StreamResult | BaseException) -> None:
            loop.call_soon_threadsafe(queue.put_nowait, item)

        try:
            post(self.robot.streaming.stream(plan, on_feedback=post, depth=config.buffer_depth,
                                             step_limits=config.step_limits(),
                                             robot=config.robot))
        except BaseException as exc:  # relayed to the consumer, raised there
            post(exc)

    def _check_start_pose(self, actual: Pose) -> None:
        config = self.robot.config
        distance = actual.distance_to(self.start_pose)
        angle = actual.orientation_error(self.start_pose)
        if distance > config.pose_tolerance or angle > config.orientation_tolerance:
            raise PoseMismatchError(
                f"the robot is {distance * 1e3:.2f} mm / {angle:.4f} rad from the trial's start"
                f" pose (tolerance {config.pose_tolerance * 1e3:g} mm /"
                f" {config.orientation_tolerance:g} rad): reposition it first")

    async def _check_rtc_base(self, planned: Sequence[float]) -> None:
        """Compensation is relative to the joints at RTC_SW ON: they must be the planned ones."""
        motion = await asyncio.to_thread(self.robot.krnx.get_cur_motion_data_ex,
                                         self.robot.config.robot)
        drift = max(abs(a - b) for a, b in zip(motion.ang_ref, planned, strict=False))
        if drift > RTC_BASE_TOLERANCE:
            raise PoseMismatchError(f"the arm moved by {drift:.4f} rad between planning and RTC"
                                    " start; nothing was sent (repeat the trial)")

    def _prepare_rtc(self) -> None:
        config, krnx = self.robot.config, self.robot.krnx
        cycle_ms = round(self.recipe.dt * 1000)
        krnx.set_rtc_info(RtcInfo(cycle_ms=cycle_ms, buffer=config.buffer_depth, interpolation=1))
        krnx.set_rtc_comp_mask(config.robot, ALL_ARM_AXES)
        krnx.old_comp_clear(config.robot)

    async def _wait_for_rtc_switch(self) -> None:
        config, krnx = self.robot.config, self.robot.krnx
        try:
            async with asyncio.timeout(config.rtc_switch_timeout):
                while not await asyncio.to_thread(krnx.get_rtc_switch, config.robot):
                    await asyncio.sleep(0.004)
        except TimeoutError:
            raise NotReadyError(f"RTC_SW did not come on within {config.rtc_switch_timeout} s"
                                " after RTC START: is rb_rtc1 loaded?") from None

    async def _hold(self) -> None:
        """Hold the robot program: through KRNX first (fast), else the command channel."""
        number = self.robot.config.robot
        try:
            await asyncio.to_thread(self.robot.krnx.hold, number)
            return
        except KawasakiError as exc:
            log.warning("kawasaki.trial.krnx_hold_failed", error=str(exc))
        with contextlib.suppress(KawasakiError):
            await self.robot.command.hold()
