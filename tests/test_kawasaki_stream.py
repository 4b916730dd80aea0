"""The RT stream over real loopback sockets against the emulator: tracking, faults, limits, seq."""

from __future__ import annotations

import asyncio
import functools
import socket
import time
from collections.abc import AsyncIterator, Iterator

import numpy as np
import pytest

from drivers.kawasaki.emulator import Emulator, EmulatorConfig, EmulatorError
from drivers.kawasaki.emulator_client import EmulatorKrnx
from drivers.kawasaki.faults import (
    KinematicsError,
    KrnxError,
    LinkLostError,
    NotReadyError,
    PoseMismatchError,
    RecipeRejectedError,
    RtcSwitchOffError,
    StepLimitError,
)
from drivers.kawasaki.kinematics import HOME_JOINTS, Arm
from drivers.kawasaki.krnx import KrnxApi, PathIkError, RtcInfo
from drivers.kawasaki.krnx_codes import DRIVER_CYCLIC_KIND, CyclicKind, KrnxCode
from drivers.kawasaki.planning import plan_stream
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.robot import Robot, RobotConfig
from drivers.kawasaki.rt_process import ProcessKrnx
from drivers.kawasaki.streamer import Feedback, StepLimits, Streamer, StreamStatus
from plans.recipe import Limits
from tests.kawasaki_helpers import cycloid, joint_plan

AXIS = np.array([0.0, 1.0, 0.0])


@pytest.fixture
def emulator() -> Iterator[Emulator]:
    with Emulator(EmulatorConfig(drift_ppm=100)) as emu:
        yield emu


@pytest.fixture
async def robot(emulator: Emulator) -> AsyncIterator[Robot]:
    async with Robot.for_emulator(emulator) as r:
        yield r


@pytest.fixture
def krnx(emulator: Emulator) -> Iterator[EmulatorKrnx]:
    k = EmulatorKrnx(*emulator.rtc_address)
    k.open()
    yield k
    k.close()


def start_rtc(krnx: EmulatorKrnx) -> np.ndarray:
    """The activation sequence of the KRNX driver; returns the joints RTC is relative to."""
    krnx.set_rtc_info(RtcInfo(cycle_ms=4, buffer=1, interpolation=1))
    krnx.set_rtc_comp_mask(0, 0b111111)
    krnx.old_comp_clear(0)
    krnx.execute(0, "rb_rtc1")
    deadline = time.monotonic() + 2
    while not krnx.get_rtc_switch(0):
        assert time.monotonic() < deadline, "RTC switch never came on"
        time.sleep(0.002)
    return np.array(krnx.get_cur_motion_data_ex(0).ang_ref)


async def test_full_recipe_is_streamed_and_tracked(robot: Robot, emulator: Emulator) -> None:
    recipe = cycloid(0.05, 0.4)
    start = await robot.pose()
    motion: list[tuple[int, Pose]] = []
    emulator.add_motion_listener(lambda t_ns, pose: motion.append((t_ns, pose)))
    feedback: list[Feedback] = []
    async with robot.run(recipe, start) as trial:
        async for fb in trial:
            feedback.append(fb)
    result = trial.result
    assert result is not None and result.completed and result.fault is None
    assert result.samples_sent == result.samples_total == recipe.n_samples
    assert list(result.seqs) == list(range(recipe.n_samples))
    received = emulator.received_samples()
    assert [r.seq for r in received] == list(result.seqs)
    assert np.all(np.diff(result.send_times_ns) > 0)
    assert emulator.rtc_start_pose().distance_to(start) < 1e-6
    # the commanded end is start + D·axis; the servo has converged onto it (tracking lag ≪ 1 s)
    target = start.translated(0.05 * AXIS)
    emulator.model.servo.position[:] = emulator.model.commanded  # not timing: settle instantly
    assert Pose.from_krnx(emulator.model.arm.forward(emulator.model.commanded).to_krnx()) \
        .distance_to(target) < 1e-5
    assert not emulator.model.rtc_switch  # RTC STOP after completion
    # tracking: the servo's actual positions move monotonically along +y and lag the targets
    ys = np.array([p.y for _, p in motion])
    assert ys.max() <= start.y + 0.05 + 1e-4 and np.all(np.diff(ys) >= -1e-6)
    assert feedback[-1].sent == recipe.n_samples


