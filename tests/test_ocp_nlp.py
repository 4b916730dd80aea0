"""Shooting solvers (CasADi + IPOPT), mixing, the hybrid with ZV, and the seed baseline."""

from __future__ import annotations

import numpy as np
import pytest

from plans.ocp import Goal, InfeasibleError, OCPProblem, SolverError, plan
from plans.ocp.baseline import seed_baseline
from plans.ocp.dynamics import ShootingDynamics, msd_readouts, msd_rhs
from plans.ocp.feasibility import min_peak, prediction_for
from plans.ocp.fixed_time import solve_slosh
from plans.ocp.hybrid import first_mode_zv
from plans.ocp.mixing import resonant_pass
from plans.ocp.result import mixing_rate, slosh_cost
from plans.ocp.shooting import MultipleShooting, slosh_objective, solve_slosh_shooting
from plans.ocp.time_optimal import shortest_intervals
from tests.test_ocp import assert_satisfies_everything

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def slosh_problem() -> OCPProblem:
    return OCPProblem(goal="slosh", duration=1.3)


@pytest.fixture(scope="module")
def qp_optimum(slosh_problem: OCPProblem) -> tuple[np.ndarray, float]:
    acc, report = solve_slosh(slosh_problem, slosh_problem.n_intervals)
    return acc, report.objective


def cycloid(problem: OCPProblem) -> np.ndarray:
    t = np.arange(problem.n_intervals + 1) * problem.dt
    assert problem.duration is not None
    return 2 * np.pi * problem.distance / problem.duration**2 * np.sin(
        2 * np.pi * t / problem.duration)


def test_exact_shooting_dynamics_match_the_model(slosh_problem: OCPProblem) -> None:
    prediction = prediction_for(slosh_problem)
    acc = cycloid(slosh_problem)
    states = ShootingDynamics.exact_msd(prediction).rollout(acc)
    eta = states @ prediction.eta_row * prediction.eta_ref
    np.testing.assert_allclose(eta, slosh_problem.model.simulate(acc, slosh_problem.dt),
                               atol=1e-15)


def test_multiple_shooting_from_a_cold_start_reaches_the_qp_optimum(slosh_problem, qp_optimum):
    acc, report = solve_slosh_shooting(
        slosh_problem, ShootingDynamics.exact_msd(prediction_for(slosh_problem)),
        cycloid(slosh_problem))
    assert report.status == "Solve_Succeeded"
    assert slosh_cost(slosh_problem, acc) == pytest.approx(qp_optimum[1], rel=1e-6)


def test_an_ode_model_integrated_by_rk4_plans_the_same_motion(slosh_problem, qp_optimum):
    prediction = prediction_for(slosh_problem)
    ode = ShootingDynamics.from_ode(msd_rhs(slosh_problem.model, prediction.eta_ref),
                                    *msd_readouts(prediction), prediction.n_state,
                                    slosh_problem.dt)
    rk4_states = ode.rollout(qp_optimum[0])
    exact_states = prediction.predict(qp_optimum[0])
    assert np.max(np.abs(rk4_states - exact_states)) < 1e-5  # RK4 at ω·dt ≤ 0.24
    acc, report = solve_slosh_shooting(slosh_problem, ode)  # warm start: the convex QP
    assert report.objective == pytest.approx(qp_optimum[1], rel=1e-5)
    np.testing.assert_allclose(acc, qp_optimum[0], atol=5e-3)


def test_mixing_is_feasible_and_shakes_far_more_than_slosh_minimisation() -> None:
    problem = OCPProblem(goal="mixing", duration=1.5)
    recipe = plan(problem)
    assert_satisfies_everything(problem, recipe)
    rate = recipe.meta["objective"]
    assert rate == pytest.approx(mixing_rate(problem, np.asarray(recipe.arrays[2])), rel=1e-9)
    warm, _ = resonant_pass(problem)
    assert rate >= mixing_rate(problem, warm) > 0
    calm, _ = solve_slosh(problem.model_copy(update={"goal": Goal.SLOSH}),
                          problem.n_intervals)
    assert rate > 10 * mixing_rate(problem, calm)
    # The liquid is driven to the bound: the peak sits at eta_max.
    assert recipe.meta["predicted_eta_peak"] == pytest.approx(problem.eta_max, rel=1e-3)


