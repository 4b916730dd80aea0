"""Convex optimal control of sloshing: exactness, global optimality on the grid, feasibility."""

from __future__ import annotations

import numpy as np
import pytest
import ruckig
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from plans.ocp import Goal, InfeasibleError, OCPProblem, SolverError, plan
from plans.ocp.feasibility import jerk_limited_time, min_peak, reach, shortest_reach
from plans.ocp.fixed_time import solve_slosh
from plans.ocp.prediction import ModalPrediction, hit_endpoints, terminal_map
from plans.ocp.program import ConvexProgram, Outcome, ProgramResult
from plans.ocp.result import SolveReport, predict_eta, slosh_cost, to_recipe
from plans.ocp.time_optimal import shortest_intervals
from plans.recipe import Recipe, integrate

D, ETA = 0.6, 0.005


@pytest.fixture(scope="module")
def time_optimal() -> tuple[OCPProblem, Recipe]:
    problem = OCPProblem(goal="time", distance=D, eta_max=ETA)
    return problem, plan(problem)


def assert_satisfies_everything(problem: OCPProblem, recipe: Recipe) -> None:
    """Re-simulate with the model and check every constraint of the problem on the recipe."""
    s, v, a = recipe.arrays
    lim = problem.limits
    assert s[-1] == pytest.approx(problem.distance, abs=1e-12)
    assert v[-1] == a[-1] == a[0] == 0.0
    assert np.max(np.abs(a)) <= lim.a_max
    assert np.max(np.abs(np.diff(a))) / recipe.dt <= lim.j_max * (1 + 1e-12)
    assert np.max(np.abs(v)) <= lim.v_max
    eta = problem.model.simulate(np.concatenate([a, np.zeros(problem.settle_samples)]),
                                 recipe.dt)
    if problem.eta_max is not None:
        assert np.max(np.abs(eta)) <= problem.eta_max
    assert recipe.meta["predicted_eta_peak"] == pytest.approx(np.max(np.abs(eta)), rel=1e-9)
    # The energy bound after the settle window holds on a much longer window at rest.
    longer = problem.model.simulate(np.concatenate([a, np.zeros(8 * problem.settle_samples)]),
                                    recipe.dt)
    after = np.abs(longer[recipe.n_samples + problem.settle_samples - 1:])
    assert np.max(after) <= recipe.meta["predicted_eta_bound_after_settle"] * (1 + 1e-9)
    Recipe.model_validate_json(recipe.to_json())  # the JSON round trip passes validation too


def test_scaled_prediction_is_the_models_exact_simulation() -> None:
    problem = OCPProblem(goal="time")
    prediction = ModalPrediction.from_model(problem.model, problem.dt, problem.eta_reference)
    rng = np.random.default_rng(4)
    acc = np.concatenate([[0.0], rng.normal(size=499)])
    _, z_end = problem.model.simulate(acc, problem.dt, return_state=True)
    states = prediction.predict(acc)
    eta = states @ prediction.eta_row * prediction.eta_ref
    np.testing.assert_allclose(eta, problem.model.simulate(acc, problem.dt), atol=1e-15)
    np.testing.assert_allclose(states[-1] / prediction.scale, z_end.ravel(), rtol=1e-9,
                               atol=1e-15)


def test_free_response_rows_continue_the_simulation_at_rest() -> None:
    problem = OCPProblem(goal="time")
    prediction = ModalPrediction.from_model(problem.model, problem.dt, problem.eta_reference)
    acc = np.concatenate([np.sin(np.linspace(0, 9, 200)), np.zeros(120)])
    states = prediction.predict(acc)
    rows = prediction.free_response(prediction.eta_row, 119)
    np.testing.assert_allclose(rows @ states[200], states[201:] @ prediction.eta_row,
                               atol=1e-13)


def test_terminal_map_is_the_exact_integral_of_piecewise_linear_acceleration() -> None:
    rng = np.random.default_rng(2)
    acc = rng.normal(size=257)
    s, v = integrate(acc, 0.004)
    np.testing.assert_allclose(terminal_map(257, 0.004) @ acc, [v[-1], s[-1]], rtol=1e-12,
                               atol=1e-15)
    # Constant jerk j from rest: v(T) = j T²/2 and s(T) = j T³/6.
    t = np.arange(101) * 0.004
    np.testing.assert_allclose(terminal_map(101, 0.004) @ (7.0 * t),
                               [7.0 * t[-1] ** 2 / 2, 7.0 * t[-1] ** 3 / 6], rtol=1e-12)


def test_hit_endpoints_lands_exactly_at_rest_at_the_distance() -> None:
    rng = np.random.default_rng(1)
    a = hit_endpoints(rng.normal(size=301), 0.004, 0.6)
    s, v = integrate(a, 0.004)
    assert a[0] == a[-1] == 0.0
    assert abs(v[-1]) < 1e-13 and s[-1] == pytest.approx(0.6, abs=1e-13)


