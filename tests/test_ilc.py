"""Learning across trials on the twin's liquid truth (the planner never sees it): the fitted
error model (the default) and the tightened limit for the time goal, the fitted model for slosh,
and limits that hold whatever the measurement says (hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from drivers.twin.liquid import LiquidTruth, LiquidTruthConfig
from plans.ilc import (
    ErrorModelFit,
    FitTrial,
    LearningLoop,
    LearnSpec,
    hidden_peak,
    identify,
    measured_cost,
)
from plans.models import EXAMPLE_TANK, MSDModel
from plans.models.scaled import ScaledMSDModel
from plans.ocp import OCPProblem
from plans.ocp.feasibility import min_peak, prediction_for
from plans.ocp.prediction import hit_endpoints
from plans.recipe import Limits, Recipe

MODEL = MSDModel(tank=EXAMPLE_TANK)
SLOSHIER = LiquidTruthConfig(gain_scale=1.2, frequency_scale=0.95)
DT = 0.004


def _measure(truth: LiquidTruth, recipe: Recipe, settle_s: float = 1.0) -> np.ndarray:
    a = np.concatenate([np.asarray(recipe.a), np.zeros(round(settle_s / DT))])
    return truth.simulate(a, DT)


def _run(loop: LearningLoop, truth: LiquidTruth) -> list:
    recipe = loop.first_plan()
    while True:
        step = loop.observe(_measure(truth, recipe))
        if step.done:
            return loop.records
        recipe = step.next_recipe


def shortest_true_duration(truth: LiquidTruth, eta_max: float = 0.005) -> float:
    """The shortest duration (s) at which the calmest motion the model knows (its min-peak
    motion) keeps the twin's true peak, over the motion and a 1 s window, under eta_max: a
    bisection on the number of samples, from the truth."""
    problem = OCPProblem(goal="time", distance=0.6, eta_max=eta_max)
    prediction = prediction_for(problem)

    def true_peak(n: int) -> float:
        acc = hit_endpoints(min_peak(problem, n, prediction).acc, DT, 0.6)
        padded = np.concatenate([acc, np.zeros(problem.settle_samples)])
        return float(np.max(np.abs(truth.simulate(padded, DT))))

    low, high = 250, 600  # 1.0 s fails, 2.4 s passes (checked below)
    assert true_peak(low) > eta_max >= true_peak(high)
    while high - low > 1:
        mid = (low + high) // 2
        low, high = (low, mid) if true_peak(mid) <= eta_max else (mid, high)
    return high * DT


def test_the_tightened_limit_on_a_sloshier_flask_lands_in_the_band_near_its_bound() -> None:
    """`correction = "limit"`: the plans stay the nominal model's motions, so the bound it is
    held to is the bisection over those."""
    truth = LiquidTruth(MODEL, SLOSHIER)
    spec = LearnSpec(target="time", eta_max=0.005, trials=5, correction="limit")
    records = _run(LearningLoop(spec, MODEL), truth)
    first, later = records[0], records[1:4]
    assert first.measured_peak_m > 0.005  # planned on the model it has: it under-predicts
    assert first.duration_s == pytest.approx(1.272)
    assert any(0.00475 <= r.measured_peak_m <= 0.005 for r in later)
    assert all(r.measured_peak_m <= 0.00525 for r in later)
    final = records[-1]
    assert final.in_band and final.action == "converged"
    bound = shortest_true_duration(truth)
    assert abs(final.duration_s - bound) <= 0.03 * bound


def test_a_window_with_a_hole_that_could_hide_a_crest_is_not_stopped_on() -> None:
    """On the default flask the nominal plan measures in the band. With 100 ms lost across its
    peak (the camera dropped frames) a crest above the limit could be hiding there: the loop
    learns from the trial and goes on. A 12 ms hole (two frames) across the peak, or a 40 ms
    one across a zero crossing of the sloshing after the motion, is stopped on."""
    loop = LearningLoop(LearnSpec(target="time"), MODEL)
    recipe = loop.first_plan()
    eta = _measure(LiquidTruth(MODEL), recipe)
    top = int(np.argmax(np.abs(eta)))
    after = eta[recipe.n_samples + 50:]
    crossing = recipe.n_samples + 50 + int(np.flatnonzero(np.diff(np.sign(after)))[0])
    short, quiet, across = eta.copy(), eta.copy(), eta.copy()
    short[top - 1: top + 2] = np.nan
    quiet[crossing - 4: crossing + 5] = np.nan
    across[top - 12: top + 13] = np.nan
    for window in (short, quiet):
        assert loop.assess(window).stop == ("converged", "measured peak within the band")
    step = loop.observe(across)
    assert step.record.in_band and not step.done and step.next_recipe is not None
    assert "not stopped on: a hole in the measured window could hide" in step.record.action


def test_the_hidden_peak_of_a_sampled_cosine_is_its_amplitude() -> None:
    """A cosine of amplitude 2 mm at 3 Hz with a hole centred on its crest: the bound from the
    edges is the amplitude itself; a hole of half a period or more could hide anything."""
    omega, dt = 2 * np.pi * 3.0, 0.004
    t = np.arange(-0.5, 0.5, dt)
    eta = 0.002 * np.cos(omega * t)
    centre = int(np.argmin(np.abs(t)))
    holed = eta.copy()
    holed[centre - 10: centre + 11] = np.nan  # 84 ms between the frames either side
    assert hidden_peak(holed, omega, dt) == pytest.approx(0.002, rel=1e-9)
    assert hidden_peak(eta, omega, dt) == 0.0
    holed[centre - 30: centre + 31] = np.nan  # 248 ms: more than half a period
    assert hidden_peak(holed, omega, dt) == np.inf


def test_the_fitted_model_is_the_default_correction_for_both_goals() -> None:
    assert LearnSpec(target="time").method == "model"
    assert LearnSpec(target="slosh", duration=1.5).method == "model"
    assert LearnSpec(target="time", correction="limit").method == "limit"


@pytest.mark.parametrize("correction", ["limit", "model"])
def test_on_a_flask_that_sloshes_less_the_first_trial_may_already_be_in_the_band(
        correction: str) -> None:
    spec = LearnSpec(target="time", correction=correction)
    records = _run(LearningLoop(spec, MODEL), LiquidTruth(MODEL))
    assert records[-1].in_band and records[-1].measured_peak_m <= 0.005
    assert len(records) <= 4


def test_the_time_loop_on_the_fitted_model_lands_in_the_band_on_a_linear_flask() -> None:
    """`correction = "model"` for the time goal: each re-plan changes the duration, so the fit
    takes trials of different lengths (it once failed on the third trial for that); on a flask
    the scalings describe exactly, the fitted plan lands in the band and the loop stops there."""
    linear = LiquidTruth(MODEL, SLOSHIER.model_copy(update={"hardening": 0.0,
                                                             "crest_asymmetry": 0.0}))
    loop = LearningLoop(LearnSpec(target="time", eta_max=0.005, trials=5, correction="model"),
                        MODEL)
    records = _run(loop, linear)
    assert len({r.duration_s for r in records}) >= 2
    assert records[-1].in_band and records[-1].action == "converged"
    assert len(records) <= 3


def test_the_time_loop_on_the_fitted_model_beats_the_models_own_calmest_motions() -> None:
    """On the hardening sloshier flask the fitted model under-predicts the plan's peak by a few
    per cent; the limit is tightened on the fitted model, and the loop lands in the band at a
    duration shorter than any of the nominal model's min-peak motions can keep under 5 mm. The
    first fitted plan is made for the limit whose fitted crest is the band's middle: planned
    for the band's middle itself, it measured 5.11 mm here (crests 2–5 % above a linear fit)."""
    truth = LiquidTruth(MODEL, SLOSHIER)
    records = _run(LearningLoop(LearnSpec(target="time", eta_max=0.005, trials=5), MODEL), truth)
    assert records[1].measured_peak_m <= 0.00505
    later = records[1:4]
    assert all(r.measured_peak_m <= 0.00525 for r in later)
    final = records[-1]
    assert final.in_band and final.action == "converged" and len(records) <= 4
    assert final.planned_limit_m < 0.005  # tightened below the limit on the fitted model
    assert final.duration_s < shortest_true_duration(truth)


