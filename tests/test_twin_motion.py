"""The simulated flask moves as commanded, whatever the host does to the emulator's tick thread.

The controller the emulator plays has a clock that never stalls; its tick thread shares a loaded
machine (a VM's scheduler, the GIL). Here a recipe is streamed over loopback while a CPU-bound
thread competes for the interpreter and, in one case, the tick thread is blocked for 0.4 s in
mid-motion (`Emulator.inject_host_stall`), far longer than the FIFO's 0.256 s of samples. Then:

1. the servo's motion, as the twin receives it, is the commanded joint sequence through the servo
   model, tick for tick on the controller's schedule: no hold from an underrun the emulator caused
   by running its missed ticks faster than the streamer could refill the FIFO;
2. the twin's η is `LiquidTruth.simulate` of that motion's acceleration, within a bound derived
   below from the twin's acceleration estimator and the liquid's impulse response.

The FIFO is deep (64 samples, with a 1 s staleness limit) and the recipe starts with 0.4 s at rest
while it fills, so that the streamer's own scheduling delays on a loaded machine, real underruns on
a real robot, cannot touch the motion: what is under test is the emulator, and a shallow FIFO would
turn a slow streamer into a flaky test.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest

from drivers.kawasaki.emulator import Emulator, EmulatorConfig
from drivers.kawasaki.emulator.servo import Servo
from drivers.kawasaki.emulator_client import EmulatorKrnx
from drivers.kawasaki.kinematics import Arm
from drivers.kawasaki.krnx import RtcInfo
from drivers.kawasaki.planning import StreamPlan, plan_stream
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.streamer import Feedback, Streamer, StreamStatus
from drivers.twin.liquid import LiquidTruth
from drivers.twin.world import TwinWorld
from plans.models import EXAMPLE_TANK, MSDModel
from plans.recipe import Recipe
from tests.kawasaki_helpers import cycloid

AXIS = (0.0, 1.0, 0.0)
DEPTH = 64
# Room beyond the configured buffer, as a real controller's FIFO has: with none, a streamer that
# sends one sample a little early (its thread shares the GIL with a busy one) overflows it.
CONFIG = EmulatorConfig(fifo_capacity=2 * DEPTH)
TRUTH = LiquidTruth(MSDModel(tank=EXAMPLE_TANK))
SETTLE_S = 1.0  # recorded after the stream, for the free sloshing
REST = 96  # samples at rest first: the FIFO fills to DEPTH (net one a cycle) before the motion
STALL_AT = REST + DEPTH + 60  # samples sent when the tick thread is blocked: 60 ticks into the move


@dataclass(frozen=True)
class Tick:
    t_ns: int
    s_m: float
    tick: int
    last_seq: int


class Recorder:
    """The world's motion listener, keeping each tick's stamp, axis position and applied seq."""

    def __init__(self, emulator: Emulator, world: TwinWorld) -> None:
        self.emulator, self.world = emulator, world
        self.ticks: list[Tick] = []

    def __call__(self, t_ns: int, pose: Pose) -> None:
        self.world.on_motion(t_ns, pose)
        sample = self.emulator.latest_motion()  # this tick's, set before the listeners run
        assert sample is not None
        self.ticks.append(Tick(t_ns, self.world.last_s_m, sample.tick, sample.last_seq))


def rest_then_cycloid() -> Recipe:
    move = cycloid(0.12, 0.9)
    s, v, a = (np.concatenate([np.zeros(REST), x]) for x in move.arrays)
    return Recipe.from_arrays("rest-then-cycloid", s, v, a, dt=move.dt)


def cpu_load(stop: threading.Event) -> None:
    """Pure-Python work: it holds the GIL whenever the interpreter lets it."""
    total = 0
    while not stop.is_set():
        for i in range(5000):
            total += i * i


def stream(emulator: Emulator, stall_at_sample: int | None) -> StreamPlan:
    """Activate RTC as the driver does, plan the recipe with the controller's IK and stream it;
    with `stall_at_sample`, block the tick thread for 0.4 s once that many samples were sent."""
    krnx = EmulatorKrnx(*emulator.rtc_address)
    krnx.open()
    try:
        krnx.set_rtc_info(RtcInfo(cycle_ms=4, buffer=DEPTH, interpolation=1))
        krnx.set_rtc_comp_mask(0, 0b111111)
        krnx.old_comp_clear(0)
        motion = krnx.get_cur_motion_data_ex(0)
        plan = plan_stream(krnx, rest_then_cycloid(), Pose.from_krnx(motion.xyzoat), AXIS,
                           motion.ang_ref)
        krnx.execute(0, "rb_rtc1")
        deadline = time.monotonic() + 2.0
        while not krnx.get_rtc_switch(0):
            assert time.monotonic() < deadline, "RTC switch never came on"
            time.sleep(0.002)
        stalled = False

        def on_feedback(feedback: Feedback) -> None:
            nonlocal stalled
            if stall_at_sample is not None and not stalled and feedback.sent >= stall_at_sample:
                emulator.inject_host_stall(0.4)
                stalled = True

        result = Streamer(krnx, plan, depth=DEPTH, on_feedback=on_feedback).run()
        assert result.status is StreamStatus.COMPLETED, result.reason
        assert stall_at_sample is None or stalled
        time.sleep(SETTLE_S)
    finally:
        krnx.close()
    return plan


def commanded_positions(ticks: list[Tick], plan: StreamPlan, arm: Arm) -> np.ndarray:
    """Axis positions (m) of the servo model driven by the plan as a controller that never stalls
    applies it: sample i at the i-th tick after the first, every cycle's target interpolated
    linearly over the substeps. The compensation travels as float32 (rtc_wire.COMP). The ticks
    are counted back from the first motion sample's: an underrun while at rest moves nothing."""
    applied = [t.tick for t in ticks if t.last_seq == REST + 1]
    first = applied[0] - (REST + 1)
    home = np.array(CONFIG.home_joints, dtype=float)
    comps = plan.comps.astype(np.float32).astype(np.float64)
    servo = Servo(home, bandwidth_hz=CONFIG.servo_bandwidth_hz, damping=CONFIG.servo_damping,
                  dt=CONFIG.cycle / CONFIG.substeps)
    origin = arm.forward(home).position
    commanded, out = home, []
    for t in ticks:
        i = t.tick - first
        target = home if i < 0 else home + comps[min(i, plan.n_samples - 1)]
        for k in range(1, CONFIG.substeps + 1):
            servo.step(commanded + (target - commanded) * (k / CONFIG.substeps))
        commanded = target
        position = Pose.from_krnx(arm.forward(servo.position).to_krnx()).position
        out.append(float((position - origin) @ np.asarray(AXIS)))
    return np.array(out)


