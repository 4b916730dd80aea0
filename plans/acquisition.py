"""Acquisition campaigns: the seed's mix of industrial and optimised profiles (seed §2.3).

A campaign of `count` trials is drawn in two steps, so that it can be built in any number of
processes and still come out the same:

1. `draw_plan(count, seed, mix)` decides every trial's kind: the mix's fractions become whole
   counts (largest remainder), and the order is shuffled by `seed`;
2. `make_recipe(spec, …)` makes trial `spec.index` from its own random stream, seeded by
   (`seed`, index), so no trial depends on another.

Industrial kinds are standard profiles with random distance and duration inside the limits
(`plans.profiles.random_recipe`) and the same shaped by a ZV shaper of the first mode. Optimised
kinds are `plans.ocp` solutions for random targets and η limits: slosh-minimising (fixed time),
time-optimal, and mixing-maximising, whose motions carry the high-frequency, impulsive content
of optimal control. A draw that the planner finds infeasible is drawn again.

Units: distances in m, durations in s, η limits in m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, JsonValue, model_validator

from plans import ocp
from plans.kinds import INDUSTRIAL_KINDS, KINDS, OPTIMISED_KINDS, family_of
from plans.models import MSDModel
from plans.profiles import random_recipe
from plans.recipe import DEFAULT_LIMITS, Limits, Recipe
from plans.shaping import for_modes, shape


class Mix(BaseModel):
    """Shares of each kind in a campaign; they are normalised, so they need not sum to 1.

    The seed mix is 60 % industrial and 40 % optimised, the optimised ones mostly slosh
    minimisation as in the seed (§2.3). Mixing solutions are few: each is a non-convex IPOPT
    solve of 5–15 s (a slosh QP takes 0.1–0.3 s). With 9,822 trials that is about 3,900
    optimised ones, of which a dataset keeps about 1,000 for validation (seed §4.2).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)

    trapezoid: float = Field(default=0.12, ge=0, allow_inf_nan=False)
    cycloidal: float = Field(default=0.14, ge=0, allow_inf_nan=False)
    harmonic: float = Field(default=0.14, ge=0, allow_inf_nan=False)
    spline: float = Field(default=0.14, ge=0, allow_inf_nan=False)
    zv: float = Field(default=0.06, ge=0, allow_inf_nan=False)
    min_slosh: float = Field(default=0.33, ge=0, allow_inf_nan=False, alias="ocp.min_slosh")
    time_optimal: float = Field(default=0.05, ge=0, allow_inf_nan=False,
                                alias="ocp.time_optimal")
    mixing: float = Field(default=0.02, ge=0, allow_inf_nan=False, alias="ocp.mixing")

    @model_validator(mode="after")
    def _not_empty(self) -> Mix:
        if sum(self.shares().values()) <= 0:
            raise ValueError("mix: at least one kind needs a positive share")
        return self

    def shares(self) -> dict[str, float]:
        """Share of each kind by its name in `KINDS` (not normalised)."""
        return self.model_dump(by_alias=True)

    def counts(self, count: int) -> dict[str, int]:
        """Whole numbers of trials per kind summing to `count` (largest-remainder rounding)."""
        shares = self.shares()
        total = sum(shares.values())
        exact = {kind: count * share / total for kind, share in shares.items()}
        out = {kind: math.floor(x) for kind, x in exact.items()}
        by_remainder = sorted(exact, key=lambda kind: (out[kind] - exact[kind], KINDS.index(kind)))
        for kind in by_remainder[: count - sum(out.values())]:
            out[kind] += 1
        return out


SEED_MIX: Final = Mix()

@dataclass(frozen=True)
class TrialSpec:
    """What trial `index` of the campaign drawn with `seed` is; `make_recipe` builds it."""

    index: int
    kind: str
    seed: int

    @property
    def name(self) -> str:
        return f"acq-{self.seed}-{self.index:05d}-{self.kind.removeprefix('ocp.')}"


def draw_plan(count: int, seed: int, mix: Mix = SEED_MIX) -> list[TrialSpec]:
    """The kind of every trial, in run order; the same (`count`, `seed`, `mix`) give the same."""
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    kinds = [kind for kind, n in mix.counts(count).items() for _ in range(n)]
    order = np.random.default_rng([seed, 0x6B696E64]).permutation(count)  # "kind"
    return [TrialSpec(index=i, kind=kinds[j], seed=seed) for i, j in enumerate(order)]


