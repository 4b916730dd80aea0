"""Planning on learned models (issue 17), on model files with closed-form networks whose optimal
plans are known (`tests/onnx_models.py`)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from labd.scheduler.placement import Workspace
from plans.models import EXAMPLE_TANK, MSDModel
from plans.models.kernel import Scalings
from plans.models.learned import LearnedModel, ModelCardError
from plans.models.scaled import ScaledMSDModel
from plans.ocp import OCPProblem, plan
from plans.ocp import learned as learned_module
from plans.ocp.feasibility import shortest_reach
from plans.ocp.learned import LearnedJudge, plan_on_learned
from plans.ocp.program import ConvexProgram, ProgramResult
from plans.recipe import Limits, Recipe
from tests.onnx_models import static_tilt_coefficient, write_model

MODEL = MSDModel(tank=EXAMPLE_TANK)
SLOSHIER = (0.95, 1.0, 1.2, 0.0, 1.0)
"""Scalings of the twin that sloshes more than the model: frequency 0.95, gain 1.2."""


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, LearnedModel]:
    folder = tmp_path_factory.mktemp("models")
    files = {
        "constant": write_model(folder / "constant.onnx", "tuning", scalings=SLOSHIER),
        "moving": write_model(folder / "moving.onnx", "tuning",
                              slope=(0.0, 0.0, 1.0, 0.0, 0.0)),
        "tilt": write_model(folder / "tilt.onnx", "blackbox",
                            coefficient=static_tilt_coefficient(MODEL)),
        "residual": write_model(folder / "residual.onnx", "residual",
                                coefficient=0.3 * static_tilt_coefficient(MODEL)),
    }
    return {name: LearnedModel.load(path) for name, path in files.items()}


def test_a_constant_tuning_model_plans_exactly_as_the_scaled_model(
        models: dict[str, LearnedModel]) -> None:
    problem = OCPProblem(goal="time", distance=0.6, eta_max=0.005)
    learned = plan_on_learned(problem, models["constant"])
    scaled = ScaledMSDModel(tank=EXAMPLE_TANK, frequency_scale=0.95, gain_scale=1.2)
    direct = plan(problem.model_copy(update={"model": scaled}))
    assert learned.converged
    assert len(learned.iterations) == 2  # plan on the analytic model, then on the scalings found
    assert learned.recipe.meta["duration_s"] == pytest.approx(direct.meta["duration_s"])
    # The network speaks float32 (0.95 is 0.94999999): the motions agree to that precision.
    np.testing.assert_allclose(learned.recipe.a, direct.a, atol=1e-3)
    # The more sloshing model needs a longer move than the analytic 1.272 s.
    assert learned.recipe.meta["duration_s"] > plan(problem).meta["duration_s"]
    assert learned.peaks_m["constant"] == pytest.approx(0.005, rel=1e-3)
    assert learned.peaks_m["analytic"] < 0.005


def test_fixed_point_iteration_converges_when_the_scalings_depend_on_the_motion(
        models: dict[str, LearnedModel]) -> None:
    problem = OCPProblem(goal="slosh", distance=0.6, duration=1.5, eta_max=0.005)
    model = models["moving"]
    learned = plan_on_learned(problem, model)
    assert learned.converged and len(learned.iterations) >= 3
    changes = [it.detail["scalings_change"] for it in learned.iterations]
    assert changes[-1] <= learned_module.SCALINGS_TOLERANCE < changes[0]
    # At the fixed point the network's scalings for the plan are the ones it was planned with.
    judge = LearnedJudge(problem, model)
    found = model.scalings(judge.padded(np.asarray(learned.recipe.a)))
    assert float(found.gain[0]) == pytest.approx(learned.recipe.meta["model"]["gain_scale"],
                                                 rel=1e-3)


def test_sequential_convex_on_the_static_tilt_finds_the_kinematic_optimum_it_implies(
        models: dict[str, LearnedModel]) -> None:
    """η = −a·L/(2g) with |η| ≤ 5 mm is |a| ≤ 5 mm·2g/L: the time-optimal plan on it is the
    jerk-limited one with that acceleration limit."""
    problem = OCPProblem(goal="time", distance=0.6, eta_max=0.005)
    learned = plan_on_learned(problem, models["tilt"])
    a_max = 0.005 * 2 * MODEL.g / MODEL.tank.length
    kinematic = OCPProblem(goal="time", distance=0.6, eta_max=None, limits=Limits(a_max=a_max))
    expected = shortest_reach(kinematic)[0].n_intervals * problem.dt
    assert learned.recipe.meta["duration_s"] == pytest.approx(expected, abs=problem.dt + 1e-9)
    assert np.max(np.abs(learned.recipe.a)) <= a_max * (1 + 1e-5)
    assert learned.peaks_m["tilt"] <= 0.005 * (1 + 1e-6)
    assert learned.iterations and all(it.learned_peak_m > 0 for it in learned.iterations)


def test_every_kept_step_is_confirmed_by_the_learned_model(
        models: dict[str, LearnedModel]) -> None:
    problem = OCPProblem(goal="slosh", distance=0.6, duration=1.5, eta_max=0.005)
    learned = plan_on_learned(problem, models["residual"], max_iter=4)
    judge = LearnedJudge(problem, models["residual"])
    assert judge.peak(np.asarray(learned.recipe.a)) <= 0.005
    kept = [it.detail["objective"] for it in learned.iterations
            if it.accepted and it.stage == "slosh"]
    assert kept
    assert kept == sorted(kept, reverse=True)  # the learned objective only ever falls
    meta = learned.recipe.meta
    assert meta["learned_model"]["architecture"] == "residual"
    assert set(meta["predicted_peaks_m"]) == {"analytic", "residual"}


@pytest.mark.parametrize("name", ["residual", "tilt"])
def test_a_step_the_solver_leaves_over_a_limit_is_refused_and_the_plan_validates(
        models: dict[str, LearnedModel], name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The SCP programs keep their margin on the limits only to the solver's tolerance, loose on
    their dense rows (the "jerk[346] = 100" refusal). Here every SCP solve comes back with its
    first sample a hair over the jerk limit: each step is refused, and the plan still passes the
    checks `queue.add` makes, its meta included."""
    # A limit the analytic warm start already keeps on both models: the steps are all refused.
    problem = OCPProblem(goal="slosh", distance=0.6, duration=1.5, eta_max=0.01)
    solve = learned_module._solve_or_raise

    def over_the_jerk_limit(program: ConvexProgram, what: str) -> ProgramResult:
        result = solve(program, what)
        x = result.x.copy()
        x[1] = problem.limits.j_max * problem.dt * (1 + 1e-5)  # a_0 = 0, so jerk_1 is a_1/dt
        return replace(result, x=x)

    monkeypatch.setattr(learned_module, "_solve_or_raise", over_the_jerk_limit)
    learned = plan_on_learned(problem, models[name], max_iter=3)
    steps = [it for it in learned.iterations if it.stage in ("min peak", "slosh")]
    assert steps and not any(it.accepted for it in steps)
    assert all(it.detail["objective"] is None for it in steps)  # JSON has no inf
    queued = Recipe.model_validate_json(learned.recipe.to_json(),
                                        context={"limits": problem.limits})
    assert Workspace().misfit(queued) is None
    assert queued.meta["learned_iterations"] == learned.recipe.meta["learned_iterations"]