def inner_motion(shaped_acc: np.ndarray, problem: OCPProblem) -> np.ndarray:
    """Undo the ZV shaper: a_inner[k] = (a[k] − Σ_{i>0} A_i a_inner[k − n_i]) / A_0."""
    offsets, amplitudes = first_mode_zv(problem).on_grid(problem.dt)
    inner = np.zeros_like(shaped_acc)
    for k in range(shaped_acc.size):
        later = sum(amp * inner[k - n] for n, amp in zip(offsets[1:], amplitudes[1:],
                                                         strict=True) if k >= n)
        inner[k] = (shaped_acc[k] - later) / amplitudes[0]
    return inner


def test_hybrid_meets_the_target_and_is_a_shorter_motion_shaped_by_zv() -> None:
    problem = OCPProblem(goal="slosh", duration=1.5, hybrid="zv")
    recipe = plan(problem)
    assert recipe.duration == pytest.approx(1.5, abs=1e-12)
    assert_satisfies_everything(problem, recipe)
    n_delay = first_mode_zv(problem).on_grid(problem.dt)[0][-1]
    assert recipe.meta["base_duration"] == pytest.approx(1.5 - n_delay * problem.dt)
    inner = inner_motion(np.asarray(recipe.arrays[2]), problem)
    n_inner = problem.n_intervals - n_delay
    assert np.max(np.abs(inner[n_inner + 1:])) < 1e-7  # the inner motion ended T − delay in
    assert np.max(np.abs(inner)) > 1.0
    # Shaped motions are a subset of all motions: the hybrid cannot cost less than the QP.
    plain = plan(problem.model_copy(update={"hybrid": None}))
    assert recipe.meta["slosh_cost"] >= plain.meta["slosh_cost"]
    assert recipe.meta["predicted_eta_residual"] < plain.meta["predicted_eta_residual"]


def test_hybrid_time_optimal_lies_between_the_plain_optimum_and_plus_the_delay() -> None:
    problem = OCPProblem(goal="time", hybrid="zv")
    recipe = plan(problem)
    assert_satisfies_everything(problem, recipe)
    n_hybrid = recipe.n_samples - 1
    n_plain = shortest_intervals(problem.model_copy(update={"hybrid": None})).n_intervals
    n_delay = first_mode_zv(problem).on_grid(problem.dt)[0][-1]
    # Shaping the plain optimum (with a settle window longer by the delay) is a feasible hybrid.
    assert n_plain <= n_hybrid <= n_plain + n_delay
    assert min_peak(problem, n_hybrid - 1).value > problem.eta_max


def test_hybrid_too_short_for_the_delay_is_rejected() -> None:
    with pytest.raises(InfeasibleError, match="shorter than the ZV delay") as info:
        plan(OCPProblem(goal="slosh", duration=0.16, hybrid="zv"))
    assert info.value.constraint == "duration"


def test_seed_baseline_never_beats_the_global_optimum() -> None:
    problem = OCPProblem(goal="slosh", distance=0.05, duration=0.5, settle=0.2)
    _, report = solve_slosh(problem, problem.n_intervals)
    result = seed_baseline(problem, max_iter=25)
    assert result.acc.shape == (problem.n_intervals + 1,)
    assert result.acc[0] == result.acc[-1] == 0.0
    # The baseline's own (RK4) objective is its J up to integration error, and no motion on
    # the grid costs less than the QP's global optimum.
    assert result.objective == pytest.approx(slosh_cost(problem, result.acc), rel=1e-4)
    assert slosh_cost(problem, result.acc) >= report.objective * (1 - 1e-6)


def test_seed_baseline_time_goal_keeps_t_as_a_variable() -> None:
    problem = OCPProblem(goal="time", distance=0.05, settle=0.2)
    result = seed_baseline(problem, max_iter=8, initial_duration=0.6)
    assert result.h == pytest.approx(result.duration / 150)
    assert result.duration > 0 and result.iterations <= 8


def test_ipopt_that_stops_early_is_an_error(slosh_problem: OCPProblem) -> None:
    nlp = MultipleShooting(slosh_problem, slosh_problem.n_intervals,
                           ShootingDynamics.exact_msd(prediction_for(slosh_problem)))
    with pytest.raises(SolverError, match="Maximum_Iterations_Exceeded"):
        nlp.solve(slosh_objective(nlp), cycloid(slosh_problem), solver_name="test", max_iter=2)