async def test_recipe_is_refused_before_anything_moves(robot: Robot, emulator: Emulator) -> None:
    recipe = cycloid(0.05, 0.4)
    strict = robot.config.model_copy(update={"limits": Limits(a_max=1.0)})
    robot.config = strict
    with pytest.raises(RecipeRejectedError, match="a_max = 1"):
        async for _ in robot.run(recipe, await robot.pose()):
            pass
    assert emulator.received_samples() == [] and not emulator.model.rtc_switch


async def test_start_pose_mismatch_is_refused(robot: Robot, emulator: Emulator) -> None:
    elsewhere = (await robot.pose()).translated([0.0, 0.0, 0.01])
    with pytest.raises(PoseMismatchError, match=r"10\.00 mm"):
        await robot.run(cycloid(0.05, 0.4), elsewhere).wait()
    assert emulator.received_samples() == []


async def test_estop_refuses_a_trial_with_an_instruction(robot: Robot,
                                                         emulator: Emulator) -> None:
    emulator.press_estop()
    with pytest.raises(NotReadyError, match="release the emergency stop"):
        await robot.run(cycloid(0.05, 0.4), await robot.pose()).wait()


async def test_link_drop_mid_motion_stops_the_stream(robot: Robot, emulator: Emulator) -> None:
    recipe = cycloid(0.05, 0.6)
    async with robot.run(recipe, await robot.pose()) as trial:
        async for fb in trial:
            if fb.sent >= 40 and not emulator.rtc_server.link_drops:  # type: ignore[union-attr]
                emulator.drop_link()
    result = trial.result
    assert result is not None and result.status is StreamStatus.ABORTED
    assert isinstance(result.fault, LinkLostError) and "nothing more was sent" in result.reason
    dropped_at = emulator.rtc_server.link_drops[0]  # type: ignore[union-attr]
    received = emulator.received_samples()
    assert all(r.t_ns <= dropped_at for r in received)
    # at most the sample of the cycle in progress was sent after the drop
    assert int(np.sum(result.send_times_ns > dropped_at)) <= robot.config.buffer_depth
    assert 40 <= result.samples_sent < recipe.n_samples


async def test_estop_then_rtc_switch_drop_then_abort(robot: Robot, emulator: Emulator) -> None:
    recipe = cycloid(0.05, 0.6)
    async with robot.run(recipe, await robot.pose()) as trial:
        async for fb in trial:
            if fb.sent >= 40 and not emulator.model.estop:
                emulator.press_estop()
                pressed_at = time.monotonic_ns()
    result = trial.result
    assert result is not None and not result.completed
    assert isinstance(result.fault, RtcSwitchOffError)
    assert result.fault.error_code == EmulatorError.EMERGENCY_STOP
    assert "6100" in result.reason
    assert int(np.sum(result.send_times_ns > pressed_at)) <= robot.config.buffer_depth
    status = await robot.command.status()
    assert status.estop and not status.rtc and status.held


async def test_controller_error_mid_motion_aborts(robot: Robot, emulator: Emulator) -> None:
    def error_at_sample_20(t_ns: int, pose: Pose) -> None:
        # in the controller's own cycle, not when the feedback reaches a loaded event loop
        motion = emulator.latest_motion()
        if motion is not None and motion.last_seq >= 20 and not emulator.model.error_code:
            emulator.inject_error(4321)

    emulator.add_motion_listener(error_at_sample_20)
    async with robot.run(cycloid(0.05, 0.6), await robot.pose()) as trial:
        async for _ in trial:
            pass
    emulator.remove_motion_listener(error_at_sample_20)
    assert trial.result is not None and isinstance(trial.result.fault, RtcSwitchOffError)
    assert trial.result.fault.error_code == 4321
    await robot.reset()
    assert (await robot.command.status()).error_code == 0


