"""Closed forms and round trips of the emulator's models: kinematics, servo, wire, timing."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.kawasaki.emulator.config import EmulatorConfig
from drivers.kawasaki.emulator.controller import StatusBit, status_bits_of
from drivers.kawasaki.emulator.servo import Servo
from drivers.kawasaki.faults import (
    KinematicsError,
    ProtocolError,
    RecipeRejectedError,
    RtcSwitchOffError,
)
from drivers.kawasaki.kinematics import HOME_JOINTS, Arm
from drivers.kawasaki.planning import check_recipe, unit_axis
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.rtc_wire import COMP, COMP_SAMPLE, FrameReader, StateFrame, frame
from drivers.kawasaki.timing import TimingStats
from plans.recipe import Limits
from tests.kawasaki_helpers import cycloid

ARM = Arm()
offsets = st.lists(st.floats(-0.6, 0.6), min_size=6, max_size=6)


@settings(max_examples=300)
@given(offsets)
def test_inverse_kinematics_inverts_forward_kinematics(offset: list[float]) -> None:
    joints = np.array(HOME_JOINTS) + np.array(offset)
    pose = ARM.forward(joints)
    solved = ARM.inverse(pose, near=joints)
    # O, A, T near A = 180° keep O + T only below sin A = 1e-6 (pose.matrix_to_zyz): ≤ 1e-6 rad
    assert solved == pytest.approx(tuple(joints), abs=3e-6)
    again = ARM.forward(solved)
    assert again.distance_to(pose) < 1e-12 and again.orientation_error(pose) < 1e-6


def test_home_pose_points_the_tool_down_at_the_documented_place() -> None:
    pose = ARM.forward(HOME_JOINTS)
    g = ARM.g
    radial = g.a2 * math.sin(math.radians(20)) + g.a3 * math.sin(math.radians(110))
    height = g.d1 + g.a2 * math.cos(math.radians(20)) + g.a3 * math.cos(math.radians(110))
    assert (pose.x, pose.y, pose.z) == pytest.approx((radial, 0.0, height - g.d6))
    assert pose.rotation()[:, 2] == pytest.approx([0, 0, -1], abs=1e-12)


def test_straight_line_stays_on_one_branch() -> None:
    start = ARM.forward(HOME_JOINTS)
    previous = np.array(HOME_JOINTS)
    for s in np.linspace(0, 0.2, 201):
        joints = np.array(ARM.inverse(start.translated([0, s, 0]), near=previous))
        assert np.max(np.abs(joints - previous)) < 0.02  # continuous: 1 mm steps, small moves
        previous = joints


def test_unreachable_pose_is_a_kinematics_error() -> None:
    with pytest.raises(KinematicsError, match="out of reach"):
        ARM.inverse(Pose(2.0, 0.0, 0.3, 0.0, math.pi, 0.0))


def test_servo_ramp_lag_is_two_zeta_over_omega() -> None:
    """For x'' = ω²(r − x) − 2ζω x', a ramp r = v·t is followed with a steady lag 2ζ/ω."""
    dt, f, zeta, speed = 0.001, 12.0, 1.0, 0.3
    servo = Servo(np.zeros(1), bandwidth_hz=f, damping=zeta, dt=dt)
    t = 0.0
    for _ in range(2000):
        t += dt
        servo.step(np.array([speed * t]))  # held over the step at its end value: dt/2 ahead
    lag = (speed * t - servo.position[0]) / speed
    assert lag == pytest.approx(2 * zeta / (2 * math.pi * f) - dt / 2, rel=1e-3)
    assert servo.lag == pytest.approx(2 * zeta / (2 * math.pi * f))


def test_servo_step_settles_without_overshoot_when_critically_damped() -> None:
    servo = Servo(np.zeros(1), bandwidth_hz=12.0, damping=1.0, dt=0.001)
    trace = []
    for _ in range(1000):
        servo.step(np.array([1.0]))
        trace.append(servo.position[0])
    assert max(trace) <= 1.0 + 1e-12 and trace[-1] == pytest.approx(1.0, abs=1e-9)