def estimator_bias(window: int) -> float:
    """c such that the twin's acceleration estimate (a least-squares parabola through `window`
    samples h apart, its curvature at the centre) is a + c·h²·s⁗ + O(h⁴) on a smooth s. The fit is
    exact up to cubics; the quartic term s⁗·τ⁴/24 is what it gets wrong."""
    tau = np.arange(window) - window // 2
    return float(2 * np.polyfit(tau, tau**4 / 24.0, 2)[0])


def impulse_response_l1(dt: float, n: int) -> float:
    """∫|h| dt over n samples of the truth's response η to acceleration (m per m/s², times s):
    by BIBO, |Δη| ≤ this · max|Δa| for a linear liquid. A tiny impulse keeps it linear."""
    impulse = np.zeros(n)
    impulse[1] = 1e-6 / dt
    return float(np.sum(np.abs(TRUTH.simulate(impulse, dt))) * dt / 1e-6)


@pytest.mark.parametrize("stall_at_sample", [None, STALL_AT], ids=["no-stall", "stall-0.4s"])
def test_the_twin_liquid_follows_the_commanded_motion_through_the_servo(
        stall_at_sample: int | None) -> None:
    arm = Arm()
    world = TwinWorld(TRUTH, axis=AXIS, cycle_s=CONFIG.cycle)
    stop = threading.Event()
    load = threading.Thread(target=cpu_load, args=(stop,), daemon=True)
    with Emulator(CONFIG) as emulator:
        recorder = Recorder(emulator, world)
        emulator.add_motion_listener(recorder)
        load.start()
        try:
            plan = stream(emulator, stall_at_sample)
        finally:
            stop.set()
            emulator.remove_motion_listener(recorder)
        load.join()
        assert emulator.clock_restarts == 0
    ticks = recorder.ticks

    # The controller's schedule: one stamp every (drifted) cycle, whenever the thread ran.
    period_ns = round(CONFIG.cycle * 1e9 * (1 + CONFIG.drift_ppm * 1e-6))
    stamps = np.array([t.t_ns for t in ticks])
    assert np.all(np.diff([t.tick for t in ticks]) == 1)
    assert np.all(np.diff(stamps) == period_ns)

    # 1. The servo moved exactly as commanded, tick for tick (float rounding only).
    s_live = np.array([t.s_m for t in ticks])
    s_ref = commanded_positions(ticks, plan, arm)
    assert np.max(np.abs(s_ref)) > 0.1  # the flask really travelled
    assert np.max(np.abs(s_live - s_ref)) < 1e-9

    # 2. The twin's liquid against the truth simulated on the commanded motion's acceleration.
    h = period_ns * 1e-9
    a_ref = np.zeros_like(s_ref)
    a_ref[1:-1] = (s_ref[2:] - 2 * s_ref[1:-1] + s_ref[:-2]) / h**2
    eta_ref = TRUTH.simulate(a_ref, h)
    window = world.liquid._positions.maxlen
    assert window is not None
    known = len(ticks) - window  # beyond, the twin would be predicting
    eta_twin = np.array([world.eta_at(int(t)) for t in stamps[:known]])
    # Both accelerations are exact for cubics; they differ by their h²·s⁗ terms (the reference's
    # central difference has c = 1/12), and the liquid turns that into at most ‖h‖₁·max|Δa|. The
    # liquid's mild nonlinearity (crests, hardening at η/h of a few %) is covered by a factor 2.
    snap = np.diff(s_ref, 4) / h**4
    max_da = abs(estimator_bias(window) - 1 / 12) * h**2 * np.max(np.abs(snap))
    tolerance = 2 * impulse_response_l1(h, known) * max_da + 1e-7
    peak = np.max(np.abs(eta_ref[:known]))
    assert peak > 2e-3  # the move really sloshed the liquid
    error = np.max(np.abs(eta_twin - eta_ref[:known]))
    assert error < tolerance, f"twin η off by {error * 1e3:.3f} mm (bound {tolerance * 1e3:.3f})"
    print(f"peak η {peak * 1e3:.2f} mm, twin error {error * 1e6:.1f} µm, bound"
          f" {tolerance * 1e6:.1f} µm")