async def test_stalled_controller_is_a_link_fault(robot: Robot, emulator: Emulator) -> None:
    # long enough to outlast the client's patience with silent cyclic data (STALE_AFTER_S)
    async with robot.run(cycloid(0.05, 2.0), await robot.pose()) as trial:
        async for fb in trial:
            if fb.sent >= 20 and not emulator._stalled.is_set():
                emulator.stall()
    emulator.stall(False)
    assert trial.result is not None and isinstance(trial.result.fault, LinkLostError)
    assert "KRNX_E_RT_TIMEOUT" in trial.result.reason


def test_out_of_limit_step_is_refused_before_it_is_sent(krnx: EmulatorKrnx,
                                                        emulator: Emulator) -> None:
    base = start_rtc(krnx)
    comps = np.zeros((30, 6))
    comps[:, 0] = np.arange(30) * 0.001  # 1 mrad per cycle on J1 …
    comps[20:, 0] += 0.05  # … then a 50 mrad jump at sample 20
    result = Streamer(krnx, joint_plan(base, comps)).run()
    assert isinstance(result.fault, StepLimitError) and result.fault.index == 20
    assert "JT1" in str(result.fault) and "was not sent" in str(result.fault)
    received = emulator.received_samples()
    assert [r.seq for r in received] == list(range(20))
    assert received[-1].comp[0] == pytest.approx(comps[19, 0], abs=1e-7)


def test_cartesian_step_limit_is_checked_too(krnx: EmulatorKrnx, emulator: Emulator) -> None:
    base = start_rtc(krnx)
    comps = np.zeros((10, 6))
    comps[5:, 1] = 0.019  # under the joint limit (0.02 rad), but the tool moves ~7.6 mm
    limits = StepLimits(joint=0.02, cartesian=0.005)
    result = Streamer(krnx, joint_plan(base, comps), step_limits=limits).run()
    assert isinstance(result.fault, StepLimitError) and result.fault.index == 5
    assert "mm in one cycle" in str(result.fault)
    assert len(emulator.received_samples()) == 5


def test_controller_side_limit_status_bits(emulator: Emulator) -> None:
    """A sample over the controller's own limit (bypassing the client's prime check) is
    refused by the emulator with status bits, an error and an RTC switch drop."""
    k = EmulatorKrnx(*emulator.rtc_address)
    k.open()
    start_rtc(k)
    k._comp_limit = [1.0] * 6  # the client-side prime check is out of the way
    k.prime_rtc_comp_data(0, [0.1, 0, 0, 0, 0, 0])  # 0.1 rad > comp_step_limit 0.03
    k.send_rtc_comp_data(0)
    deadline = time.monotonic() + 2
    while k.get_rtc_switch(0):
        assert time.monotonic() < deadline
        time.sleep(0.002)
    assert k.get_cur_error_info(0) == EmulatorError.RTC_COMP_LIMIT
    assert emulator.model.status_bits == 0x1  # STEP on JT1
    k.close()


def test_sequence_numbers_wrap_at_16_bits(krnx: EmulatorKrnx, emulator: Emulator) -> None:
    base = start_rtc(krnx)
    comps = np.zeros((12, 6))
    comps[:, 0] = np.arange(12) * 1e-4
    result = Streamer(krnx, joint_plan(base, comps), first_seq=65530).run()
    expected = [65530, 65531, 65532, 65533, 65534, 65535, 0, 1, 2, 3, 4, 5]
    assert result.status is StreamStatus.COMPLETED and list(result.seqs) == expected
    assert [r.seq for r in emulator.received_samples()] == expected


