"""Seeded random recipes for dataset campaigns, covering the seed's mix (§2.3): splines,
harmonic, cycloidal and trapezoidal profiles, and impulsive, high-frequency content like that of
optimised profiles. The same seed gives the same recipes, and every one is valid."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from plans.profiles.cams import cycloidal, harmonic
from plans.profiles.splines import impulsive, spline
from plans.profiles.trapezoid import trapezoid
from plans.recipe import DEFAULT_LIMITS, Limits, Recipe

Draw = Callable[[np.random.Generator, float, float, Limits, str], Recipe]


def _spline(rng: np.random.Generator, distance: float, duration: float, limits: Limits,
            name: str) -> Recipe:
    taus = np.sort(rng.uniform(0.1, 0.9, rng.integers(1, 5)))
    sigmas = np.clip(taus + rng.normal(0.0, 0.12, taus.size), -0.2, 1.2)
    return spline(distance, duration, np.column_stack([taus, sigmas]).tolist(), limits=limits,
                  name=name)


def _impulsive(rng: np.random.Generator, distance: float, duration: float, limits: Limits,
               name: str) -> Recipe:
    count = int(rng.integers(4, 15))
    levels = rng.uniform(-1.0, 1.0, count)
    levels[0], levels[-1] = abs(levels[0]) + 0.2, -abs(levels[-1]) - 0.2  # go, then stop
    widths = rng.dirichlet(np.full(count, 2.0))
    widths = np.maximum(widths, 0.03)
    return impulsive(distance, duration, levels.tolist(), (widths / widths.sum()).tolist(),
                     limits=limits, name=name)


DRAWS: dict[str, Draw] = {
    "spline": _spline,
    "harmonic": lambda rng, d, t, lim, name: harmonic(d, t, limits=lim, name=name),
    "cycloidal": lambda rng, d, t, lim, name: cycloidal(d, t, limits=lim, name=name),
    "trapezoid": lambda rng, d, t, lim, name: trapezoid(
        d, t, float(rng.uniform(0.15, 0.5)), limits=lim, name=name),
    "impulsive": _impulsive,
}
"""Random draws by kind: each takes (rng, distance m, duration s, limits, name)."""


def random_recipe(rng: np.random.Generator, kind: str, *, limits: Limits = DEFAULT_LIMITS,
                  name: str = "random", max_distance: float = 0.6,
                  durations: tuple[float, float] = (0.6, 3.0)) -> Recipe:
    """One random valid recipe of `kind`: distance ±[0.1, max_distance] m, duration drawn from
    `durations` (s) and lengthened by 25 % steps until the profile fits the limits."""
    if kind not in DRAWS:
        raise ValueError(f"unknown random kind {kind!r}; choose one of {', '.join(DRAWS)}")
    dt = limits.dt
    for _ in range(20):
        distance = float(rng.choice([-1.0, 1.0]) * rng.uniform(0.1, max_distance))
        duration = round(float(rng.uniform(*durations)) / dt) * dt
        for _ in range(12):
            try:
                return DRAWS[kind](rng, distance, duration, limits, name)
            except ValueError:  # too fast, or left the workspace (ValidationError is one)
                duration = round(duration * 1.25 / dt) * dt
    raise ValueError(f"could not draw a valid {kind} recipe within {limits!r}")


def random_recipes(seed: int, count: int, kinds: Sequence[str] = tuple(DRAWS), *,
                   limits: Limits = DEFAULT_LIMITS, prefix: str = "rnd") -> list[Recipe]:
    """`count` recipes cycling through `kinds`, reproducible from `seed`; meta["campaign"]
    records the seed, index and kind."""
    rng = np.random.default_rng(seed)
    out: list[Recipe] = []
    for i in range(count):
        kind = kinds[i % len(kinds)]
        recipe = random_recipe(rng, kind, limits=limits, name=f"{prefix}-{seed}-{i:04d}-{kind}")
        meta = {**recipe.meta, "campaign": {"seed": seed, "index": i, "kind": kind}}
        out.append(recipe.model_copy(update={"meta": meta}))
    return out
