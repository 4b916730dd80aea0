"""`labd plan optimal`: recipes on disk that load and validate, and clear refusals."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from labd.cli import main
from plans.recipe import Recipe


def test_time_optimal_recipe_is_written_and_loads(tmp_path: Path, capsys) -> None:
    out = tmp_path / "fast.json"
    assert main(["plan", "optimal", "--goal", "time", "--distance", "0.6", "--eta-max", "0.005",
                 "-o", str(out)]) == 0
    recipe = Recipe.load(out)
    assert recipe.duration == pytest.approx(1.272)
    assert recipe.meta["problem"]["goal"] == "time"
    printed = capsys.readouterr().out
    assert "1.272 s" in printed and "clarabel" in printed


def test_hybrid_slosh_summary_as_json(tmp_path: Path, capsys) -> None:
    out = tmp_path / "hybrid.json"
    assert main(["plan", "optimal", "--goal", "slosh", "--duration", "1.5", "--hybrid", "zv",
                 "--weights", "1,0.1,0.001", "--json", "-o", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out.split("\nwrote")[0])
    assert summary["duration_s"] == pytest.approx(1.5)
    assert summary["predicted_eta_peak_m"] <= 0.005
    assert Recipe.load(out).meta["shaper"]["kind"] == "zv"


@pytest.mark.parametrize(("argv", "message"), [
    (["--goal", "slosh", "--duration", "1.0"], "eta_max = 5 mm is too small"),
    (["--goal", "slosh", "--duration", "0.8"], "limits: in duration = 0.8 s"),
    (["--goal", "mixing"], "duration is required"),
    (["--goal", "slosh", "--duration", "1.5", "--weights", "1,2"], "--weights must be three"),
    (["--goal", "time", "--distance", "2.0"], "workspace_length"),
])
def test_refusals_name_the_cause_and_write_nothing(tmp_path: Path, capsys, argv: list[str],
                                                   message: str) -> None:
    out = tmp_path / "never.json"
    assert main(["plan", "optimal", *argv, "-o", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
