"""Rest-to-rest motion profiles on the controller grid, each returned as a validated `Recipe`.

Every generator takes the distance (m) and duration (s) first (the S-curve's duration is
optional: by default it is time-optimal), then keyword options and `limits`. The recipe's
`meta` records the generator and its parameters, so `rebuild` can make the same shape again at
another duration (time-scaled shaping does).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from plans.profiles.cams import cycloidal, harmonic, poly345, poly4567
from plans.profiles.randomized import random_recipe, random_recipes
from plans.profiles.splines import impulsive, spline
from plans.profiles.trapezoid import scurve, scurve_phases, trapezoid
from plans.recipe import DEFAULT_LIMITS, Limits, Recipe

GENERATORS: dict[str, Callable[..., Recipe]] = {
    "trapezoid": trapezoid,
    "scurve": scurve,
    "cycloidal": cycloidal,
    "harmonic": harmonic,
    "poly345": poly345,
    "poly4567": poly4567,
    "spline": spline,
    "impulsive": impulsive,
}
"""Generators by the name recorded in `meta["generator"]`."""


def rebuild(recipe: Recipe, *, duration: float | None = None,
            limits: Limits = DEFAULT_LIMITS) -> Recipe:
    """The recipe's profile made again from its meta, optionally at another `duration` (s).

    A mirrored recipe comes back mirrored. A shaped one is refused: its meta describes the base
    it was shaped from, so rebuild that and shape it again.
    """
    generator = recipe.meta.get("generator")
    params = recipe.meta.get("params")
    if generator not in GENERATORS or not isinstance(params, dict):
        raise ValueError(f"recipe {recipe.name!r} was not made by a generator in plans.profiles "
                         f"(meta generator = {generator!r}); pass a factory instead")
    if "shaper" in recipe.meta:
        raise ValueError(f"recipe {recipe.name!r} is already shaped; rebuild its base instead")
    kwargs: dict[str, Any] = dict(params)
    if duration is not None:
        kwargs["duration"] = duration
    rebuilt = GENERATORS[str(generator)](**kwargs, limits=limits, name=recipe.name,
                                         settle_s=recipe.settle_s)
    return rebuilt.mirrored() if recipe.meta.get("mirrored") else rebuilt


__all__ = [
    "GENERATORS",
    "cycloidal",
    "harmonic",
    "impulsive",
    "poly345",
    "poly4567",
    "random_recipe",
    "random_recipes",
    "rebuild",
    "scurve",
    "scurve_phases",
    "spline",
    "trapezoid",
]