def test_status_bits_name_the_joint_and_the_limit() -> None:
    config = EmulatorConfig()
    base = np.zeros(6)
    comp = np.zeros(6)
    comp[2] = config.comp_step_limit * 2  # JT3 steps too far
    assert status_bits_of(comp, np.zeros(6), base, config) == StatusBit.STEP << 8
    far = np.zeros(6)
    far[0] = config.joint_limit + 0.1  # 3.07 rad: within comp_range (π), beyond the joint limit
    assert status_bits_of(far, far, base, config) == StatusBit.JOINT_LIMIT
    beyond_range = np.zeros(6)
    beyond_range[5] = config.comp_range + 0.1
    bits = status_bits_of(beyond_range, beyond_range, base, config)
    assert bits == (StatusBit.RANGE | StatusBit.JOINT_LIMIT) << 20


@given(st.integers(0, 65535), st.lists(st.floats(-3, 3, width=32), min_size=6, max_size=6),
       st.integers(1, 7))
def test_frames_survive_arbitrary_chunking(seq: int, comp: list[float], pieces: int) -> None:
    data = frame(COMP_SAMPLE, COMP.pack(seq, 0, *comp)) * 3
    reader = FrameReader()
    cuts = np.linspace(0, len(data), pieces + 1).astype(int)
    frames = [f for a, b in itertools.pairwise(cuts) for f in reader.feed(data[a:b])]
    assert len(frames) == 3
    for kind, payload in frames:
        got_seq, _robot, *got = COMP.unpack(payload)
        assert kind == COMP_SAMPLE and got_seq == seq and got == pytest.approx(comp)


def test_state_frame_round_trip() -> None:
    state = StateFrame(7, 123456789, 65535, 3, True, 6100, 0x10, 2, tuple(range(6)),
                       tuple(range(6, 12)), tuple(range(12, 18)), tuple(range(18, 24)), 5)
    _kind, payload = FrameReader().feed(state.pack())[0]
    assert StateFrame.unpack(payload) == state


def test_bad_frame_header_is_a_protocol_error() -> None:
    with pytest.raises(ProtocolError, match="bad frame header"):
        FrameReader().feed(b"\x05\x00Zhello")


def test_timing_stats_of_a_known_schedule() -> None:
    period = 4_000_000
    deadlines = np.arange(101, dtype=np.int64) * period
    starts = deadlines.copy()
    starts[50] += 1_000_000  # one cycle 1 ms late: two intervals off by 1 ms
    stats = TimingStats.from_cycles(starts, deadlines, missed_cycles=0)
    assert stats.period_error_max == pytest.approx(0.001)
    assert stats.period_error_p50 == 0.0 and stats.lateness_max == pytest.approx(0.001)
    assert stats.cycles == 101


def test_a_deadline_moved_on_purpose_is_not_jitter() -> None:
    period, nudge = 4_000_000, 500_000  # the streamer's FIFO nudge is period / 8
    intervals = np.full(100, period, dtype=np.int64)
    intervals[::10] += nudge
    intervals[5::10] -= nudge
    deadlines = np.concatenate([[0], np.cumsum(intervals)])
    starts = deadlines + 20_000  # every cycle 20 µs after its deadline: a steady loop
    stats = TimingStats.from_cycles(starts, deadlines, missed_cycles=0)
    assert stats.period_error_max == 0.0
    assert stats.lateness_p99 == pytest.approx(20e-6)


def test_stream_layer_recipe_check_is_independent_and_names_the_limit() -> None:
    recipe = cycloid(0.1, 0.5)
    check_recipe(recipe, Limits())
    with pytest.raises(RecipeRejectedError, match=r"v_max = 0\.1"):
        check_recipe(recipe, Limits(v_max=0.1))
    with pytest.raises(RecipeRejectedError, match=r"workspace_length = 0\.05"):
        check_recipe(recipe, Limits(workspace_length=0.05))
    with pytest.raises(RecipeRejectedError, match="controller cycle"):
        check_recipe(recipe, Limits(dt=0.002))


def test_axis_must_be_a_unit_vector() -> None:
    assert unit_axis([0, 0, 1]) == pytest.approx([0, 0, 1])
    for bad in ([0, 0, 0], [1, 1, 0], [float("nan"), 0, 1], [1, 0]):
        with pytest.raises(ValueError, match="axis"):
            unit_axis(bad)


def test_faults_survive_pickling() -> None:
    import pickle

    fault = RtcSwitchOffError("the RTC switch dropped", 6100)
    again = pickle.loads(pickle.dumps(fault))
    assert type(again) is RtcSwitchOffError and again.error_code == 6100
    assert str(again) == "the RTC switch dropped"
