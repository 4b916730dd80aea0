"""Making an acquisition campaign's recipes, in a process pool.

`plans.acquisition` makes each trial from its own random stream, so the pool's result does not
depend on how many workers ran it or in what order they finished.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from functools import partial

from plans.acquisition import SEED_MIX, Mix, TrialSpec, draw_plan, make_recipe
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
