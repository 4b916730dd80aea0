"""The campaign option `learn = {...}` at the boundary and in the journal: parsing, refusals that
name the field and the limit, iteration rows that cannot be counted twice, the next plan handed to
the trials still to run, and the results view of the iterations."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from labd.cli.results import render, write_csv
from labd.journal import ConflictError, InvalidInputError, Journal, TrialResult
from labd.journal.records import LearnIteration
from labd.journal.results import summaries, trial_lines
from labd.scheduler.learning import (
    PEAK_KEY,
    WINDOW_KEY,
    first_plan,
    learning_measurement,
    measured_window,
    window_of,
)
from plans.campaign import Campaign, CampaignPolicy, SettleRule, load_campaign
from plans.errors import InputFileError
from plans.ilc import LearningLoop
from plans.learnspec import LearnSpec
from plans.models import EXAMPLE_TANK, MSDModel
from plans.recipe import Limits, Recipe

MODEL = MSDModel(tank=EXAMPLE_TANK)
STILL = SettleRule(threshold_m=0.0001)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def first() -> Recipe:
    return first_plan(LearnSpec(), MODEL, Limits(), "learn")


def test_the_example_learning_campaign_loads_without_trials() -> None:
    campaign = load_campaign(ROOT / "recipes" / "campaigns" / "learn-time.toml")
    assert campaign.policy.learn == LearnSpec(target="time", eta_max=0.005, trials=5)
    assert campaign.recipes == [] and campaign.n_trials == 5


@pytest.mark.parametrize(("learn", "field", "limit"), [
    ("{ trials = 500 }", "policy.learn.trials", "50"),
    ("{ eta_max = 0.5 }", "policy.learn.eta_max", "0.05"),
    ("{ distance = 3.0 }", "policy.learn.distance", "2"),
    ("{ target = \"slosh\" }", "learn.duration", "required"),
    ("{ target = \"fast\" }", "policy.learn.target", "'time' or 'slosh'"),
    ("{ trials = 5, speed = 2 }", "policy.learn.speed", "Extra inputs"),
])
def test_a_bad_learn_table_names_the_field_and_the_limit(tmp_path: Path, learn: str,
                                                         field: str, limit: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(f'name = "bad"\n[policy]\nlearn = {learn}\n'
                    '[policy.settle]\nthreshold_m = 0.0001\n')
    with pytest.raises(InputFileError) as info:
        load_campaign(path)
    assert field in str(info.value) and limit in str(info.value)


def test_a_learning_campaign_takes_no_trials_and_one_pass(tmp_path: Path) -> None:
    path = tmp_path / "both.toml"
    path.write_text('name = "both"\n[policy]\nlearn = { trials = 3 }\n'
                    '[policy.settle]\nthreshold_m = 0.0001\n'
                    f'[[trial]]\nrecipe = "{ROOT / "recipes/examples/scurve-928ms.json"}"\n')
    with pytest.raises(InputFileError, match="takes no"):
        load_campaign(path)
    with pytest.raises(ValidationError, match="repeat must be 1"):
        CampaignPolicy(repeat=2, learn=LearnSpec(), settle=STILL)
    with pytest.raises(ValidationError, match=r"threshold_m = 0.0005 m must be at most 0.000125"):
        CampaignPolicy(learn=LearnSpec(), settle=SettleRule(threshold_m=0.0005))
    with pytest.raises(ValidationError, match="at least one recipe"):
        Campaign(name="empty")


def test_a_learning_campaign_without_a_threshold_settles_to_half_its_band(
        tmp_path: Path) -> None:
    path = tmp_path / "plain.toml"
    path.write_text('name = "plain"\n[policy]\nlearn = { eta_max = 0.004, band = 0.1 }\n'
                    '[policy.settle]\nhold_s = 0.8\n')
    settle = load_campaign(path).policy.settle
    assert settle.threshold_m == pytest.approx(0.1 * 0.004 / 2) and settle.hold_s == 0.8
    over_the_api = Campaign.model_validate({"name": "api", "policy": {"learn": {}}})
    assert over_the_api.policy.settle.threshold_m == pytest.approx(0.05 * 0.005 / 2)
    assert CampaignPolicy().settle.threshold_m == 0.0005  # other campaigns keep the default


def test_the_measured_window_sits_on_the_prediction_grid_with_gaps_unmeasured() -> None:
    grid = np.arange(0, 200) * 4_000_000 + 10**12
    frames = grid[0] + np.round(np.arange(0, 140) / 180 * 1e9).astype(np.int64)
    eta = 0.003 * np.sin(2 * np.pi * 3.0 * (frames - grid[0]) / 1e9)
    keep = np.ones(frames.size, bool)
    keep[60:70] = False  # 10 dropped frames: 55 ms with nothing measured
    window = measured_window(grid, frames[keep], eta[keep])
    assert len(window) == grid.size
    t = (grid - grid[0]) / 1e9
    measured = [(k, v) for k, v in enumerate(window) if v is not None]
    assert all(abs(v - 0.003 * np.sin(2 * np.pi * 3.0 * t[k])) < 1e-4 for k, v in measured)
    gap = [k for k, v in enumerate(window) if v is None]
    assert gap, "the dropped frames leave a hole"
    inside = [k for k in gap if t[k] < frames[-1] / 1e9 - grid[0] / 1e9]
    assert inside and all(59 / 180 < t[k] < 70 / 180 for k in inside)  # between the frames
    assert all(v is None for v in window[int(0.8 / 0.004):])  # after the last frame


def _finished(journal: Journal, peak: float, window: list[float | None]) -> int:
    item = journal.claim_next()
    assert item is not None
    journal.finish(item.item_id, TrialResult(status="done", peak_eta_measured_m=peak,
                                             details={WINDOW_KEY: window}))
    return journal.item(item.item_id).results[-1].id


def _iteration(index: int, result_id: int, peak: float, action: str,
               next_limit: float | None) -> LearnIteration:
    return LearnIteration(iteration=index, result_id=result_id, planned_limit_m=0.005,
                          duration_s=1.272, predicted_peak_m=0.005, measured_peak_m=peak,
                          measured_residual_m=0.001, measured_cost=0.1, in_band=False,
                          action=action, next_limit_m=next_limit)


def test_iterations_are_kept_once_in_order_and_hand_the_next_plan_on(tmp_path: Path,
                                                                     first: Recipe) -> None:
    journal = Journal(tmp_path / "labd.db")
    spec = LearnSpec(trials=4)
    campaign = Campaign(name="learn", policy=CampaignPolicy(learn=spec, settle=STILL),
                        recipes=[first])
    with pytest.raises(InvalidInputError, match="no first plan"):
        journal.add_campaign(campaign.model_copy(update={"recipes": []}))
    added = journal.add_campaign(campaign)
    assert len(added.item_ids) == 4
    result_id = _finished(journal, 0.0076, [0.001] * 10)
    second = first.model_copy(update={"name": "learn-2"})
    row = journal.record_iteration(added.campaign_id, _iteration(1, result_id, 0.0076,
                                   "re-planned for limit 3.200 mm", 0.0032), first, second)
    assert row.iteration == 1 and row.next_limit_m == 0.0032
    assert row.next_recipe_sha256 != row.recipe_sha256
    before = journal.dump()
    with pytest.raises(ConflictError, match="iteration 1 cannot be recorded next"):
        journal.record_iteration(added.campaign_id, _iteration(1, result_id, 0.0076, "again",
                                                                None), first, second)
    assert journal.dump() == before
    for item_id in added.item_ids[1:]:
        assert journal.item(item_id, include_recipe=True).recipe["name"] == "learn-2"

    result_id = _finished(journal, 0.0049, [0.002] * 10)
    journal.record_iteration(added.campaign_id, _iteration(2, result_id, 0.0049, "converged",
                                                            None), second, None,
                             stop_reason="measured peak within the band")
    assert journal.campaign(added.campaign_id).state == "done"
    states = [journal.item(i).item.state for i in added.item_ids]
    assert states == ["done", "done", "removed", "removed"]
    assert "learning stopped" in (journal.item(added.item_ids[2]).item.last_error or "")

    lines = trial_lines(journal, campaigns=["learn"])
    assert [(line.learn_iteration, line.learn_action) for line in lines] == [
        (1, "re-planned for limit 3.200 mm"), (2, "converged")]
    assert lines[1].recipe == "learn-2" and lines[0].planned_limit_m == 0.005
    table = render(lines, summaries(lines))
    assert "learning campaign learn:" in table and "converged" in table
    assert (lines[0].learn_residual_m, lines[0].learn_cost_s) == (0.001, 0.1)
    first_row = next(row for row in table.splitlines() if "re-planned for limit" in row)
    assert first_row.split()[:7] == ["1", "5.00", f"{first.duration:.3f}", "-", "7.60", "1.00",
                                     "0.100"]
    csv_path = tmp_path / "results.csv"
    with csv_path.open("w", newline="") as out:
        write_csv(lines, out)
    header = csv_path.read_text().splitlines()[0].split(",")
    assert {"learn_iteration", "planned_limit_m", "learn_action", "learn_residual_m",
            "learn_cost_s"} <= set(header)
    assert json.loads(lines[0].model_dump_json())["learn_iteration"] == 1
    journal.close()


def test_a_mirrored_run_is_learned_from_in_its_recipes_direction() -> None:
    """The arm shuttles (alternate): a run mirrored back moved the other way, so its measured η
    has the opposite sign to its recipe's; the loop must see it in the recipe's direction."""
    forward = TrialResult(status="done", details={WINDOW_KEY: [0.001, None, -0.002],
                                                   "mirrored": False})
    back = forward.model_copy(update={"details": {**forward.details, "mirrored": True}})
    np.testing.assert_array_equal(window_of(forward), [0.001, np.nan, -0.002])
    np.testing.assert_array_equal(window_of(back), [-0.001, np.nan, 0.002])
    assert window_of(TrialResult(status="done")) is None


def test_the_peak_the_loop_learns_from_is_the_frames_own() -> None:
    """η follows the static tilt −a·L/(2g) within a millisecond: a jerk-limited corner makes a
    sharp peak that a series resampled on the 4 ms grid cuts; the frames keep it."""
    grid = np.arange(0, 100) * 4_000_000 + 10**12
    frames = grid[0] + np.round((np.arange(0, 70) + 0.5) / 180 * 1e9).astype(np.int64)
    t = (frames - grid[0]) / 1e9
    eta = np.maximum(0.005 - 0.3 * np.abs(t - t[30]), 0.0)  # a corner, 0.3 mm per ms
    kept = learning_measurement(grid, frames, eta)
    window = np.array([np.nan if v is None else v for v in kept[WINDOW_KEY]])
    assert kept[PEAK_KEY] == pytest.approx(0.005)
    assert np.nanmax(window) < 0.005 - 1e-4  # the grid misses the corner by > 0.1 mm
    loop = LearningLoop(LearnSpec(), MODEL)
    loop.adopt(Recipe.from_arrays("r", np.zeros(10), np.zeros(10), np.zeros(10), dt=0.004,
                                  settle_s=0.0))
    long = np.concatenate([window, np.full(400, np.nan)])
    assert loop.assess(long, kept[PEAK_KEY]).peak == pytest.approx(0.005)