@pytest.mark.parametrize("depth", [1, 4])
def test_exactly_one_sample_per_cycle_whatever_the_depth(krnx: EmulatorKrnx,
                                                         emulator: Emulator, depth: int) -> None:
    """The controller takes one sample per cycle; the streamer sends one per cycle, so the FIFO
    fills to the depth by the controller waiting, never by a burst."""
    base = start_rtc(krnx)
    krnx.set_rtc_info(RtcInfo(cycle_ms=4, buffer=depth, interpolation=1))
    n = 250  # 1 s
    comps = np.zeros((n, 6))
    comps[:, 0] = np.arange(n) * 1e-4
    feedback: list[Feedback] = []
    result = Streamer(krnx, joint_plan(base, comps), depth=depth,
                      on_feedback=feedback.append).run()
    assert result.status is StreamStatus.COMPLETED and result.samples_sent == n
    sending = [fb for fb in feedback if fb.index is not None]
    assert [fb.index for fb in sending] == list(range(n))  # one per cycle, in order, none twice
    assert [fb.sent for fb in sending] == list(range(1, n + 1))
    assert [r.seq for r in emulator.received_samples()] == list(range(n))
    assert emulator.model.error_code == 0  # no FIFO overflow
    # A host stall of the controller's tick thread lets the FIFO grow for a cycle or two, so the
    # depth is checked on the typical cycle; a burst would fail the one-per-cycle check above.
    lengths = [fb.buffer_length for fb in sending[n // 5:]]
    assert depth - 1 <= float(np.median(lengths)) <= depth + 1
    assert result.max_buffer_length >= depth - 1  # the FIFO did run `depth` ahead
    assert emulator.model.last_seq == n - 1  # drained: the last sample was applied


def test_a_zero_buffer_length_is_unknown_not_empty(krnx: EmulatorKrnx, emulator: Emulator,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """A controller that does not report the length (0, as the ROS driver expects) still gets one
    sample per cycle, and the stream still drains for `depth` cycles before completing."""
    base = start_rtc(krnx)
    krnx.set_rtc_info(RtcInfo(cycle_ms=4, buffer=4, interpolation=1))
    monkeypatch.setattr(krnx, "get_rtc_buffer_length", lambda robot: 0)
    comps = np.zeros((50, 6))
    feedback: list[Feedback] = []
    result = Streamer(krnx, joint_plan(base, comps), depth=4, on_feedback=feedback.append).run()
    assert result.status is StreamStatus.COMPLETED and result.samples_sent == 50
    assert [fb.index for fb in feedback if fb.index is not None] == list(range(50))
    assert sum(fb.index is None for fb in feedback) == 4  # drained for `depth` cycles


def test_feedback_names_the_sample_and_its_target_pose(krnx: EmulatorKrnx) -> None:
    base = start_rtc(krnx)
    comps = np.zeros((20, 6))
    comps[:, 1] = np.arange(20) * 2e-4
    plan = joint_plan(base, comps)
    feedback: list[Feedback] = []
    Streamer(krnx, plan, first_seq=65535, on_feedback=feedback.append).run()
    sent = [fb for fb in feedback if fb.index is not None]
    assert [fb.seq for fb in sent[:3]] == [65535, 0, 1]
    for fb in sent:
        assert fb.target is not None and fb.index is not None
        assert np.allclose(fb.target.position, plan.positions[fb.index])


def test_the_tool_pose_is_in_the_cyclic_data_only_when_selected(krnx: EmulatorKrnx) -> None:
    """As libkrnx: TKrnxCurMotionDataEx.xyzoat is filled only for KRNX_CYC_KIND_XYZOAT, which
    open() selects; the library's default (LEGACY) leaves it at zero."""
    assert krnx.get_rt_cyclic_data_kind() == (DRIVER_CYCLIC_KIND, DRIVER_CYCLIC_KIND)
    selected = krnx.get_cur_motion_data_ex(0)
    assert Pose.from_krnx(selected.xyzoat).distance_to(Arm().forward(selected.ang)) < 1e-6
    krnx.set_rt_cyclic_data_kind(CyclicKind.LEGACY)
    legacy = krnx.get_cur_motion_data_ex(0)
    assert legacy.xyzoat == (0.0,) * 6 and legacy.ang == pytest.approx(selected.ang)
    with pytest.raises(KrnxError, match="KRNX_E_BADARGS"):
        krnx.set_rt_cyclic_data_kind(0x4000)


async def test_consecutive_trials_chain_end_to_start(robot: Robot, emulator: Emulator) -> None:
    first = await robot.pose()
    result = await robot.run(cycloid(0.03, 0.3), first).wait()
    assert result.completed
    target = first.translated(0.03 * AXIS)
    async with asyncio.timeout(3):  # the servo settles onto the commanded end (tracking lag)
        while (second_start := await robot.pose()).distance_to(target) > 1e-5:
            await asyncio.sleep(0.01)
    back = await robot.run(cycloid(0.03, 0.3).mirrored(), second_start).wait()
    assert back.completed


async def test_robot_config_validates_its_axis() -> None:
    with pytest.raises(ValueError, match="unit vector"):
        Robot(None, None, RobotConfig(axis=(1.0, 1.0, 0.0)))  # type: ignore[arg-type]


def test_home_joints_are_the_emulator_default() -> None:
    assert EmulatorConfig().home_joints == HOME_JOINTS


async def test_rt_process_streams_and_relays_typed_faults(emulator: Emulator) -> None:
    """The KRNX client and the streamer in a child process: same results, same fault types."""
    async with Robot.for_emulator(emulator, rt_process=True) as robot:
        start = await robot.pose()
        done = await robot.run(cycloid(0.03, 0.3), start).wait()
        assert done.completed and done.samples_sent == done.samples_total
        assert [r.seq for r in emulator.received_samples()] == list(done.seqs)
        target = start.translated(0.03 * AXIS)
        async with asyncio.timeout(3):
            while (here := await robot.pose()).distance_to(target) > 1e-5:
                await asyncio.sleep(0.01)
        async with robot.run(cycloid(-0.03, 0.6), here) as trial:
            async for fb in trial:
                if fb.sent >= 30 and not emulator.model.estop:
                    emulator.press_estop()
        assert trial.result is not None and isinstance(trial.result.fault, RtcSwitchOffError)
        assert trial.result.fault.error_code == EmulatorError.EMERGENCY_STOP


def test_dead_rt_process_is_a_krnx_link_fault(emulator: Emulator) -> None:
    krnx = ProcessKrnx(functools.partial(EmulatorKrnx, *emulator.rtc_address), timeout=2.0)
    krnx.open()
    assert krnx.get_rtc_switch(0) is False
    krnx._process.kill()  # type: ignore[union-attr]
    krnx._process.join()  # type: ignore[union-attr]
    with pytest.raises(KrnxError) as info:
        krnx.get_rtc_switch(0)
    assert info.value.code in (KrnxCode.E_RT_NOTCONNECT, KrnxCode.E_RT_TIMEOUT)
    assert "RT process died" in str(info.value)
    krnx.close()


def axis_path(start: Pose, distances_m: np.ndarray) -> list[tuple[float, ...]]:
    return [start.translated(d * AXIS).to_krnx() for d in distances_m]


def test_path_ik_in_a_few_requests_equals_one_call_per_pose(krnx: EmulatorKrnx) -> None:
    motion = krnx.get_cur_motion_data_ex(0)
    path = axis_path(Pose.from_krnx(motion.xyzoat), np.linspace(0.0, 0.15, 150))  # 3 chunks
    batched = krnx.path_to_joints(0, path, motion.ang_ref)
    one_by_one = KrnxApi.path_to_joints(krnx, 0, path, motion.ang_ref)  # libkrnx's way
    assert batched == one_by_one and len(batched) == 150
    assert krnx.joints_to_xyzoat(0, batched) == KrnxApi.joints_to_xyzoat(krnx, 0, batched)


def test_a_path_out_of_reach_names_its_first_unreachable_sample(krnx: EmulatorKrnx) -> None:
    motion = krnx.get_cur_motion_data_ex(0)
    start = Pose.from_krnx(motion.xyzoat)
    path = axis_path(start, np.linspace(0.0, 1.0, 200))  # the MC004N reaches about 0.5 m
    with pytest.raises(PathIkError) as batched:
        krnx.path_to_joints(0, path, motion.ang_ref)
    with pytest.raises(PathIkError) as one_by_one:
        KrnxApi.path_to_joints(krnx, 0, path, motion.ang_ref)
    assert 0 < batched.value.index == one_by_one.value.index < len(path)
    assert batched.value.code == KrnxCode.E_CANNOTCAL

    # The stream planner reports it as the recipe's sample, with s and the target.
    recipe = cycloid(0.75, 2.0)
    with pytest.raises(PathIkError) as first_failure:
        KrnxApi.path_to_joints(krnx, 0, axis_path(start, np.asarray(recipe.s)), motion.ang_ref)
    with pytest.raises(KinematicsError, match=r"sample \d+ \(s = .* has no IK solution") as plan:
        plan_stream(krnx, recipe, start, AXIS, motion.ang_ref)
    assert str(plan.value).startswith(f"sample {first_failure.value.index} ")


def test_the_fifo_length_nudges_the_timing_only_once_it_is_known(krnx: EmulatorKrnx) -> None:
    """As the ROS driver: 0 is "not reported" until a length above 0 has been read; then 0 is
    a FIFO running low, and the next deadline comes earlier so that it refills."""
    base = start_rtc(krnx)
    plan = joint_plan(base, np.zeros((3, 6)))
    streamer = Streamer(krnx, plan, depth=2)
    eighth = streamer.period_ns // 8
    assert [streamer.nudge_ns(n) for n in (0, 1, 2, 3)] == [0, 0, 0, 0]  # unknown: no nudge
    streamer._length_known = True  # what the loop sets at the first reading above 0
    assert [streamer.nudge_ns(n) for n in (0, 1, 2, 3, 9)] == \
        [-eighth, 0, 0, eighth, eighth]
    deep = Streamer(krnx, plan, depth=4)
    deep._length_known = True
    assert [deep.nudge_ns(n) for n in (1, 2, 3, 4, 5)] == [-eighth, -eighth, 0, 0, eighth]


@pytest.mark.parametrize("rt_process", [False, True])
async def test_an_abort_before_the_stream_starts_is_not_lost(emulator: Emulator,
                                                             rt_process: bool) -> None:
    """The scheduler may abort a trial before iterating it: the stream then stops at its first
    cycle, nothing is sent, and the next trial is not stopped by that old abort."""
    async with Robot.for_emulator(emulator, rt_process=rt_process) as robot:
        start = await robot.pose()
        trial = robot.run(cycloid(0.03, 0.3), start)
        trial.abort()
        result = await trial.wait()
        assert not result.completed and result.samples_sent == 0
        assert "stopped on request" in str(result.fault)
        assert emulator.received_samples() == []
        await robot.reset()
        again = await robot.run(cycloid(0.03, 0.3), start).wait()
        assert again.completed, again.reason


def test_a_client_that_stops_reading_never_freezes_the_controller(emulator: Emulator,
                                                                  krnx: EmulatorKrnx) -> None:
    """EmulatorKrnx reads only inside its calls, so an idle daemon stops reading the cyclic
    data. A blocking send froze the tick thread once the socket buffers were full (two idle
    minutes), and with it the twin's liquid and camera. The controller drops cyclic frames
    instead, as UDP would, and keeps the byte stream whole."""
    assert emulator.rtc_server is not None
    server_side = emulator.rtc_server._client
    assert server_side is not None
    server_side.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)  # full in a second
    first = krnx.get_cur_motion_data_ex(0)
    start_tick = emulator.latest_motion().tick  # type: ignore[union-attr]
    deadline = time.monotonic() + 30
    while emulator.rtc_server.cyclic_dropped < 50:  # silent: the client makes no call
        assert time.monotonic() < deadline, "the socket never filled"
        time.sleep(0.05)
    ticking = emulator.latest_motion().tick  # type: ignore[union-attr]
    time.sleep(0.5)
    assert emulator.latest_motion().tick >= ticking + 50  # type: ignore[union-attr]
    assert ticking > start_tick
    # the client reads on: every frame it gets is whole, and the newest is current
    motion = krnx.get_cur_motion_data_ex(0)
    assert motion.ang == pytest.approx(first.ang, abs=1e-9)
    assert emulator.clock_restarts == 0
