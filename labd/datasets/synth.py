"""`labd dataset synth`: a dataset straight from the twin's liquid truth, no camera or robot.

Each recipe's commanded acceleration, followed by its settle time at rest, drives
`drivers.twin.liquid.LiquidTruth`; η is the truth itself, or, with a `VisionNoise`, what the
camera and vision would have reported: the truth sampled by the camera's frames, read between
neighbouring frames onto the 4 ms grid, with Gaussian measurement noise, and masked where a frame
was dropped (as `dataset build` masks a recorded trial). The feedback position is the command.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from drivers.twin.liquid import LiquidTruth
from labd.datasets.splits import recipe_hash
from labd.datasets.trial import TrialInfo, TrialSeries
from labd.datasets.writer import DatasetWriter
from plans.kinds import family_of, kind_of
from plans.recipe import Recipe

FloatArray = NDArray[np.float64]

BATCH = 256
"""Trials simulated together: the truth's RK4 is vectorised over them."""


class VisionNoise(BaseModel):
    """The vision's error model: `sigma_m` (m) Gaussian noise on each frame's η, frames at
    `frame_rate` (Hz), each lost with probability `drop_rate`."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    sigma_m: float = Field(default=6e-5, ge=0, le=0.01, allow_inf_nan=False,
                           description="η noise per frame (m); the seed's optical resolution")
    frame_rate: float = Field(default=180.0, gt=0, le=10_000, allow_inf_nan=False)
    drop_rate: float = Field(default=0.0, ge=0, lt=1, allow_inf_nan=False)


def trial_samples(recipe: Recipe) -> int:
    """Samples a trial records: the motion, then `settle_s` at rest."""
    return recipe.n_samples + round(recipe.settle_s / recipe.dt)


def synthesise(recipes: Sequence[Recipe], truth: LiquidTruth, writer: DatasetWriter, *,
               campaign: str, noise: VisionNoise | None = None, seed: int = 0,
               progress: Callable[[int, int], None] | None = None) -> None:
    """Simulate every recipe and add it to `writer` (in the order given)."""
    rng = np.random.default_rng([seed, 0x6E6F6973])  # "nois"
    for start in range(0, len(recipes), BATCH):
        batch = recipes[start:start + BATCH]
        writer.add(_simulate(batch, truth, writer.length, campaign, noise, rng))
        if progress is not None:
            progress(start + len(batch), len(recipes))


def _simulate(recipes: Sequence[Recipe], truth: LiquidTruth, length: int, campaign: str,
              noise: VisionNoise | None, rng: np.random.Generator) -> list[TrialSeries]:
    dt = recipes[0].dt
    counts = [min(trial_samples(r), length) for r in recipes]
    acc = np.zeros((len(recipes), max(counts)))
    for row, recipe in zip(acc, recipes, strict=True):
        a = recipe.arrays[2][: row.size]
        row[: a.size] = a
    eta = truth.simulate(acc, dt)
    out = []
    for i, recipe in enumerate(recipes):
        n = counts[i]
        s, v, a = (_held(x, n) for x in recipe.arrays)
        measured, drops = ((eta[i, :n], 0) if noise is None
                           else _observed(eta[i, :n], dt, noise, rng))
        info = TrialInfo(name=recipe.name, recipe_hash=recipe_hash(recipe),
                         kind=kind_of(recipe), family=family_of(kind_of(recipe)),
                         campaign=campaign, frame_drops=drops)
        out.append(TrialSeries(acc=a, s_cmd=s, v_cmd=v, s_fb=s.copy(), eta=measured, info=info))
    return out


def _held(x: FloatArray, n: int) -> FloatArray:
    """`x` cut, or extended by holding its last sample, to `n` samples (a recipe ends at rest:
    a and v hold 0, s holds the distance)."""
    if x.size >= n:
        return np.array(x[:n])
    return np.concatenate([x, np.full(n - x.size, x[-1])])


def _observed(truth_eta: FloatArray, dt: float, noise: VisionNoise,
              rng: np.random.Generator) -> tuple[FloatArray, int]:
    """The truth as the vision would report it on the grid (NaN where a frame is missing), and
    how many frames were lost."""
    t = np.arange(truth_eta.size) * dt
    frame_t = np.arange(0.0, t[-1] + 2.0 / noise.frame_rate, 1.0 / noise.frame_rate)
    frames = np.interp(frame_t, t, truth_eta) + rng.normal(0.0, noise.sigma_m, frame_t.size)
    lost = rng.random(frame_t.size) < noise.drop_rate
    # A grid sample is read between the frames on either side of it, only if both arrived.
    after = np.minimum(np.searchsorted(frame_t, t, side="right"), frame_t.size - 1)
    before = after - 1
    weight = (t - frame_t[before]) * noise.frame_rate
    out = (1.0 - weight) * frames[before] + weight * frames[after]
    out[lost[before] | lost[after]] = np.nan
    return out, int(np.count_nonzero(lost))
