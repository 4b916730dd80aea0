"""`labd plan …` as a user runs it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from labd.cli import main
from labd.cli.plan import summarize
from plans.models import EXAMPLE_TANK, MSDModel
from plans.recipe import DEFAULT_LIMITS, Limits, Recipe, json_schema

MODEL = MSDModel(tank=EXAMPLE_TANK)


@pytest.fixture(autouse=True)
def _built_in_config(monkeypatch):
    monkeypatch.delenv("LABD_CONFIG", raising=False)


def plan(tmp_path: Path, *args: str, limits: Limits = DEFAULT_LIMITS) -> tuple[int, Recipe | None]:
    out = tmp_path / "recipe.json"
    out.unlink(missing_ok=True)
    code = main(["plan", "profile", *args, "-o", str(out)])
    return code, Recipe.load(out, limits) if out.exists() else None


def residual(recipe: Recipe) -> float:
    a = np.concatenate([recipe.arrays[2], np.zeros(250)])
    return float(np.abs(MODEL.simulate(a, recipe.dt)[recipe.n_samples:]).max())


def test_profile_writes_a_valid_recipe_and_prints_its_summary(tmp_path, capsys):
    code, recipe = plan(tmp_path, "trapezoid", "--distance", "0.6", "--duration", "1.2",
                        "--accel-fraction", "0.3")
    assert code == 0 and recipe is not None
    out = capsys.readouterr().out
    assert "600.0 mm in 1.200 s" in out and "|a| 2.108 m/s²" in out and "predicted η" in out
    assert recipe.meta["generator"] == "trapezoid"
    assert recipe.meta["params"]["accel_fraction"] == pytest.approx(0.3)
    eta = MODEL.simulate(np.concatenate([recipe.arrays[2], np.zeros(250)]), recipe.dt)
    assert recipe.meta["predicted_eta_peak"] == pytest.approx(np.abs(eta).max(), rel=1e-12)
    assert recipe.meta["predicted_eta_residual"] == pytest.approx(residual(recipe), rel=1e-12)
    assert recipe.meta["model"]["n_modes"] == 4


def test_zv_shaping_delays_by_the_rounded_half_period_and_cuts_the_residual(tmp_path):
    _, base = plan(tmp_path, "trapezoid", "--distance", "0.6", "--duration", "1.2",
                   "--accel-fraction", "0.3")
    code, shaped = plan(tmp_path, "trapezoid", "--distance", "0.6", "--duration", "1.2",
                        "--accel-fraction", "0.3", "--shaper", "zv")
    assert code == 0
    half_period = np.pi / (MODEL.omega[0] * np.sqrt(1 - MODEL.zeta[0] ** 2))
    assert shaped.n_samples - base.n_samples == round(half_period / 0.004) == 41
    assert residual(shaped) < 0.1 * residual(base)
    assert shaped.meta["shaper"]["kind"] == "zv"


def test_time_scaled_keeps_the_duration(tmp_path):
    code, recipe = plan(tmp_path, "trapezoid", "--distance", "0.6", "--duration", "1.2",
                        "--accel-fraction", "0.3", "--shaper", "zv", "--modes", "2",
                        "--time-scaled", "--json")
    assert code == 0
    assert recipe.duration == pytest.approx(1.2)
    assert recipe.meta["time_scaled"] is True
    assert recipe.meta["shaper"]["kind"] == "zv*2"


def test_time_scaling_that_cannot_build_the_base_says_so(tmp_path, capsys):
    code, _ = plan(tmp_path, "trapezoid", "--distance", "0.6", "--duration", "1.2",
                   "--accel-fraction", "0.3", "--shaper", "zvd", "--modes", "2", "--time-scaled")
    assert code == 2
    err = capsys.readouterr().err
    assert "the base compressed to 0.708 s cannot be built" in err and "jerk 100" in err


def test_time_scaling_that_breaks_a_limit_is_reported_and_writes_nothing(tmp_path, capsys):
    code, recipe = plan(tmp_path, "trapezoid", "--distance", "0.6", "--duration", "1.2",
                        "--accel-fraction", "0.25", "--shaper", "zv", "--time-scaled")
    assert code == 2 and recipe is None
    err = capsys.readouterr().err
    assert "a_max needs 3.439" in err and "14.6 % over the limit 3" in err


def test_a_profile_over_a_limit_names_sample_and_limit(tmp_path, capsys):
    code, recipe = plan(tmp_path, "poly4567", "--distance", "0.6", "--duration", "1.2")
    assert code == 2 and recipe is None
    err = capsys.readouterr().err
    assert "a[71] = 3.00799 exceeds the limit (a_max = 3 m/s²)" in err
    assert "input_value" not in err  # one line per problem, not the whole recipe


def test_steps_need_a_raised_jerk_limit(tmp_path, capsys):
    args = ("trapezoid", "--distance", "0.6", "--duration", "1.2", "--accel-fraction", "0.3",
            "--step")
    assert plan(tmp_path, *args)[0] == 2
    assert "j_max = 100 m/s³" in capsys.readouterr().err
    code, recipe = plan(tmp_path, *args, "--j-max", "1000", limits=Limits(j_max=1000))
    assert code == 0
    assert np.abs(np.diff(recipe.arrays[2])).max() / 0.004 > 500


def test_scurve_defaults_to_time_optimal_and_other_kinds_work(tmp_path):
    code, recipe = plan(tmp_path, "scurve", "--distance", "0.6")
    assert code == 0 and recipe.duration == pytest.approx(0.928)
    assert plan(tmp_path, "spline", "--distance", "0.3", "--duration", "1.2",
                "--waypoint", "0.5,0.4")[0] == 0
    assert plan(tmp_path, "impulsive", "--distance", "0.3", "--duration", "1.6",
                "--levels", "1,-0.5,0.8,-1")[0] == 0
    assert plan(tmp_path, "harmonic", "--distance", "-0.3", "--duration", "1.0")[1].distance \
        == -0.3


@pytest.mark.parametrize(("args", "message"), [
    (["trapezoid", "--distance", "0.6"], "--duration is required"),
    (["trapezoid", "--distance", "0.6", "--duration", "1.2", "--shaper", "zv", "--modes", "9"],
     "--modes must be between 1 and the model's 4 modes"),
    (["cycloidal", "--distance", "0.6", "--duration", "1.2", "--time-scaled"],
     "--time-scaled needs a --shaper"),
    (["cycloidal", "--distance", "0.6", "--duration", "1.2", "--accel-fraction", "0.2"],
     "trapezoid only"),
    (["spline", "--distance", "0.3", "--duration", "1.2", "--waypoint", "0.5"], "TAU,SIGMA"),
    (["impulsive", "--distance", "0.3", "--duration", "1.2"], "needs --levels"),
    (["cycloidal", "--distance", "0.3", "--duration", "1.2", "--settle", "-1"], "--settle"),
    (["cycloidal", "--distance", "0.3", "--duration", "1.2", "--a-max", "-1"], "a_max"),
])
def test_bad_requests_fail_by_name(tmp_path, capsys, args, message):
    code, recipe = plan(tmp_path, *args)
    assert code == 2 and recipe is None
    assert message in capsys.readouterr().err


def test_schema_is_the_recipe_json_schema(tmp_path, capsys):
    assert main(["plan", "schema"]) == 0
    assert json.loads(capsys.readouterr().out) == json_schema()
    out = tmp_path / "schema.json"
    assert main(["plan", "schema", "-o", str(out)]) == 0
    assert json.loads(out.read_text()) == json_schema()


EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "recipes" / "examples").glob("*.json"))


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_recipes_are_valid_and_their_predictions_are_true(path):
    recipe = Recipe.load(path)
    assert recipe.meta["generator"] in ("trapezoid", "scurve", "cycloidal", "ocp")
    summary = summarize(recipe, MODEL)
    assert recipe.meta["predicted_eta_peak"] == pytest.approx(summary["predicted_eta_peak_m"])
    assert recipe.meta["predicted_eta_residual"] == pytest.approx(
        summary["predicted_eta_residual_m"])


def test_the_examples_include_the_seed_experiment():
    names = {p.stem for p in EXAMPLES}
    assert {"cycloidal-1200ms", "trapezoid-1200ms", "trapezoid-1200ms-zv",
            "trapezoid-1200ms-zv-ts", "scurve-928ms"} <= names
