"""Where the next trial runs along the flask axis: as given, mirrored, or after a reposition.

Trials run back to back, so a trial starts where the previous one ended. The arm's position along
the axis is measured from the station's home pose (m). A recipe that would leave the workspace
from there is mirrored if the campaign alternates and the mirror fits; otherwise the arm first
makes a slow, slosh-free reposition move to the nearest start position from which it fits.
"""

from __future__ import annotations

from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict, Field, model_validator

from plans.models import MSDModel
from plans.profiles.trapezoid import scurve
from plans.recipe import Limits, Recipe
from plans.shaping import shape, zv

AT_REST_TOLERANCE_M = 2e-4
"""How far outside the workspace a measured position may read and still count as its edge. An arm
at rest reads back a few µm from its target (servo settling, KRNX's float32 XYZOAT), so a trial
that ended at the edge would otherwise send the next one on a reposition instead of mirroring."""


class Workspace(BaseModel):
    """The stretch of the flask axis the arm may use, from the home pose (m)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    # Home sits mid-travel: a 600 mm line centred on it stays inside the MC004N's reach.
    lower: float = Field(default=-0.31, allow_inf_nan=False, description="m from home")
    upper: float = Field(default=0.31, allow_inf_nan=False, description="m from home")

    @model_validator(mode="after")
    def _ordered(self) -> Workspace:
        if not self.lower < self.upper:
            raise ValueError(f"workspace lower = {self.lower} m must be below upper = {self.upper}")
        if not self.lower <= 0.0 <= self.upper:
            raise ValueError("the workspace must contain the home position (0 m)")
        return self

    def admits(self, start: float, recipe: Recipe, margin: float = AT_REST_TOLERANCE_M) -> bool:
        s, _, _ = recipe.arrays
        return (self.lower - margin <= start + float(s.min())
                and start + float(s.max()) <= self.upper + margin)

    def misfit(self, recipe: Recipe) -> str | None:
        """None if `recipe` fits somewhere in the workspace (after a reposition if need be),
        else why not, with both lengths."""
        s, _, _ = recipe.arrays
        span = float(s.max()) - float(s.min())
        length = self.upper - self.lower
        if span <= length + AT_REST_TOLERANCE_M:
            return None
        return (f"recipe {recipe.name!r} spans {span:.3f} m (s from {float(s.min()):+.3f} to "
                f"{float(s.max()):+.3f} m) but the workspace (scheduler.workspace, "
                f"{self.lower:+.3f} to {self.upper:+.3f} m) is {length:.3f} m long")

    def start_range(self, recipe: Recipe) -> tuple[float, float]:
        """The start positions (m) from which `recipe` stays inside."""
        s, _, _ = recipe.arrays
        return self.lower - float(s.min()), self.upper - float(s.max())


class RepositionConfig(BaseModel):
    """The slow move between trials: gentle limits, ZV-shaped on the first mode."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    v_max: float = Field(default=0.15, gt=0, le=1.0, allow_inf_nan=False, description="m/s")
    a_max: float = Field(default=0.3, gt=0, le=3.0, allow_inf_nan=False, description="m/s²")
    j_max: float = Field(default=1.0, gt=0, le=100.0, allow_inf_nan=False, description="m/s³")


@dataclass(frozen=True)
class Placement:
    """The trial as it will run, and the start position (m) to reposition to first, if any."""

    recipe: Recipe
    mirrored: bool
    reposition_to: float | None


class PlacementError(ValueError):
    """The recipe cannot run anywhere in the workspace."""


def place(recipe: Recipe, position: float, workspace: Workspace, *, alternate: bool) -> Placement:
    """Decide how `recipe` runs from `position` (m from home)."""
    if workspace.admits(position, recipe):
        return Placement(recipe, mirrored=False, reposition_to=None)
    if alternate:
        mirror = recipe.mirrored()
        if workspace.admits(position, mirror):
            return Placement(mirror, mirrored=True, reposition_to=None)
    if (misfit := workspace.misfit(recipe)) is not None:
        raise PlacementError(misfit)
    low, high = workspace.start_range(recipe)
    high = max(low, high)  # a recipe within the tolerance of the whole length
    return Placement(recipe, mirrored=False, reposition_to=min(max(position, low), high))


def reposition_recipe(distance: float, model: MSDModel, config: RepositionConfig,
                      limits: Limits) -> Recipe:
    """A slow rest-to-rest move over `distance` (m), ZV-shaped for the first sloshing mode."""
    base = scurve(distance, v_max=config.v_max, a_max=config.a_max, j_max=config.j_max,
                  limits=limits, name=f"reposition {distance * 1e3:+.1f} mm", settle_s=0.0)
    return shape(base, zv(float(model.omega[0]), float(model.zeta[0])),
                 name=f"reposition {distance * 1e3:+.1f} mm")