@settings(max_examples=60, deadline=None)
@given(miss_s=st.floats(-1e-6, 1e-6), miss_v=st.floats(-1e-6, 1e-6))
def test_landing_a_time_optimal_motion_that_missed_keeps_it_within_the_limits(
        time_optimal, miss_s: float, miss_v: float) -> None:
    """A solver that meets the end conditions only to 1e-6 m and 1e-6 m/s (the learned model's
    dense programs reach about 1e-7) leaves a time-optimal motion, which leaves and reaches rest
    at the jerk limit, within every limit once landed: the correction costs the ends nothing."""
    problem, recipe = time_optimal
    a = np.asarray(recipe.a)
    n = len(a)
    # A velocity miss as a solver leaves it, spread smoothly over the motion.
    bump = np.sin(np.pi * np.arange(n) / (n - 1)) ** 2
    missed = a + miss_v * bump / (bump.sum() * problem.dt)
    landed = hit_endpoints(missed, problem.dt, problem.distance + miss_s)
    Recipe.from_acceleration("landed", landed, limits=problem.limits)  # raises if any breaks
    jerk = np.abs(np.diff(landed)) / problem.dt
    assert jerk[[0, -1]].max() <= problem.limits.j_max * (1 - 1e-7)


def test_time_optimal_is_feasible_and_one_sample_shorter_is_not(time_optimal) -> None:
    problem, recipe = time_optimal
    assert_satisfies_everything(problem, recipe)
    n_star = recipe.n_samples - 1
    shorter = min_peak(problem, n_star - 1)
    assert shorter.value > ETA  # no motion one sample shorter keeps |η| ≤ η_lim
    assert reach(problem, n_star - 1).value >= D  # ... although the limits alone could
    with pytest.raises(InfeasibleError) as info:
        solve_slosh(problem.model_copy(update={"goal": Goal.SLOSH}), n_star - 1)
    assert info.value.constraint == "eta_max"
    assert recipe.meta["min_peak_one_sample_shorter_m"] == pytest.approx(shorter.value)


def test_time_optimal_beats_the_seed_and_respects_the_kinematic_bound(time_optimal) -> None:
    _, recipe = time_optimal
    assert recipe.meta["kinematic_bound_s"] <= recipe.duration < 1.33
    assert recipe.meta["objective"] == pytest.approx(recipe.duration)


def ruckig_duration(problem: OCPProblem) -> float:
    lim = problem.limits
    request = ruckig.InputParameter(1)
    request.current_position, request.target_position = [0.0], [problem.distance]
    request.max_velocity, request.max_acceleration = [lim.v_max], [lim.a_max]
    request.max_jerk = [lim.j_max]
    trajectory = ruckig.Trajectory(1)
    assert ruckig.Ruckig(1).calculate(request, trajectory) == ruckig.Result.Working
    return trajectory.duration


@pytest.mark.parametrize(("distance", "v_max"), [(0.6, 2.0), (0.6, 0.5), (0.05, 2.0),
                                                 (-0.3, 2.0)])
def test_without_eta_the_time_optimum_is_the_jerk_limited_s_curve(distance: float,
                                                                   v_max: float) -> None:
    problem = OCPProblem(goal="time", distance=distance, eta_max=None,
                         limits={"v_max": v_max})
    best = shortest_intervals(problem)
    exact = ruckig_duration(problem)
    assert jerk_limited_time(problem) == pytest.approx(exact, rel=1e-9)
    # The grid optimum can only be slower than the continuous one, and by less than a sample.
    assert exact <= best.n_intervals * problem.dt < exact + problem.dt
    assert reach(problem, best.n_intervals - 1).value < abs(distance)
    recipe = plan(problem)
    assert_satisfies_everything(problem, recipe)
    assert recipe.n_samples - 1 == best.n_intervals


def test_fixed_time_slosh_is_feasible_and_no_worse_than_another_feasible_motion() -> None:
    problem = OCPProblem(goal="slosh", duration=1.4)
    recipe = plan(problem)
    assert_satisfies_everything(problem, recipe)
    _, _, a = recipe.arrays
    assert recipe.meta["objective"] == pytest.approx(slosh_cost(problem, a), rel=1e-6)
    # The min-peak LP's motion is feasible for the same problem, so it cannot cost less.
    other = min_peak(problem, problem.n_intervals)
    other_a = hit_endpoints(other.acc, problem.dt, D)
    assert predict_eta(problem, other_a).peak <= ETA * (1 + 1e-6)
    assert slosh_cost(problem, a) < slosh_cost(problem, other_a)


def test_a_longer_duration_never_costs_more_slosh() -> None:
    costs = [plan(OCPProblem(goal="slosh", duration=t)).meta["objective"] for t in (1.4, 2.0)]
    assert costs[1] < costs[0]


def test_negative_distance_gives_the_mirrored_motion() -> None:
    forward = plan(OCPProblem(goal="slosh", duration=1.4, distance=0.4))
    backward = plan(OCPProblem(goal="slosh", duration=1.4, distance=-0.4))
    np.testing.assert_allclose(backward.arrays[2], -forward.arrays[2], atol=1e-7)


