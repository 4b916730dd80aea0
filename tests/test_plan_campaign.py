"""`labd plan campaign`: a reproducible acquisition campaign whose every recipe validates."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from labd.cli import main
from labd.datasets.generate import estimate, generate_recipes
from plans.acquisition import SEED_MIX, Mix
from plans.campaign import CampaignPolicy, load_campaign
from plans.kinds import KINDS, kind_of
from plans.models import EXAMPLE_TANK, MSDModel

MODEL = MSDModel(tank=EXAMPLE_TANK)
CHEAP = ["--share", "ocp.time_optimal=0", "--share", "ocp.mixing=0"]


def test_same_seed_same_campaign_and_every_recipe_loads(tmp_path: Path, capsys) -> None:
    argv = ["plan", "campaign", "--mix", "seed", "--count", "12", "--seed", "4", *CHEAP]
    assert main([*argv, "-o", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert "12 recipes" in out and "on the robot: about" in out and "disk: up to" in out
    assert main([*argv, "-o", str(tmp_path / "b"), "--workers", "2"]) == 0
    a = load_campaign(tmp_path / "a" / "campaign.toml")  # validates every recipe
    b = load_campaign(tmp_path / "b" / "campaign.toml")
    assert a.name == "acq-seed-4" and len(a.recipes) == 12
    assert [r.to_json() for r in a.recipes] == [r.to_json() for r in b.recipes]
    for recipe in a.recipes:
        assert recipe.duration + recipe.settle_s + recipe.dt == pytest.approx(6.0) or \
            recipe.settle_s == 1.0
    assert {kind_of(r) for r in a.recipes} <= {"trapezoid", "cycloidal", "harmonic", "spline",
                                              "zv", "ocp.min_slosh"}


def test_existing_campaign_is_refused_and_kept(tmp_path: Path, capsys) -> None:
    target = tmp_path / "campaign.toml"
    target.write_text("keep me")
    argv = ["plan", "campaign", "--mix", "seed", "--count", "2", *CHEAP, "-o", str(tmp_path)]
    assert main(argv) == 2
    assert "already exists; pass --force" in capsys.readouterr().err
    assert target.read_text() == "keep me"
    assert main([*argv, "--force"]) == 0
    assert len(load_campaign(target).recipes) == 2


def test_bad_shares_name_the_kind(capsys, tmp_path: Path) -> None:
    assert main(["plan", "campaign", "--mix", "seed", "--share", "wobble=1", "-o",
                 str(tmp_path)]) == 2
    assert "unknown kind 'wobble'" in capsys.readouterr().err
    assert main(["plan", "campaign", "--mix", "seed", "--share", "spline=-1", "-o",
                 str(tmp_path)]) == 2
    assert "spline" in capsys.readouterr().err


def test_estimate_adds_up() -> None:
    mix = SEED_MIX.model_copy(update={"time_optimal": 0.0, "mixing": 0.0, "min_slosh": 0.0})
    recipes = generate_recipes(5, 1, MODEL, mix=mix)
    policy = CampaignPolicy(repeat=2)
    cost = estimate(recipes, MODEL, policy, frame_bytes=1000, frame_rate=100.0)
    recording = 2 * sum(r.duration + r.settle_s for r in recipes)
    assert cost.trials == 10
    assert cost.recording_s == pytest.approx(recording)
    assert cost.motion_s == pytest.approx(2 * sum(r.duration for r in recipes))
    assert cost.settle_wait_s >= 10 * policy.settle.hold_s
    assert cost.total_s == pytest.approx(cost.recording_s + cost.settle_wait_s + cost.overhead_s)
    assert cost.disk_bytes > 100_000 * recording
    model_rule = CampaignPolicy(settle={"mode": "model"})
    assert estimate(recipes, MODEL, model_rule, 1, 1.0).settle_wait_s == pytest.approx(
        5 * MODEL.settle_time(4.0))


@settings(max_examples=80, deadline=None)
@given(count=st.integers(1, 20_000),
       shares=st.lists(st.floats(0, 10, allow_nan=False), min_size=len(KINDS),
                       max_size=len(KINDS)).filter(lambda xs: sum(xs) > 1e-6))
def test_mix_counts_are_whole_and_closest_to_the_shares(count: int, shares: list[float]) -> None:
    mix = Mix.model_validate(dict(zip(KINDS, shares, strict=True)))
    counts = mix.counts(count)
    assert sum(counts.values()) == count and min(counts.values()) >= 0
    total = sum(shares)
    for kind, share in zip(KINDS, shares, strict=True):
        assert abs(counts[kind] - count * share / total) < 1 + 1e-9
