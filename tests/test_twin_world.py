"""The twin's world: servo poses projected on the flask axis drive the liquid truth."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from drivers.kawasaki.emulator.emulator import Emulator
from drivers.kawasaki.pose import Pose
from drivers.twin.liquid import LiquidTruth, LiquidTwin
from drivers.twin.world import TickClock, TwinWorld
from plans.models import EXAMPLE_TANK, MSDModel

TRUTH = LiquidTruth(MSDModel(tank=EXAMPLE_TANK))
AXIS = np.array([0.6, 0.8, 0.0])  # the flask axis need not be a base axis


def cycloid(t: float, distance: float = 0.3, duration: float = 1.0) -> float:
    u = min(max(t / duration, 0.0), 1.0)
    return distance * (u - math.sin(2 * math.pi * u) / (2 * math.pi))


def test_poses_are_projected_on_the_axis_from_the_first_pose() -> None:
    world = TwinWorld(TRUTH, axis=AXIS * 5)  # any length: it is normalised
    reference = LiquidTwin(TRUTH)
    start = np.array([0.45, -0.1, 0.3])
    across = np.array([-0.8, 0.6, 0.0]) * 0.02  # motion off the axis does not move the liquid
    t0 = 1_000_000_000
    for k in range(500):
        t = k * 0.004
        s = cycloid(t)
        position = start + s * AXIS + across * math.sin(t)
        world.on_motion(t0 + k * 4_000_000, Pose(*position, 0.0, math.pi, 0.0))
        reference.add_motion(t0 + k * 4_000_000, s)
        assert world.last_s_m == pytest.approx(s, abs=1e-12)
    later = t0 + 2_100_000_000
    assert world.eta_at(later) == pytest.approx(reference.eta_at(later), abs=1e-12)
    assert abs(world.eta_at(later)) > 1e-4  # the move sloshed the liquid


@pytest.mark.parametrize("axis", [(0.0, 0.0, 0.0), (1.0, 0.0), (math.nan, 0.0, 1.0)])
def test_bad_axis_is_refused(axis: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="axis must be a non-zero 3-vector"):
        TwinWorld(TRUTH, axis=axis)


def test_the_emulator_servo_feeds_the_world_at_rest() -> None:
    world = TwinWorld(TRUTH, axis=(1.0, 0.0, 0.0))
    with Emulator() as emulator:
        emulator.add_motion_listener(world.on_motion)
        deadline = time.monotonic() + 5.0
        while len(world.liquid._positions) < 7 and time.monotonic() < deadline:
            time.sleep(0.01)
        emulator.remove_motion_listener(world.on_motion)
    assert len(world.liquid._positions) == 7  # ticks arrived through the listener
    assert world.last_s_m == 0.0
    assert world.eta_at(time.monotonic_ns()) == 0.0  # a robot at rest leaves the liquid at rest


def test_tick_clock_puts_late_and_bursty_ticks_back_on_schedule() -> None:
    rng = np.random.default_rng(5)
    cycle_ns, start = 4_000_000, 50_000_000_000
    schedule = start + cycle_ns * np.arange(2000) * (1 + 30e-6)  # a 30 ppm fast controller
    latency = rng.exponential(150_000, schedule.size)
    latency[::97] = 0.0  # now and then a tick wakes up on time
    stalls = slice(700, 720)  # 80 ms stalled, then the ticks catch up in a burst
    stamps = schedule + latency
    stamps[stalls] = schedule[stalls.stop] + np.arange(20) * 20_000
    clock = TickClock(cycle_ns * 1e-9)
    scheduled = np.array([clock.scheduled(round(t)) for t in stamps])
    assert np.max(np.abs(scheduled[300:] - schedule[300:])) < 100_000  # within 0.1 ms


def test_tick_clock_starts_over_after_a_long_stall() -> None:
    clock = TickClock(0.004)
    for k in range(10):
        clock.scheduled(1_000_000_000 + k * 4_000_000)
    restart = 1_000_000_000 + 10 * 4_000_000 + 2_000_000_000  # 2 s without ticks
    assert clock.scheduled(restart) == restart
    assert clock.scheduled(restart + 4_000_000) == restart + 4_000_000


def test_liquid_state_depends_on_the_samples_not_on_when_they_arrive() -> None:
    on_time, late = LiquidTwin(TRUTH), LiquidTwin(TRUTH)
    t0 = 2_000_000_000
    times = [t0 + k * 4_000_000 for k in range(400)]
    positions = [cycloid(k * 0.004) for k in range(400)]
    frames = [t0 + round(k * 1e9 / 180) for k in range(280)]
    for t, s in zip(times, positions, strict=True):
        on_time.add_motion(t, s)
        on_time.eta_at(t)
    # The late twin is asked far ahead of its data (it must predict), then gets all the data.
    late.add_motion(times[0], positions[0])
    predicted = [late.eta_at(t) for t in frames[:20]]
    for t, s in zip(times[1:], positions[1:], strict=True):
        late.add_motion(t, s)
    assert all(math.isfinite(p) for p in predicted)
    for k in range(60):  # asked at times on no common grid with what either was asked before
        later = times[-1] + 7_777_777 * k
        assert late.eta_at(later) == on_time.eta_at(later)