def test_eta_too_small_names_eta_max() -> None:
    with pytest.raises(InfeasibleError, match=r"eta_max = 5 mm is too small") as info:
        plan(OCPProblem(goal="slosh", duration=1.0))
    assert info.value.constraint == "eta_max"


def test_unreachable_distance_names_the_limits() -> None:
    with pytest.raises(InfeasibleError, match=r"limits: in duration = 0.8 s") as info:
        plan(OCPProblem(goal="slosh", duration=0.8))
    assert info.value.constraint == "limits"
    assert "shortest feasible duration is 0.928 s" in str(info.value)


def test_limits_that_can_never_reach_are_reported() -> None:
    tight = {"v_max": 0.01, "max_duration": 5.0}
    with pytest.raises(InfeasibleError, match="cannot cover distance") as info:
        shortest_reach(OCPProblem(goal="time", eta_max=None, limits=tight))
    assert info.value.constraint == "limits"


def test_meta_records_the_solve(time_optimal) -> None:
    _, recipe = time_optimal
    for key in ("problem", "solver", "status", "iterations", "solve_time_s", "objective",
                "predicted_eta_peak", "predicted_eta_residual"):
        assert key in recipe.meta
    assert recipe.meta["problem"]["goal"] == "time"
    assert 0 < recipe.meta["predicted_eta_residual"] <= recipe.meta["predicted_eta_peak"] <= ETA


@pytest.mark.parametrize(("fields", "message"), [
    ({"goal": "slosh"}, "duration is required"),
    ({"goal": "time", "duration": 1.0}, "must not be given"),
    ({"goal": "slosh", "duration": 1.001}, "multiple of dt"),
    ({"goal": "slosh", "duration": 1.0, "distance": 0.9}, "workspace_length"),
    ({"goal": "slosh", "duration": 1.0, "distance": 0.0}, "non-zero"),
    ({"goal": "mixing", "duration": 1.0, "eta_max": None}, "eta_max is required"),
    ({"goal": "mixing", "duration": 1.0, "hybrid": "zv"}, "not offered"),
    ({"goal": "slosh", "duration": 1.0, "weights": {"eta": 0, "eta_rate": 0, "jerk": 0}},
     "at least one"),
    ({"goal": "slosh", "duration": 1.0, "eta_max": -1e-3}, "eta_max"),
    ({"goal": "slosh", "duration": 1.0, "settle": float("nan")}, "settle"),
])
def test_bad_requests_are_rejected_naming_the_field(fields: dict, message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        OCPProblem(**fields)


@settings(max_examples=60, deadline=None)
@given(st.integers(min_value=2, max_value=10_000), st.floats(min_value=0.05, max_value=0.95))
def test_duration_is_accepted_exactly_on_the_grid(samples: int, fraction: float) -> None:
    on_grid = OCPProblem(goal="slosh", duration=samples * 0.004)
    assert on_grid.n_intervals == samples
    with pytest.raises(ValidationError, match="multiple of dt"):
        OCPProblem(goal="slosh", duration=(samples + fraction) * 0.004)


def failing_quadratic_solves(monkeypatch: pytest.MonkeyPatch, *, also_linear: bool) -> None:
    """Make Clarabel 'stall' on QPs (and, optionally, on LPs too)."""
    real_solve = ConvexProgram.solve

    def solve(self: ConvexProgram, **kwargs) -> ProgramResult:
        if self.quadratic or also_linear:
            return ProgramResult(Outcome.FAILED, "InsufficientProgress", np.zeros(self.n),
                                 float("nan"), 200, 0.0)
        return real_solve(self, **kwargs)

    monkeypatch.setattr(ConvexProgram, "solve", solve)


def test_a_stalled_qp_falls_back_to_the_feasible_min_peak_motion(monkeypatch) -> None:
    failing_quadratic_solves(monkeypatch, also_linear=False)
    problem = OCPProblem(goal="slosh", duration=1.4)
    recipe = plan(problem)
    assert_satisfies_everything(problem, recipe)
    assert "min-peak LP" in recipe.meta["fallback"]
    assert recipe.meta["objective"] == pytest.approx(recipe.meta["slosh_cost"])


def test_solver_failure_is_an_error_not_a_recipe(monkeypatch) -> None:
    failing_quadratic_solves(monkeypatch, also_linear=True)
    with pytest.raises(SolverError, match="InsufficientProgress"):
        plan(OCPProblem(goal="slosh", duration=1.4))


def test_a_motion_that_breaks_eta_max_is_never_emitted() -> None:
    problem = OCPProblem(goal="slosh", duration=1.0)
    t = np.arange(251) * problem.dt
    cycloid = 2 * np.pi * D / 1.0**2 * np.sin(2 * np.pi * t / 1.0)
    report = SolveReport("test", "Solved", 0, 0.0, 0.0)
    with pytest.raises(SolverError, match=r"exceeds eta_max = 0.005 m; no recipe emitted"):
        to_recipe(problem, cycloid, report)
    unlimited = OCPProblem(goal="slosh", duration=1.0, eta_max=None)
    with pytest.raises(SolverError, match="fails the recipe check"):
        to_recipe(unlimited, 2 * cycloid, report)  # 7.5 m/s² > a_max