def test_the_slosh_loop_ends_within_the_limit_the_nominal_plan_broke() -> None:
    """At 1.5 s the sloshier flask's 5 mm limit binds (its shortest calm duration is about
    1.47 s). The nominal plan breaks it, and its low cost is no benchmark: the loop goes on past
    a fitted plan that is cheaper than nothing but that, tightens the limit by its miss, and
    stops only when a trial within the limit stops getting cheaper."""
    truth = LiquidTruth(MODEL, SLOSHIER)
    records = _run(LearningLoop(LearnSpec(target="slosh", duration=1.5, trials=5), MODEL), truth)
    assert records[0].measured_peak_m > 0.007
    final = records[-1]
    assert final.action == "converged" and final.measured_peak_m <= 0.005
    assert final.planned_limit_m < 0.005  # tightened by the last fitted plan's miss
    within = [r for r in records if r.measured_peak_m <= 0.005]
    assert len(within) >= 2 and final.measured_cost >= 0.99 * min(
        r.measured_cost for r in within[:-1])


def test_where_the_limit_does_not_bind_the_slosh_loop_cuts_the_residual() -> None:
    truth = LiquidTruth(MODEL, SLOSHIER)
    spec = LearnSpec(target="slosh", duration=1.5, eta_max=0.008, trials=4)
    records = _run(LearningLoop(spec, MODEL), truth)
    assert records[-1].action == "converged"
    assert records[-1].measured_residual_m < 0.9 * records[0].measured_residual_m
    assert records[-1].measured_cost < records[0].measured_cost