@dataclass(frozen=True)
class Ranges:
    """Where random targets are drawn from (m, s, m)."""

    distance: tuple[float, float] = (0.1, 0.6)
    duration: tuple[float, float] = (0.6, 3.0)
    eta_max: tuple[float, float] = (0.003, 0.010)
    mixing_distance: tuple[float, float] = (0.05, 0.3)
    mixing_duration: tuple[float, float] = (0.8, 1.0)


DEFAULT_RANGES: Final = Ranges()

MAX_DRAWS: Final = 12
"""Attempts at a feasible optimised trial before the campaign is refused."""


def make_recipe(spec: TrialSpec, model: MSDModel, *, limits: Limits = DEFAULT_LIMITS,
                ranges: Ranges = DEFAULT_RANGES, record_s: float = 6.0) -> Recipe:
    """Trial `spec` as a validated recipe, from its own random stream.

    `settle_s` is set so that the recording (motion samples, then settle) is `record_s` long,
    with at least 1 s of settle;
    meta["acquisition"] records the kind, family, seed and index.
    """
    rng = np.random.default_rng([spec.seed, spec.index])
    if spec.kind in OPTIMISED_KINDS:
        recipe = _optimised(rng, spec, model, limits, ranges)
    elif spec.kind == "zv":
        base = random_recipe(rng, str(rng.choice(["cycloidal", "harmonic", "trapezoid"])),
                             limits=limits, name=spec.name, max_distance=ranges.distance[1],
                             durations=ranges.duration)
        shaper = for_modes("zv", model.omega[:1], model.zeta[:1])
        recipe = shape(base, shaper, limits=limits, name=spec.name)
    elif spec.kind in INDUSTRIAL_KINDS:
        recipe = random_recipe(rng, spec.kind, limits=limits, name=spec.name,
                               max_distance=ranges.distance[1], durations=ranges.duration)
    else:
        raise ValueError(f"unknown acquisition kind {spec.kind!r}; choose from {', '.join(KINDS)}")
    settle = min(60.0, max(1.0, round((record_s - recipe.duration) / limits.dt - 1) * limits.dt))
    meta = {**_without_timings(recipe.meta),
            "acquisition": {"kind": spec.kind, "family": family_of(spec.kind),
                            "seed": spec.seed, "index": spec.index}}
    return Recipe.model_validate({**recipe.model_dump(by_alias=True), "settle_s": settle,
                                  "meta": meta}, context={"limits": limits})


TIMINGS: Final = frozenset({"solve_time_s", "warm_start_time_s"})
"""Solver wall times in `plans.ocp` meta. They differ from run to run, and would make the same
seed give recipes with other hashes (and so other splits), so acquisition recipes drop them."""


def _without_timings(meta: dict[str, JsonValue]) -> dict[str, JsonValue]:
    return {key: _without_timings(value) if isinstance(value, dict) else value
            for key, value in meta.items() if key not in TIMINGS}


def _on_grid(rng: np.random.Generator, bounds: tuple[float, float], dt: float) -> float:
    return round(float(rng.uniform(*bounds)) / dt) * dt


def _optimised(rng: np.random.Generator, spec: TrialSpec, model: MSDModel, limits: Limits,
               ranges: Ranges) -> Recipe:
    last_error: Exception | None = None
    for _ in range(MAX_DRAWS):
        sign = float(rng.choice([-1.0, 1.0]))
        eta_max = float(rng.uniform(*ranges.eta_max))
        if spec.kind == "ocp.time_optimal":
            problem = dict(goal="time", distance=sign * float(rng.uniform(*ranges.distance)),
                           eta_max=eta_max)
        elif spec.kind == "ocp.min_slosh":
            problem = dict(goal="slosh", distance=sign * float(rng.uniform(*ranges.distance)),
                           duration=_on_grid(rng, ranges.duration, limits.dt),
                           eta_max=eta_max)
        else:
            problem = dict(goal="mixing",
                           distance=sign * float(rng.uniform(*ranges.mixing_distance)),
                           duration=_on_grid(rng, ranges.mixing_duration, limits.dt),
                           eta_max=eta_max)
        try:
            return ocp.plan(ocp.OCPProblem(**problem, limits=limits, model=model), name=spec.name)
        except ocp.PlanningError as exc:  # infeasible target or limit: draw another
            last_error = exc
    raise ValueError(f"{spec.name}: no feasible {spec.kind} target in {MAX_DRAWS} draws "
                     f"(last: {last_error})")
