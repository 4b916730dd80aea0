"""Acquisition campaigns on disk: their recipes made in a process pool, the campaign TOML,
and how long the campaign will take on the robot and how much it will record.

`plans.acquisition` makes each trial from its own random stream, so the pool's result does not
depend on how many workers ran it or in what order they finished.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from plans.acquisition import SEED_MIX, Mix, TrialSpec, draw_plan, make_recipe
from plans.campaign import Campaign, CampaignPolicy
from plans.models import MSDModel
from plans.recipe import DEFAULT_LIMITS, Limits, Recipe

Progress = Callable[[int, int], None]
"""Called with (done, total) as recipes come in."""


def generate_recipes(count: int, seed: int, model: MSDModel, *, mix: Mix = SEED_MIX,
                     limits: Limits = DEFAULT_LIMITS, record_s: float = 6.0, workers: int = 1,
                     progress: Progress | None = None) -> list[Recipe]:
    """The campaign's `count` recipes in run order, made by `workers` processes (1: in this
    one)."""
    specs = draw_plan(count, seed, mix)
    make = partial(make_recipe, model=model, limits=limits, record_s=record_s)
    if workers <= 1:
        return _collect(map(make, specs), len(specs), progress)
    # spawn, not fork: the caller may hold threads (a daemon, a Dask client) that fork would copy
    # in whatever state they were in.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        return _collect(pool.map(make, specs, chunksize=_chunk(specs, workers)), len(specs),
                        progress)


def _chunk(specs: Sequence[TrialSpec], workers: int) -> int:
    return max(1, min(16, len(specs) // (8 * workers)))


def _collect(recipes: Iterable[Recipe], total: int, progress: Progress | None) -> list[Recipe]:
    out: list[Recipe] = []
    for recipe in recipes:
        out.append(recipe)
        if progress is not None:
            progress(len(out), total)
    return out


CAMPAIGN_FILE = "campaign.toml"
RECIPE_DIR = "recipes"


def write_campaign(recipes: Sequence[Recipe], directory: Path, name: str, *,
                   policy: CampaignPolicy | None = None, force: bool = False) -> Path:
    """Write `directory/campaign.toml` and one recipe JSON per trial under `recipes/`.

    An existing campaign in `directory` is refused unless `force`; the TOML is written last,
    under a temporary name, so a campaign.toml is never left half written.
    """
    Campaign(name=name, recipes=list(recipes[:1]))  # checks the name before anything is written
    target = directory / CAMPAIGN_FILE
    if target.exists() and not force:
        raise FileExistsError(f"{target} already exists; pass --force to replace it")
    (directory / RECIPE_DIR).mkdir(parents=True, exist_ok=True)
    lines = [f"name = {json.dumps(name)}", ""]
    policy = policy or CampaignPolicy()
    lines += _toml_table("policy", policy.model_dump(exclude={"settle", "retry", "learn"}))
    lines += _toml_table("policy.settle", policy.settle.model_dump(exclude_none=True))
    lines += _toml_table("policy.retry", policy.retry.model_dump())
    for index, recipe in enumerate(recipes):
        relative = f"{RECIPE_DIR}/{index:05d}_{recipe.file_stem}.json"
        recipe.save(directory / relative)
        lines += ["[[trial]]", f"recipe = {json.dumps(relative)}", ""]
    partial_path = target.with_suffix(".toml.part")
    partial_path.write_text("\n".join(lines))
    os.replace(partial_path, target)
    return target


def _toml_table(name: str, values: dict[str, object]) -> list[str]:
    # JSON's strings, numbers and booleans are TOML's too; the policy holds nothing else.
    return [f"[{name}]", *(f"{key} = {json.dumps(value)}" for key, value in values.items()), ""]


SCHEDULER_OVERHEAD_S = 0.12
"""Measured scheduler overhead between trials (s; README, `bench_campaign`)."""

JSON_BYTES_PER_S = 250 * (230 + 240 + 30) + 180 * 350
"""The JSON topics' bytes per second of recording: setpoint, feedback and model at 250 Hz,
η per frame (message sizes measured on a trial file)."""


@dataclass(frozen=True)
class Estimate:
    """How long a campaign takes on the robot and how much it records (s, bytes)."""

    trials: int
    motion_s: float
    recording_s: float
    settle_wait_s: float
    overhead_s: float
    disk_bytes: float

    @property
    def total_s(self) -> float:
        """Motion, recording after it, waiting for the liquid to settle, and overhead."""
        return self.recording_s + self.settle_wait_s + self.overhead_s


def estimate(recipes: Sequence[Recipe], model: MSDModel, policy: CampaignPolicy,
             frame_bytes: int, frame_rate: float) -> Estimate:
    """The campaign's time and disk on the robot.

    Each trial records its motion and `settle_s`; before the next, the liquid must settle:
    with the camera, |η| below the threshold for `hold_s`, estimated from the model's residual
    at the end of the recording decaying at ζω₁ (the real flask decays slower: seed §4.1);
    with the model rule, `model_cycles`/(ζω₁). Frames are counted uncompressed (Mono8 ROI), an
    upper bound: lz4 saves about a quarter on the twin's frames.
    """
    rule = policy.settle
    decay = float(model.zeta[0] * model.omega[0])
    motion = recording = wait = 0.0
    for recipe in recipes:
        tail = round(recipe.settle_s / recipe.dt)
        eta = model.simulate(np.concatenate([recipe.arrays[2], np.zeros(tail + 1)]), recipe.dt)
        motion += recipe.duration
        recording += recipe.duration + recipe.settle_s
        if rule.mode == "model":
            wait += rule.model_cycles / decay
        else:
            residual = float(np.max(np.abs(eta[-max(2, round(0.5 / recipe.dt)):])))
            below = max(0.0, math.log(residual / rule.threshold_m) / decay) if residual else 0.0
            wait += min(below, rule.timeout_s) + rule.hold_s
    repeat = policy.repeat
    per_second = frame_bytes * frame_rate + JSON_BYTES_PER_S
    return Estimate(trials=len(recipes) * repeat, motion_s=motion * repeat,
                    recording_s=recording * repeat, settle_wait_s=wait * repeat,
                    overhead_s=SCHEDULER_OVERHEAD_S * len(recipes) * repeat,
                    disk_bytes=per_second * recording * repeat)
