"""Active settling of a slosh too large for the linear model (`plans.settling.decide`): a shallow
fill's first mode hardens with amplitude, the Kalman filter on the linear model cannot explain
the frames, and the damping move is planned on their own free-decay fit instead; and the flask
fit of such a record is kept from biasing the gain (`plans.settling.identify.FitHistory`)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.twin.liquid import LiquidTruth, LiquidTruthConfig
from plans.models import EXAMPLE_TANK, MSDModel
from plans.models.scaled import ScaledMSDModel
from plans.profiles.trapezoid import trapezoid
from plans.recipe import Limits
from plans.settling.decide import decide
from plans.settling.identify import FitHistory, FlaskFit, fit_decay, fit_flask
from plans.settling.observer import ModalObserver

MODEL = MSDModel(tank=EXAMPLE_TANK)
DT = 0.004
CAMERA_DT = 1 / 180
THRESHOLD_M = 5e-4
SLOSHIER = LiquidTruthConfig(gain_scale=1.2, frequency_scale=0.95)


def test_the_free_decay_fit_gives_the_oscillations_value_and_rate() -> None:
    """On a clean damped cosine the fit's η and dη/dt at any instant are the closed form's."""
    omega_d, sigma, phase, amplitude = 18.0, 0.4, 0.7, 0.02
    t = np.arange(108) * CAMERA_DT
    eta = amplitude * np.exp(-sigma * t) * np.cos(omega_d * t + phase) + 0.001
    decay = fit_decay(t, eta, float(MODEL.omega[0]), float(MODEL.zeta[0] * MODEL.omega[0]))
    assert decay is not None and decay.r2 > 0.9999
    assert decay.omega_d == pytest.approx(omega_d, rel=1e-4)
    assert decay.offset_m == pytest.approx(0.001, abs=1e-6)
    at = 0.55
    value, rate = decay.oscillation_at(at)
    envelope = amplitude * np.exp(-sigma * at)
    assert value == pytest.approx(envelope * np.cos(omega_d * at + phase), abs=1e-7)
    assert rate == pytest.approx(-envelope * (sigma * np.cos(omega_d * at + phase)
                                              + omega_d * np.sin(omega_d * at + phase)), abs=1e-5)


def _hardened_free_decay(amplitude_m: float, seconds: float) -> tuple[LiquidTruth, np.ndarray,
                                                                      np.ndarray]:
    """The sloshier twin's liquid ringing freely from a first-mode wave of about `amplitude_m`:
    its state after `seconds`, and the camera's noisy frames of the last 0.6 s."""
    truth = LiquidTruth(MODEL, SLOSHIER)
    state = truth.zero_state()
    state[0, 0] = amplitude_m / truth.gain[0]  # released from rest at that height
    n = round(seconds / DT)
    states = [state]
    for _ in range(n):
        state = truth.step(state, 0.0, 0.0, DT)
        states.append(state)
    eta = np.array([truth.eta(s) for s in states])
    t = np.arange(eta.size) * DT
    frame_t = np.arange(t[-1] - 0.6, t[-1] + 1e-9, CAMERA_DT)
    frames = np.interp(frame_t, t, eta) + np.random.default_rng(5).normal(0.0, 1e-4,
                                                                          frame_t.size)
    return truth, state, frames


def _after_the_move(truth: LiquidTruth, state: np.ndarray, lead_s: float,
                    acc: np.ndarray) -> float:
    """The truth's η amplitude (m, half peak-to-peak over 1 s) once the move, `lead_s` after the
    last frame, has run and the flask is still again."""
    drive = np.concatenate([np.zeros(round(lead_s / DT)), acc, np.zeros(round(1.0 / DT))])
    eta = []
    for k in range(drive.size - 1):
        state = truth.step(state, drive[k], drive[k + 1], DT)
        eta.append(truth.eta(state))
    return 0.5 * float(np.ptp(eta[-round(1.0 / DT):]))


