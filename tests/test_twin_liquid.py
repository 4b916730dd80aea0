"""The twin's liquid truth: identities with the analytic model, each deliberate flaw on its own,
the online twin against the offline run, and the calibration against the seed's Table 1."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.twin.calibration import campaign_profiles, mixed_profiles, table1
from drivers.twin.liquid import LiquidTruth, LiquidTruthConfig, LiquidTwin, _ScalarModes
from plans.models import EXAMPLE_TANK, MSDModel

MODEL = MSDModel(tank=EXAMPLE_TANK)
DT = 0.004
IDENTITY = LiquidTruthConfig(frequency_scale=1.0, damping_scale=1.0, gain_scale=1.0, delay_s=0.0,
                             hardening=0.0, crest_asymmetry=0.0)


def cycloidal(distance: float = 0.4, duration: float = 1.2, total: float = 4.0) -> np.ndarray:
    t = np.arange(round(total / DT)) * DT
    a = 2 * np.pi * distance / duration**2 * np.sin(2 * np.pi * t / duration)
    return np.where(t <= duration, a, 0.0)


def test_identity_config_reproduces_the_analytic_model() -> None:
    acc = np.stack([cycloidal(), -0.5 * cycloidal(0.3, 0.8)])
    truth = LiquidTruth(MODEL, IDENTITY).simulate(acc, DT)
    exact = MODEL.simulate(acc, DT)
    assert np.max(np.abs(truth - exact)) < 1e-6 * np.max(np.abs(exact))


@pytest.mark.parametrize(("gain", "frequency"), [(1.0, 1.0), (0.9, 1.0), (1.0, 0.95)])
def test_static_tilt_scales_with_gain_over_frequency_squared(gain: float, frequency: float) -> None:
    # Under constant a the modes settle at x_n = −a/ω'², so η = gain·(−aL/2g)·Σfraction/scale².
    config = IDENTITY.model_copy(update={"gain_scale": gain, "frequency_scale": frequency,
                                         "damping_scale": 8.0})
    a = 1.5
    eta = LiquidTruth(MODEL, config).simulate(np.full(2500, a), DT)[-1]
    static_tilt = MODEL.tank.length / (2 * 9.81)
    four_mode_share = float(np.sum(MODEL.eta_gain / MODEL.omega**2)) / static_tilt
    assert four_mode_share == pytest.approx(0.9997, abs=1e-4)
    expected = -a * static_tilt * four_mode_share * gain / frequency**2
    assert eta == pytest.approx(expected, rel=1e-6)


def test_delay_shifts_the_response_by_whole_samples() -> None:
    acc = cycloidal()
    base = LiquidTruth(MODEL, IDENTITY).simulate(acc, DT)
    late = LiquidTruth(MODEL, IDENTITY.model_copy(update={"delay_s": 7 * DT})).simulate(acc, DT)
    np.testing.assert_allclose(late[7:], base[:-7], atol=1e-12)
    assert np.all(late[:7] == 0.0)


def _log_decrement_zeta(eta: np.ndarray) -> float:
    peaks = [i for i in range(1, len(eta) - 1) if eta[i - 1] < eta[i] > eta[i + 1] and eta[i] > 0]
    first, last = eta[peaks[2]], eta[peaks[12]]
    delta = np.log(first / last) / 10
    return float(delta / np.sqrt(4 * np.pi**2 + delta**2))


def test_free_decay_is_slower_by_the_damping_scale() -> None:
    # A short pulse, then free decay: the logarithmic decrement gives ζ of the dominant mode.
    pulse = np.zeros(round(12 / DT))
    pulse[:25] = 1.0
    config = IDENTITY.model_copy(update={"damping_scale": 0.5})
    model_zeta = _log_decrement_zeta(LiquidTruth(MODEL, IDENTITY).simulate(pulse, DT))
    truth_zeta = _log_decrement_zeta(LiquidTruth(MODEL, config).simulate(pulse, DT))
    assert model_zeta == pytest.approx(MODEL.zeta[0], rel=0.03)
    assert truth_zeta == pytest.approx(0.5 * MODEL.zeta[0], rel=0.03)


def _mean_period(eta: np.ndarray) -> float:
    crossings = np.flatnonzero((eta[:-1] < 0) & (eta[1:] >= 0))
    return float(np.mean(np.diff(crossings))) * DT


def test_hardening_shortens_the_period_at_large_amplitude() -> None:
    config = IDENTITY.model_copy(update={"hardening": 0.5})
    truth = LiquidTruth(MODEL, config)
    pulse = np.zeros(round(4 / DT))
    pulse[:40] = 1.0
    small = truth.simulate(0.05 * pulse, DT)[100:]
    large = truth.simulate(3.0 * pulse, DT)[100:]
    linear = LiquidTruth(MODEL, IDENTITY).simulate(3.0 * pulse, DT)[100:]
    assert _mean_period(small) == pytest.approx(_mean_period(linear), rel=0.01)
    assert _mean_period(large) < 0.98 * _mean_period(linear)


def test_crest_asymmetry_raises_crests_and_lifts_troughs() -> None:
    acc = cycloidal()
    config = IDENTITY.model_copy(update={"crest_asymmetry": 0.2})
    linear = LiquidTruth(MODEL, IDENTITY).simulate(acc, DT)
    skewed = LiquidTruth(MODEL, config).simulate(acc, DT)
    np.testing.assert_allclose(skewed, linear + 0.2 * linear**2 / EXAMPLE_TANK.fill_height,
                               atol=1e-12)


def test_online_twin_follows_positions_like_the_offline_run() -> None:
    # Positions at about 4 ms with ±0.4 ms jitter, as the servo reports them; the twin's η at the
    # sample times must match the offline run on the exact acceleration.
    truth = LiquidTruth(MODEL)
    duration, distance = 1.2, 0.4
    rng = np.random.default_rng(3)
    times = np.arange(0, 3.0, DT) + rng.uniform(-4e-4, 4e-4, round(3.0 / DT))
    times[0] = 0.0
    u = np.clip(times / duration, 0, 1)
    s = distance * (u - np.sin(2 * np.pi * u) / (2 * np.pi))
    twin = LiquidTwin(truth)
    t0 = 10_000_000_000
    online = []
    for t, x in zip(times, s, strict=True):
        twin.add_motion(t0 + round(t * 1e9), float(x))
        online.append(twin.eta_at(t0 + round(t * 1e9)))
    grid = np.arange(0, 3.0, DT / 4)
    acc = np.where(grid <= duration, 2 * np.pi * distance / duration**2
                   * np.sin(2 * np.pi * grid / duration), 0.0)
    offline = np.interp(times, grid, truth.simulate(acc, DT / 4))
    peak = np.max(np.abs(offline))
    assert np.max(np.abs(np.array(online) - offline)) < 0.02 * peak


def test_online_twin_estimates_a_parabola_exactly() -> None:
    twin = LiquidTwin(LiquidTruth(MODEL, IDENTITY.model_copy(update={"delay_s": 0.02})))
    t0, a = 5_000_000_000, 1.25
    for k in range(30):
        t = k * 0.004 + (0.0003 if k % 3 else 0.0)
        twin.add_motion(t0 + round(t * 1e9), 0.5 * a * t**2)
    estimates = [acc for _, acc in twin._acc][1:]  # the first is the rest before the motion
    np.testing.assert_allclose(estimates, a, rtol=1e-6)


def _braking_motion(twin: LiquidTwin, t0: int, until_s: float, after_s: float = 0.0) -> None:
    """A flask accelerating at 2 m/s² for 0.2 s, then braking at −2 m/s² to rest at 0.4 s,
    sampled every 4 ms, from `after_s` until `until_s` (s)."""
    for k in range(round(after_s / DT), round(until_s / DT)):
        t = k * DT
        s = t * t if t < 0.2 else 0.04 + 0.4 * (t - 0.2) - (t - 0.2) ** 2 if t < 0.4 else 0.08
        twin.add_motion(t0 + round(t * 1e9), s)


def test_a_frame_asked_for_during_a_stall_waits_for_the_motion() -> None:
    # The emulator's ticks stop at 0.3 s, mid-brake (a host stall); a frame is wanted at 0.55 s.
    t0, frame = 10_000_000_000, 10_000_000_000 + 550_000_000
    complete = LiquidTwin(LiquidTruth(MODEL))
    _braking_motion(complete, t0, 1.0)
    truth_at_frame = complete.eta_at(frame)

    impatient = LiquidTwin(LiquidTruth(MODEL))
    _braking_motion(impatient, t0, 0.3)
    held = impatient.eta_at(frame)  # the brake held for the stall: not the liquid's η
    assert abs(held - truth_at_frame) > 0.5 * abs(truth_at_frame)

    patient = LiquidTwin(LiquidTruth(MODEL), wait_for_motion_s=10.0)
    _braking_motion(patient, t0, 0.3)
    answers: list[float] = []
    camera = threading.Thread(target=lambda: answers.append(patient.eta_at(frame)))
    camera.start()
    camera.join(0.2)
    assert camera.is_alive()  # still waiting: the motion does not cover the frame yet
    _braking_motion(patient, t0, 1.0, after_s=0.3)  # the ticks catch up
    camera.join(10.0)
    assert answers == [truth_at_frame]


def test_a_wait_for_the_motion_gives_up_on_a_controller_that_stopped() -> None:
    t0, frame = 10_000_000_000, 10_000_000_000 + 550_000_000
    held = LiquidTwin(LiquidTruth(MODEL))
    _braking_motion(held, t0, 0.3)
    patient = LiquidTwin(LiquidTruth(MODEL), wait_for_motion_s=0.05)
    _braking_motion(patient, t0, 0.3)
    assert patient.eta_at(frame) == held.eta_at(frame)
    with pytest.raises(ValueError, match="wait_for_motion_s"):
        LiquidTwin(LiquidTruth(MODEL), wait_for_motion_s=-1.0)


def test_twin_ignores_repeated_samples_and_rejects_non_finite_positions() -> None:
    twin = LiquidTwin(LiquidTruth(MODEL))
    twin.add_motion(1_000, 0.0)
    twin.add_motion(1_000, 0.5)
    assert len(twin._positions) == 1
    with pytest.raises(ValueError, match="s_m must be finite"):
        twin.add_motion(2_000, float("nan"))
    assert twin.eta_at(10_000_000) == 0.0


def test_bad_truth_config_names_the_field() -> None:
    with pytest.raises(ValidationError, match="damping_scale"):
        LiquidTruthConfig(damping_scale=-1.0)
    with pytest.raises(ValidationError, match="delay_s"):
        LiquidTruthConfig(delay_s=float("inf"))


def test_default_truth_gives_the_seed_table1_order_of_mismatch() -> None:
    figures = {k: mean for k, (mean, _) in table1(LiquidTruth(MODEL), MODEL,
                                                  mixed_profiles(32), DT).items()}
    print("analytic vs twin (seed Table 1: MAE 1.0 mm, RMSE 1.4 mm, max 4.2 mm, P2P 6.1 %):",
          {k: round(v, 2) for k, v in figures.items()})
    assert 0.7 < figures["mae_mm"] < 1.5
    assert 1.0 < figures["rmse_mm"] < 2.0
    assert 2.5 < figures["max_error_mm"] < 6.0
    assert 3.0 < figures["p2p_percent"] < 10.0  # the model overestimates the peaks
    assert figures["rmse_mm"] > figures["mae_mm"]


def test_on_the_planning_modules_campaign_recipes_the_mismatch_scales_with_the_slosh() -> None:
    figures = {k: mean for k, (mean, _) in table1(LiquidTruth(MODEL), MODEL,
                                                  campaign_profiles(24), DT).items()}
    # Gentler recipes slosh less, and the errors shrink with them: the seed's MAE is 0.46 of its
    # mean |η|, and its P2P ratio +6.1 %.
    assert 0.3 < figures["mae_mm"] / figures["eta_mean_mm"] < 0.8
    assert 2.0 < figures["p2p_percent"] < 10.0


def test_the_online_twin_s_float_steps_agree_with_the_truth_s_array_steps() -> None:
    # Hardening and large states (η₀ near the fill height) exercise every term of the derivative.
    truth = LiquidTruth(MODEL, LiquidTruthConfig(hardening=2.0))
    modes = _ScalarModes(truth)
    rng = np.random.default_rng(11)
    for dt in (0.0015, 0.002, 0.0055):  # one step, and a step split in three
        state = rng.normal(0.0, 0.01, (MODEL.n_modes, 2))
        a0, a1 = rng.normal(0.0, 3.0, 2)
        x, v = modes.step(state[:, 0].tolist(), state[:, 1].tolist(), a0, a1, dt)
        np.testing.assert_allclose(np.column_stack((x, v)), truth.step(state, a0, a1, dt),
                                   rtol=1e-12, atol=1e-15)


def test_the_online_acceleration_is_the_least_squares_parabola_of_the_window() -> None:
    twin = LiquidTwin(LiquidTruth(MODEL), window=7)
    rng = np.random.default_rng(5)
    t0 = 7_000_000_000
    times = t0 + np.cumsum(rng.integers(3_000_000, 5_000_000, 40))
    positions = 0.3 + np.cumsum(rng.normal(0.0, 1e-3, 40))
    for t, s in zip(times, positions, strict=True):
        twin.add_motion(int(t), float(s))
    estimates = [acc for _, acc in twin._acc][1:]
    expected = [2.0 * np.polyfit((times[k:k + 7] - times[k + 3]) * 1e-9, positions[k:k + 7], 2)[0]
                for k in range(40 - 6)]
    np.testing.assert_allclose(estimates, expected, rtol=1e-7)
