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
from plans.settling.identify import FitHistory, FlaskFit, fit_flask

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