def test_on_a_flask_the_model_fits_the_slosh_loop_keeps_its_plan() -> None:
    """The flask is the model itself: the fit finds it, the re-plan is the same motion, and the
    fitted model expects nothing from it; so the plan runs again rather than a fitted one that
    could only add the fit's error, and the loop stops when that repeat is no cheaper."""
    truth = LiquidTruth(MODEL, LiquidTruthConfig(damping_scale=1.0, gain_scale=1.0,
                                                 delay_s=0.0, hardening=0.0,
                                                 crest_asymmetry=0.0))
    records = _run(LearningLoop(LearnSpec(target="slosh", duration=1.5, trials=4), MODEL), truth)
    assert records[0].action.startswith("kept the plan of iteration 1")
    assert [r.action for r in records[1:]] == ["converged"]
    assert records[1].recipe_name == records[0].recipe_name
    assert records[1].measured_cost == pytest.approx(records[0].measured_cost, rel=1e-9)


def test_the_measured_cost_is_not_lowered_by_lost_frames() -> None:
    """J's η part of a constant 2 mm over the window is dt·n·(2/5)²; with every other sample
    lost it is the same, not half."""
    problem = OCPProblem(goal="slosh", distance=0.6, duration=1.5, eta_max=0.005)
    eta = np.full(625, 0.002)
    expected = problem.dt * 625 * (0.002 / 0.005) ** 2
    assert measured_cost(problem, eta) == pytest.approx(expected)
    eta[::2] = np.nan
    assert measured_cost(problem, eta) == pytest.approx(expected)


def test_the_slosh_loop_fits_the_error_and_cuts_the_measured_peak() -> None:
    truth = LiquidTruth(MODEL, SLOSHIER)
    spec = LearnSpec(target="slosh", duration=1.5, trials=4)
    records = _run(LearningLoop(spec, MODEL), truth)
    assert records[0].measured_peak_m > 0.007
    assert min(r.measured_peak_m for r in records[1:]) < 0.75 * records[0].measured_peak_m
    assert all(r.duration_s == pytest.approx(1.5) for r in records)
    assert "fitted model" in records[0].action


@pytest.mark.parametrize("crest", [0.0, 0.1])
def test_the_fit_recovers_a_non_hardening_twins_departures_from_the_model(crest: float) -> None:
    """Without hardening the twin is the scaled model, its η bent by γ·η²/h: the fit finds the
    scalings and the crest term γ/h (and none where the crests are symmetric)."""
    config = LiquidTruthConfig(gain_scale=1.2, frequency_scale=0.95, damping_scale=0.55,
                               delay_s=0.03, hardening=0.0, crest_asymmetry=crest)
    truth = LiquidTruth(MODEL, config)
    loop = LearningLoop(LearnSpec(target="slosh", duration=1.5), MODEL)
    recipe = loop.first_plan()
    padded = np.concatenate([np.asarray(recipe.a), np.zeros(250)])
    fit = identify(MODEL, [FitTrial(padded, truth.simulate(padded, DT))], DT)
    assert fit.model.gain_scale == pytest.approx(1.2, rel=0.01)
    assert fit.model.frequency_scale == pytest.approx(0.95, rel=0.01)
    assert fit.model.damping_scale == pytest.approx(0.55, rel=0.1)
    h = MODEL.tank.fill_height
    assert fit.crest_per_m * h == pytest.approx(crest, abs=0.005)


