"""`plans.delay.estimate_delay` on closed-form cases: a known pure delay of a smooth profile, a
second-order servo's group delay behind a FIFO, noisy feedback, and motions that say too little."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.kawasaki.emulator.servo import Servo
from plans.delay import FEEDBACK_AGE_CYCLES, estimate_delay, trial_delay

DT = 0.004
T0_NS = 7_000_000_000  # any monotonic origin: the fit only uses differences


def cycloid(t: np.ndarray, distance: float, duration: float) -> np.ndarray:
    """s(t) = D(τ − sin 2πτ / 2π), at rest before 0 and after `duration`."""
    tau = np.clip(t / duration, 0.0, 1.0)
    return distance * (tau - np.sin(2 * np.pi * tau) / (2 * np.pi))


def commanded(distance: float = 0.1, duration: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(round(duration / DT) + 1) * DT
    return T0_NS + np.round(t * 1e9).astype(np.int64), cycloid(t, distance, duration)


def feedback_times(span_s: float, phase_s: float = 0.0013) -> np.ndarray:
    """A feedback clock on its own 4 ms grid, `phase_s` after the commands'."""
    t = phase_s + np.arange(round(span_s / DT)) * DT
    return T0_NS + np.round(t * 1e9).astype(np.int64)


def seconds(times_ns: np.ndarray) -> np.ndarray:
    return (times_ns - T0_NS) / 1e9


def test_a_pure_delay_of_a_smooth_profile_is_recovered_well_below_a_sample() -> None:
    t_cmd, s_cmd = commanded()
    t_fb = feedback_times(1.0)
    s_fb = cycloid(seconds(t_fb) - 0.0373, 0.1, 0.8)
    fit = estimate_delay(t_cmd, s_cmd, t_fb, s_fb)
    assert fit is not None
    assert fit.delay_s == pytest.approx(0.0373, abs=1e-3)
    assert fit.stroke_m == pytest.approx(0.1)


def test_an_offset_between_the_two_position_readings_does_not_move_the_delay() -> None:
    t_cmd, s_cmd = commanded(-0.12, 0.6)
    t_fb = feedback_times(0.9)
    s_fb = cycloid(seconds(t_fb) - 0.02, -0.12, 0.6) + 4e-4
    fit = estimate_delay(t_cmd, s_cmd, t_fb, s_fb)
    assert fit is not None and fit.delay_s == pytest.approx(0.02, abs=1e-3)


def test_a_second_order_servo_behind_a_fifo_lags_by_the_fifo_plus_its_group_delay() -> None:
    """A reference that is the command held back by an 8-sample FIFO (32 ms), tracked by a
    critically damped servo of 12 Hz: the delay is 32 ms + 2ζ/ω = 32 + 26.5 ms, less the
    group delay's fall with frequency, (Ω/ω)² ≈ 1 % at the cycloid's 1.25 Hz."""
    fifo = 8 * DT
    servo = Servo(np.zeros(1), bandwidth_hz=12.0, damping=1.0, dt=0.001)
    t_fine = np.arange(1200) * 0.001
    tracked = np.empty_like(t_fine)
    for k, t in enumerate(t_fine):
        tracked[k] = servo.position[0]
        servo.step(np.array([cycloid(np.array(t + 0.0005 - fifo), 0.1, 0.8)]))
    t_cmd, s_cmd = commanded()
    t_fb = feedback_times(1.1, phase_s=0.0)
    s_fb = np.interp(seconds(t_fb), t_fine, tracked)
    fit = estimate_delay(t_cmd, s_cmd, t_fb, s_fb)
    assert fit is not None
    assert servo.lag == pytest.approx(2 / (2 * math.pi * 12.0))
    assert fit.delay_s == pytest.approx(fifo + servo.lag, abs=1e-3)