def test_a_large_hardened_slosh_is_damped_on_its_own_free_decay() -> None:
    """A 25 mm wave in the 17 mm fill: the linear model's filter calls the estimate poor, the
    frames' free-decay fit still plans a move, and that move takes most of the wave away on the
    twin's own (nonlinear) liquid, where waiting would take many seconds."""
    model = ScaledMSDModel(tank=EXAMPLE_TANK, frequency_scale=0.95, damping_scale=0.55,
                           gain_scale=1.2)  # the fitted flask of small records
    truth, state, frames = _hardened_free_decay(0.025, 1.0)
    before = 0.5 * float(np.ptp(frames))
    assert not ModalObserver(model, CAMERA_DT).run(frames).reliable(THRESHOLD_M / 2)
    lead_s = 0.3
    decision = decide(model, frames, CAMERA_DT, threshold_m=THRESHOLD_M, lead_s=lead_s,
                      limits=Limits())
    assert decision.move is not None, decision.reason
    assert decision.reason.startswith("damp on the free decay"), decision.reason
    recipe = decision.move.recipe
    assert abs(recipe.s[-1]) < 1e-9 and abs(recipe.v[-1]) < 1e-9  # back to the same pose
    after = _after_the_move(truth, state, lead_s, np.asarray(recipe.a))
    assert after < 0.3 * before, (after, before)  # the linear filter's state: 0.45


def test_a_large_slosh_that_is_not_one_clean_mode_still_waits() -> None:
    """Large frames that no damped oscillation of the first mode explains (two tones beating)
    are not damped on: the estimate is poor, and the answer is to wait."""
    t = np.arange(108) * CAMERA_DT
    omega = float(MODEL.omega[0])
    frames = 0.01 * (np.cos(omega * t) + np.cos(1.6 * omega * t + 1.0))
    decision = decide(MODEL, frames, CAMERA_DT, threshold_m=THRESHOLD_M, lead_s=0.3)
    assert decision.move is None and decision.reason.startswith("wait: poor estimate")


def _trial_record(truth: LiquidTruth, acc: np.ndarray, tail_s: float = 1.3,
                  delay_s: float = 0.056) -> tuple[np.ndarray, np.ndarray]:
    eta = truth.simulate(np.concatenate([np.zeros(round(delay_s / DT)), acc,
                                         np.zeros(round(tail_s / DT))]), DT)
    t = np.arange(0.0, (eta.size - 1) * DT, CAMERA_DT)
    frames = np.interp(t, np.arange(eta.size) * DT, eta)
    return t, frames + np.random.default_rng(6).normal(0.0, 1e-4, t.size)


def test_a_large_sloshs_fit_does_not_set_the_gain() -> None:
    """A 1.2 s trapezoid sloshes the sloshier twin's 17 mm fill to over 20 mm: the hardening
    detunes it, and its fit's gain comes out far below the 1.2 that a gentle move's record
    gives. The history takes the nominal gain while it has only such
    fits, and the gentle fit's once it has one."""
    truth = LiquidTruth(MODEL, SLOSHIER)
    limits = Limits()
    harsh = np.asarray(trapezoid(0.6, 1.2, limits=limits).a)
    rough = fit_flask(MODEL, harsh, DT, *_trial_record(truth, harsh), harsh.size * DT)
    assert rough is not None and not rough.linear and rough.gain_scale < 0.9
    gentle = np.asarray(trapezoid(0.15, 1.2, 0.5, limits=limits).a)
    linear = fit_flask(MODEL, gentle, DT, *_trial_record(truth, gentle), gentle.size * DT)
    assert linear is not None and linear.linear
    assert linear.gain_scale == pytest.approx(1.2, rel=0.05)
    history = FitHistory()
    history.add(rough)
    current = history.current
    assert current is not None and current.gain_scale == 1.0
    assert current.frequency_scale == rough.frequency_scale  # its tail is small: kept
    history.add(linear)
    history.add(rough)
    assert history.current == linear


def test_the_history_keeps_the_last_fits_of_each_kind() -> None:
    history = FitHistory(keep=2)
    assert history.empty and history.current is None
    for gain in (0.5, 0.6, 0.7):
        history.add(FlaskFit(1.0, 0.5, gain, 0.05, 0.9, linear=False))
    assert not history.empty and len(history.rough) == 2
    for gain in (1.1, 1.2, 1.3):
        history.add(FlaskFit(1.0, 0.5, gain, 0.05, 0.99))
    current = history.current
    assert current is not None and current.gain_scale == pytest.approx(1.25)
