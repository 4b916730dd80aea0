"""Active settling: the modal observer recovers a known state from noisy η, and the damping move
planned from it leaves the model's η below the threshold, within every limit."""

from __future__ import annotations

import numpy as np
import pytest

from plans.models import EXAMPLE_TANK, MSDModel
from plans.ocp import OCPProblem, plan
from plans.recipe import Limits
from plans.settling.damping import envelope, free_decay_time, plan_damping_move
from plans.settling.observer import ModalObserver

MODEL = MSDModel(tank=EXAMPLE_TANK)
CAMERA_DT = 1 / 180


def _state_after_fast_move() -> np.ndarray:
    """The modal state (n_modes, 2) at the end of the 0.6 m time-optimal move, no settle."""
    recipe = plan(OCPProblem(goal="time", distance=0.6, eta_max=0.005, settle=0.0))
    _, state = MODEL.simulate(np.asarray(recipe.a), recipe.dt, return_state=True)
    return state


def _mode_amplitudes(state: np.ndarray) -> np.ndarray:
    """Each mode's η amplitude (m)."""
    return MODEL.eta_gain * np.hypot(state[:, 0], state[:, 1] / MODEL.omega)


def test_the_observer_recovers_a_known_modal_state_from_noisy_eta() -> None:
    start = _state_after_fast_move()
    n = 270  # 1.5 s of camera frames
    eta, truth = MODEL.simulate(np.zeros(n), CAMERA_DT, initial_state=start, return_state=True)
    rng = np.random.default_rng(3)
    noise = 1e-4
    measured = eta + rng.normal(0.0, noise, n)
    measured[rng.random(n) < 0.1] = np.nan  # dropped frames are predicted through
    estimate = ModalObserver(MODEL, CAMERA_DT, measurement_std_m=noise,
                             process_std=0.0).run(measured)
    first = _mode_amplitudes(truth)[0]
    np.testing.assert_allclose(estimate.state[0], truth[0],
                               atol=0.03 * np.abs(truth[0]).max())
    assert np.max(np.abs(_mode_amplitudes(estimate.state) - _mode_amplitudes(truth))) \
        < 0.03 * first
    assert abs(estimate.eta_m - eta[-1]) < noise
    assert estimate.reliable(max_eta_std_m=noise)
    assert 0.3 < estimate.nis < 3.0


def test_the_observer_flags_data_its_model_cannot_explain() -> None:
    n = 270
    t = np.arange(n) * CAMERA_DT
    measured = 0.002 * np.sign(np.sin(2 * np.pi * 7.0 * t))  # a square wave, not sloshing
    estimate = ModalObserver(MODEL, CAMERA_DT, measurement_std_m=1e-4).run(measured)
    assert not estimate.reliable(max_eta_std_m=1e-3)
    silent = ModalObserver(MODEL, CAMERA_DT).run(np.full(n, np.nan))
    assert silent.updates == 0 and not silent.reliable(max_eta_std_m=1.0)


def test_bad_observer_input_is_refused() -> None:
    observer = ModalObserver(MODEL, CAMERA_DT)
    with pytest.raises(ValueError, match="acc has shape"):
        observer.run(np.zeros(10), np.zeros(9))
    with pytest.raises(ValueError, match="dt must be"):
        ModalObserver(MODEL, 0.0)


@pytest.mark.parametrize("distance", [0.0, -0.6])
def test_a_damping_move_leaves_the_models_eta_below_the_threshold(distance: float) -> None:
    """From the state the observer would give, the move ends where asked, within the limits,
    and the model's η after it stays below the threshold for good."""
    start = _state_after_fast_move()
    threshold = 0.0005
    assert envelope(MODEL, start) > 5 * threshold
    limits = Limits()
    move = plan_damping_move(MODEL, start, threshold_m=threshold, distance=distance,
                             limits=limits, max_excursion=0.05)
    assert move is not None
    s, v, a = (np.asarray(x) for x in move.recipe.arrays)
    assert s[-1] == pytest.approx(distance, abs=1e-12) and v[-1] == 0.0 and a[-1] == 0.0
    assert np.max(np.abs(a)) <= limits.a_max
    assert np.max(np.abs(np.diff(a))) / limits.dt <= limits.j_max
    assert np.max(np.abs(v)) <= limits.v_max
    assert min(0.0, distance) - 0.05 <= s.min() and s.max() <= max(0.0, distance) + 0.05
    after = MODEL.simulate(np.concatenate([a, np.zeros(2000)]), limits.dt, initial_state=start)
    assert np.max(np.abs(after[len(a):])) <= threshold
    assert move.envelope_after_m <= threshold
    if distance == 0.0:
        # Returning to the same pose, the move is far shorter than waiting would be.
        assert move.duration_s < 0.2 * move.free_decay_s
        assert move.worth_it


def test_free_decay_time_matches_the_first_modes_envelope() -> None:
    state = np.zeros((MODEL.n_modes, 2))
    state[0, 0] = 0.004 / MODEL.eta_gain[0]
    expected = np.log(0.004 / 0.0005) / (MODEL.zeta[0] * MODEL.omega[0])
    assert free_decay_time(MODEL, state, 0.0005) == pytest.approx(expected, rel=1e-9)
    assert free_decay_time(MODEL, np.zeros((MODEL.n_modes, 2)), 0.0005) == 0.0


def _frames_after_fast_move(seconds: float, rng: np.random.Generator) -> np.ndarray:
    n = round(seconds / CAMERA_DT)
    eta = MODEL.simulate(np.zeros(n), CAMERA_DT, initial_state=_state_after_fast_move())
    return eta + rng.normal(0.0, 1e-4, n)


def test_the_decision_damps_when_the_estimate_is_good() -> None:
    from plans.settling.decide import decide

    frames = _frames_after_fast_move(0.3, np.random.default_rng(5))
    decision = decide(MODEL, frames, CAMERA_DT, threshold_m=0.0005, lead_s=0.02)
    assert decision.move is not None, decision.reason
    assert decision.reason.startswith("damp")


def test_the_decision_falls_back_to_waiting_when_the_camera_goes_silent() -> None:
    from plans.settling.decide import decide

    frames = _frames_after_fast_move(0.3, np.random.default_rng(6))
    frames[10:] = np.nan  # the camera stops after 10 frames
    decision = decide(MODEL, frames, CAMERA_DT, threshold_m=0.0005, lead_s=0.02)
    assert decision.move is None and "camera silent" in decision.reason
    assert decide(MODEL, [], CAMERA_DT, threshold_m=0.0005, lead_s=0.0).move is None


def test_the_decision_falls_back_to_waiting_on_frames_the_model_cannot_explain() -> None:
    from plans.settling.decide import decide

    t = np.arange(60) * CAMERA_DT
    frames = 0.003 * np.sign(np.sin(2 * np.pi * 9.0 * t))
    decision = decide(MODEL, frames, CAMERA_DT, threshold_m=0.0005, lead_s=0.02)
    assert decision.move is None and "poor estimate" in decision.reason