def test_readings_published_late_do_not_pull_the_delay() -> None:
    """One reading in eight repeats an older one (a controller that missed publishing),
    some by several cycles: centimetres off during the move, and still the delay holds."""
    rng = np.random.default_rng(11)
    t_cmd, s_cmd = commanded()
    t_fb = feedback_times(1.0)
    s_fb = cycloid(seconds(t_fb) - 0.05, 0.1, 0.8)
    for k in rng.choice(np.arange(10, t_fb.size), size=t_fb.size // 8, replace=False):
        s_fb[k] = s_fb[k - rng.integers(1, 7)]
    fit = estimate_delay(t_cmd, s_cmd, t_fb, s_fb)
    assert fit is not None and fit.delay_s == pytest.approx(0.05, abs=2e-4)


def test_noisy_feedback_still_gives_the_delay_within_a_millisecond() -> None:
    rng = np.random.default_rng(3)
    t_cmd, s_cmd = commanded()
    t_fb = feedback_times(1.0)
    s_fb = cycloid(seconds(t_fb) - 0.055, 0.1, 0.8) + rng.normal(0.0, 2e-4, t_fb.size)
    fit = estimate_delay(t_cmd, s_cmd, t_fb, s_fb)
    assert fit is not None and fit.delay_s == pytest.approx(0.055, abs=1e-3)
    assert fit.residual_m == pytest.approx(2e-4 * 0.6745, rel=0.2)  # the median of |N(0, σ)|


def test_a_trial_delay_is_on_the_controllers_cadence_not_the_send_times() -> None:
    """The streamer sends its first samples 0.5 ms early while the FIFO fills; the controller
    still plays them one per cycle from the first. Feedback is stamped when read, half a cycle
    after the controller published it on average. The trial's delay is the arm's, measured from
    the first sample's cycle on the 4 ms grid the prediction is stamped on."""
    _, s_cmd = commanded()
    sent = T0_NS + np.cumsum(np.r_[0, np.where(np.arange(s_cmd.size - 1) < 6, 3.5e6, 4e6)])
    t_fb = feedback_times(1.0)
    arm = 0.045
    published = seconds(t_fb) - FEEDBACK_AGE_CYCLES * DT
    s_fb = cycloid(published - arm, 0.1, 0.8)
    fit = trial_delay(T0_NS, s_cmd, DT, t_fb, s_fb)
    assert fit is not None and fit.delay_s == pytest.approx(arm, abs=1e-4)
    naive = estimate_delay(sent.astype(np.int64), s_cmd, t_fb, s_fb)
    assert naive is not None and abs(naive.delay_s - arm) > 2e-3  # what the send times give


def test_a_motion_too_short_or_too_small_gives_none() -> None:
    t_cmd, s_cmd = commanded(0.01, 0.06)  # 60 ms
    t_fb = feedback_times(0.3)
    assert estimate_delay(t_cmd, s_cmd, t_fb, cycloid(seconds(t_fb) - 0.03, 0.01, 0.06)) is None
    t_cmd, s_cmd = commanded(0.0005, 0.8)  # half a millimetre
    t_fb = feedback_times(1.0)
    assert estimate_delay(t_cmd, s_cmd, t_fb, cycloid(seconds(t_fb) - 0.03, 0.0005, 0.8)) \
        is None
    assert estimate_delay(t_cmd[:1], s_cmd[:1], t_fb, np.zeros(t_fb.size)) is None


def test_an_arm_that_does_not_follow_gives_none() -> None:
    t_cmd, s_cmd = commanded()
    t_fb = feedback_times(1.0)
    assert estimate_delay(t_cmd, s_cmd, t_fb, np.zeros(t_fb.size)) is None  # it never moved
    rng = np.random.default_rng(5)
    assert estimate_delay(t_cmd, s_cmd, t_fb, rng.normal(0.0, 0.05, t_fb.size)) is None
    late = cycloid(seconds(t_fb) - 0.4, 0.1, 0.8)  # beyond the range searched
    assert estimate_delay(t_cmd, s_cmd, t_fb, late) is None
    early = cycloid(seconds(t_fb) + 0.01, 0.1, 0.8)  # ahead of its commands: no arm does that
    assert estimate_delay(t_cmd, s_cmd, t_fb, early) is None


@settings(deadline=None, max_examples=60)  # each fit takes ~10 ms: on a loaded VM, more
@given(delay=st.floats(0.001, 0.2), distance=st.floats(0.005, 0.15),
       duration=st.floats(0.3, 1.5), sign=st.sampled_from([-1.0, 1.0]),
       phase=st.floats(0.0, DT))
def test_any_pure_delay_in_range_is_recovered(delay: float, distance: float, duration: float,
                                              sign: float, phase: float) -> None:
    t_cmd, s_cmd = commanded(sign * distance, duration)
    t_fb = feedback_times(duration + 0.3, phase_s=phase)
    fit = estimate_delay(t_cmd, s_cmd, t_fb, cycloid(seconds(t_fb) - delay, sign * distance,
                                                    duration))
    assert fit is not None and fit.delay_s == pytest.approx(delay, abs=1e-3)