def test_hybrid_plans_on_a_learned_model_keep_the_shaper(
        models: dict[str, LearnedModel]) -> None:
    problem = OCPProblem(goal="slosh", distance=0.6, duration=1.8, eta_max=0.005, hybrid="zv")
    learned = plan_on_learned(problem, models["constant"])
    assert learned.converged
    assert "shaper" in learned.recipe.meta
    assert learned.peaks_m["constant"] <= 0.005 + 1e-9


def test_a_model_for_another_tank_is_refused(tmp_path: Path) -> None:
    other = MSDModel(tank=EXAMPLE_TANK.model_copy(update={"length": 0.08}))
    path = write_model(tmp_path / "other.onnx", "tuning", model=other)
    with pytest.raises(ModelCardError, match="tank"):
        plan_on_learned(OCPProblem(goal="time"), LearnedModel.load(path))


@pytest.mark.parametrize("name", ["residual", "moving"])
def test_the_chain_rule_jacobian_matches_plain_differences(models: dict[str, LearnedModel],
                                                          name: str) -> None:
    problem = OCPProblem(goal="slosh", distance=0.1, duration=0.4, eta_max=None, settle=0.2)
    judge = LearnedJudge(problem, models[name], record_s=0.8)
    acc = np.asarray(plan(problem).a)
    eta, jacobian = judge.linearise(acc)
    np.testing.assert_allclose(eta, judge.eta(acc), atol=1e-9)
    step = 0.03
    for j in (10, 50, 90):
        nudged = acc.copy()
        nudged[j] += step
        column = (judge.eta(nudged) - judge.eta(acc)) / step
        # Both are forward differences of a model non-linear in a: they agree to O(step).
        np.testing.assert_allclose(jacobian[:, j], column, atol=1e-3 * np.max(np.abs(column)))


def test_labd_plan_optimal_on_a_learned_model(tmp_path: Path, capsys) -> None:
    from labd.cli import main
    from plans.recipe import Recipe

    tuning = write_model(tmp_path / "tuned.onnx", "tuning", scalings=SLOSHIER)
    tilt = write_model(tmp_path / "tilt.onnx", "blackbox",
                       coefficient=static_tilt_coefficient(MODEL))
    out = tmp_path / "learned.json"
    assert main(["plan", "optimal", "--goal", "time", "--model", str(tuning),
                 "--compare", str(tilt), "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "planned on tuned (tuning)" in printed and "converged" in printed
    for name in ("analytic", "tuned", "tilt"):
        assert f"predicted peak |η| by {name}" in printed
    recipe = Recipe.load(out)
    assert recipe.meta["learned_model"]["name"] == "tuned"
    assert recipe.meta["predicted_peaks_m"]["tuned"] <= 0.005 + 1e-9


def test_compare_without_a_model_is_refused(tmp_path: Path) -> None:
    from labd.cli import main

    assert main(["plan", "optimal", "--goal", "time", "--compare",
                 str(tmp_path / "x.onnx")]) != 0


def test_the_fixed_point_is_reached_through_the_float32_jitter_of_a_trained_network(
        models: dict[str, LearnedModel], monkeypatch: pytest.MonkeyPatch) -> None:
    """A trained network's scalings move by a few 1e-4 between iterates that agree (float32, a
    duration flipping on the grid): that is converged, and the plan is the scaled model's."""
    model = models["constant"]
    exact = model.scalings
    calls = iter(range(100))

    def jittering(acc: np.ndarray) -> Scalings | None:
        found = exact(acc)
        return found._replace(gain=found.gain * (1 + 4e-4 * (-1) ** next(calls)))

    monkeypatch.setattr(model, "scalings", jittering)
    problem = OCPProblem(goal="time", distance=0.6, eta_max=0.005)
    learned = plan_on_learned(problem, model)
    assert learned.converged and len(learned.iterations) <= 3
    direct = plan(problem.model_copy(update={"model": ScaledMSDModel(
        tank=EXAMPLE_TANK, frequency_scale=0.95, gain_scale=1.2)}))
    assert learned.recipe.meta["duration_s"] == pytest.approx(direct.meta["duration_s"],
                                                              abs=2 * problem.dt)