def test_a_mirrored_trial_keeps_the_crest_up() -> None:
    """The arm shuttles: a mirrored trial moves the other way, and its η, turned into the
    recipe's direction, has its crests where the recipe's troughs are. With the orientation the
    fit finds the crest term from a pair of opposite trials (it cancels without it)."""
    config = SLOSHIER.model_copy(update={"hardening": 0.0})
    truth = LiquidTruth(MODEL, config)
    recipe = LearningLoop(LearnSpec(target="slosh", duration=1.5), MODEL).first_plan()
    padded = np.concatenate([np.asarray(recipe.a), np.zeros(250)])
    ahead = FitTrial(padded, truth.simulate(padded, DT))
    back = FitTrial(padded, -truth.simulate(-padded, DT), orientation=-1.0)
    fit = identify(MODEL, [ahead, back], DT)
    assert fit.crest_per_m * MODEL.tank.fill_height == pytest.approx(0.1, abs=0.005)
    assert fit.model.gain_scale == pytest.approx(1.2, rel=0.01)


@given(limit=st.floats(min_value=1e-4, max_value=0.05),
       crest=st.floats(min_value=-30.0, max_value=30.0))
def test_the_crest_aware_limit_inverts_the_crest_aware_peak(limit: float, crest: float) -> None:
    fit = ErrorModelFit(ScaledMSDModel(tank=EXAMPLE_TANK), crest)
    assert fit.peak_for(limit) == pytest.approx(limit + abs(crest) * limit**2)
    assert fit.limit_for(fit.peak_for(limit)) == pytest.approx(limit, rel=1e-9)


def test_bad_learning_input_is_refused() -> None:
    with pytest.raises(ValidationError, match="duration is required"):
        LearnSpec(target="slosh")
    with pytest.raises(ValidationError, match="trials"):
        LearnSpec(trials=0)
    loop = LearningLoop(LearnSpec(), MODEL)
    with pytest.raises(RuntimeError, match="first_plan"):
        loop.observe(np.zeros(10))
    recipe = loop.first_plan()
    with pytest.raises(ValueError, match="samples"):
        loop.observe(np.zeros(recipe.n_samples))
    with pytest.raises(ValueError, match="no finite sample"):
        loop.observe(np.full(recipe.n_samples + 250, np.nan))


def _within_limits(recipe: Recipe, limits: Limits) -> None:
    """An independent check of every motion limit (not the recipe's own validator)."""
    s, v, a = (np.asarray(x) for x in recipe.arrays)
    slack = 1e-9
    assert np.max(np.abs(a)) <= limits.a_max + slack
    assert np.max(np.abs(np.diff(a))) / limits.dt <= limits.j_max + 1e-6
    assert np.max(np.abs(v)) <= limits.v_max + slack
    assert np.max(np.abs(s)) <= limits.workspace_length + slack
    assert a[0] == a[-1] == 0.0 and v[0] == v[-1] == 0.0


measurements = st.tuples(
    st.floats(min_value=-20.0, max_value=20.0),          # a gain on the model's prediction
    st.floats(min_value=0.0, max_value=0.05),            # noise (m)
    st.floats(min_value=0.0, max_value=0.5),             # fraction of frames lost
    st.integers(min_value=0, max_value=2**31 - 1),       # noise seed
)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(goal=st.sampled_from([("time", "model"), ("time", "limit"), ("slosh", "model")]),
       trials=st.lists(measurements, min_size=1, max_size=2))
def test_the_loop_never_plans_outside_the_limits(goal: tuple[str, str], trials: list) -> None:
    """However large, noisy, inverted or gappy the measured η, every recipe the loop hands out
    keeps every motion limit, with either correction."""
    limits = Limits()
    target, correction = goal
    spec = LearnSpec(target=target, duration=1.5 if target == "slosh" else None, trials=5,
                     correction=correction)
    loop = LearningLoop(spec, MODEL, limits)
    recipe = loop.first_plan()
    _within_limits(recipe, limits)
    for gain, noise, lost, seed in trials:
        rng = np.random.default_rng(seed)
        a = np.concatenate([np.asarray(recipe.a), np.zeros(250)])
        eta = gain * MODEL.simulate(a, DT) + rng.normal(0.0, noise, a.size)
        eta[rng.random(a.size) < lost] = np.nan
        eta[0] = 0.0  # at least one finite sample
        step = loop.observe(eta)
        if step.done:
            break
        recipe = step.next_recipe
        _within_limits(recipe, limits)
