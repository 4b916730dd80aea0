"""The flask fit of active settling (`plans.settling.identify`): from one trial's commanded
accelerations and the noisy η the camera saw, it recovers the first mode's frequency, damping
and gain scalings and the delay a record was made with, and declines records that say too
little."""

from __future__ import annotations

import numpy as np
import pytest

from plans.models import EXAMPLE_TANK, MSDModel
from plans.models.scaled import ScaledMSDModel
from plans.ocp import OCPProblem, plan
from plans.settling.damping import envelope, plan_damping_move
from plans.settling.identify import FitHistory, FlaskFit, fit_flask, fit_move_response

MODEL = MSDModel(tank=EXAMPLE_TANK)
DT = 0.004
CAMERA_DT = 1 / 180


def _record(truth: MSDModel, delay_s: float, tail_s: float = 1.4, noise_m: float = 1e-4,
            distance: float = 0.6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A fast move's accelerations, and the frames (times s, η m) of `truth` answering them
    `delay_s` late, through the move and `tail_s` after it."""
    recipe = plan(OCPProblem(goal="time", distance=distance, eta_max=0.005, settle=0.0))
    acc = np.asarray(recipe.a)
    lag = round(delay_s / DT)
    eta = truth.simulate(np.concatenate([np.zeros(lag), acc, np.zeros(round(tail_s / DT))]), DT)
    t = np.arange(0.0, (eta.size - 1) * DT, CAMERA_DT)
    y = np.interp(t, np.arange(eta.size) * DT, eta)
    return acc, t, y + np.random.default_rng(4).normal(0.0, noise_m, t.size)


@pytest.mark.parametrize(("frequency", "damping", "gain", "delay"),
                         [(1.0, 0.55, 0.93, 0.056), (0.95, 0.55, 1.2, 0.056),
                          (1.08, 1.3, 1.0, 0.012)])
def test_the_fit_recovers_the_scalings_and_the_delay_a_record_was_made_with(
        frequency: float, damping: float, gain: float, delay: float) -> None:
    truth = ScaledMSDModel(tank=EXAMPLE_TANK, frequency_scale=frequency, damping_scale=damping,
                           gain_scale=gain)
    acc, t, y = _record(truth, delay)
    fit = fit_flask(MODEL, acc, DT, t, y, acc.size * DT)
    assert fit is not None
    assert fit.frequency_scale == pytest.approx(frequency, rel=0.005)
    assert fit.damping_scale == pytest.approx(damping, rel=0.1)
    assert fit.gain_scale == pytest.approx(gain, rel=0.02)
    assert fit.delay_s == pytest.approx(delay, abs=0.003)
    assert fit.r2 > 0.99
    model = fit.model(MODEL)
    assert model.omega[0] == pytest.approx(truth.omega[0], rel=0.005)


def test_a_record_too_quiet_or_too_short_is_not_fitted() -> None:
    acc, t, y = _record(MODEL, 0.03)
    assert fit_flask(MODEL, acc, DT, t, y * 0.05, acc.size * DT) is None  # tail below 0.5 mm
    acc, t, y = _record(MODEL, 0.03, tail_s=0.4)
    assert fit_flask(MODEL, acc, DT, t, y, acc.size * DT) is None  # tail under 1.5 periods


def test_frames_the_motion_does_not_explain_are_not_fitted() -> None:
    acc, t, y = _record(MODEL, 0.03)
    shuffled = np.random.default_rng(1).permutation(y)
    assert fit_flask(MODEL, acc, DT, t, shuffled, acc.size * DT) is None


def test_the_history_is_the_median_of_the_last_fits() -> None:
    history = FitHistory(keep=3)
    assert history.current is None
    for k, delay in enumerate((0.9, 0.05, 0.06, 0.055)):  # the outlier ages out
        history.add(FlaskFit(1.0 + k / 100, 0.5, 0.9, delay, 0.99))
    current = history.current
    assert current is not None
    assert current.delay_s == pytest.approx(0.055) and current.frequency_scale == 1.02


def _damping_response(truth: MSDModel, late_s: float, noise_m: float = 1e-4,
                      wave: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, object]:
    """The model's state `wave` × after the fast move, a damping move planned on the nominal
    model from it, and the frames (times s from the planned start, η m) of `truth` showing the
    same wave to the camera and feeling the move `late_s` late."""
    recipe = plan(OCPProblem(goal="time", distance=0.6, eta_max=0.005, settle=0.0))
    _, state = MODEL.simulate(np.asarray(recipe.a), DT, return_state=True)
    state = wave * state
    move = plan_damping_move(MODEL, state, threshold_m=2.5e-4)
    assert move is not None
    acc = np.asarray(move.recipe.a)
    # The camera sees η, so the truth's modes hold the same η: x scaled by the gains' ratio.
    truth_state = state * MODEL.eta_gain[:, None] / truth.eta_gain[:, None]
    drive = np.concatenate([np.zeros(round(late_s / DT)), acc, np.zeros(round(0.6 / DT))])
    eta = truth.simulate(drive, DT, initial_state=truth_state)
    t = np.arange(0.0, (eta.size - 1) * DT, CAMERA_DT)
    y = np.interp(t, np.arange(eta.size) * DT, eta)
    return state, acc, t, y + np.random.default_rng(6).normal(0.0, noise_m, t.size)


@pytest.mark.parametrize(("gain", "late_s"), [(1.0, 0.0), (1.2, 0.0), (0.85, 0.0),
                                              (1.0, 0.012), (1.2, 0.008)])
def test_a_moves_response_measures_the_flasks_gain_and_how_late_it_answered(
        gain: float, late_s: float) -> None:
    """A flask whose η answers the move `gain` × as much as the model says, `late_s` later:
    the frames through and after the move give both (the shift's first-order term is exact
    to about a tenth of its square over the period's)."""
    truth = ScaledMSDModel(tank=EXAMPLE_TANK, gain_scale=gain)
    state, acc, t, y = _damping_response(truth, late_s)
    response = fit_move_response(MODEL, state, acc, DT, t, y)
    assert response is not None
    assert response.gain_ratio == pytest.approx(gain, rel=0.04)
    assert response.shift_s == pytest.approx(late_s, abs=0.002)
    assert response.r2 > 0.95


def test_a_moves_measured_start_is_not_taken_for_the_liquids_lateness() -> None:
    """The arm sent the move 12 ms late (its start-up, timed): that is given, and the liquid
    itself answered on time."""
    truth = ScaledMSDModel(tank=EXAMPLE_TANK, gain_scale=1.1)
    state, acc, t, y = _damping_response(truth, 0.012)
    response = fit_move_response(MODEL, state, acc, DT, t, y, move_start_s=0.012)
    assert response is not None
    assert response.shift_s == pytest.approx(0.0, abs=0.002)
    assert response.gain_ratio == pytest.approx(1.1, rel=0.02)


def test_a_move_planned_on_the_measured_gain_leaves_far_less_of_the_wave() -> None:
    """The point of measuring: on a flask 20 % higher than the model, the nominal move leaves
    a fifth of the wave; the move planned on the gain its response gave leaves a fraction."""
    truth = ScaledMSDModel(tank=EXAMPLE_TANK, gain_scale=1.2)
    state, acc, t, y = _damping_response(truth, 0.0, noise_m=0.0)
    response = fit_move_response(MODEL, state, acc, DT, t, y)
    assert response is not None
    nominal_left = float(np.max(np.abs(y[t > acc.size * DT + 0.1])))
    fitted = ScaledMSDModel(tank=EXAMPLE_TANK, gain_scale=response.gain_ratio)
    # The same wave, seen by the camera, now read through the measured gain.
    fitted_state = state * MODEL.eta_gain[:, None] / fitted.eta_gain[:, None]
    move = plan_damping_move(fitted, fitted_state, threshold_m=2.5e-4)
    assert move is not None
    truth_state = state * MODEL.eta_gain[:, None] / truth.eta_gain[:, None]
    eta = truth.simulate(np.concatenate([np.asarray(move.recipe.a), np.zeros(150)]), DT,
                         initial_state=truth_state)
    fitted_left = float(np.max(np.abs(eta[-100:])))
    assert nominal_left > 0.1 * envelope(MODEL, state)  # the nominal move's miss is real
    assert fitted_left < 0.25 * nominal_left


def test_frames_a_move_did_not_shape_give_no_response() -> None:
    """Frames that only decay freely, as the model says (the move was never run), or a move
    too small to see beside the camera's noise, say nothing of the gain."""
    state, acc, t, _ = _damping_response(MODEL, 0.0)
    free = MODEL.simulate(np.zeros(t.size), CAMERA_DT, initial_state=state)
    free += np.random.default_rng(7).normal(0.0, 1e-4, t.size)
    assert fit_move_response(MODEL, state, acc, DT, t, free) is None
    tiny_state, tiny_acc, t2, y2 = _damping_response(MODEL, 0.0, wave=0.02)
    assert fit_move_response(MODEL, tiny_state, tiny_acc, DT, t2, y2) is None
