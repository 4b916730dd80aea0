"""A campaign: an ordered list of recipes plus the policy the scheduler runs them under.

Campaigns are written in TOML under `recipes/campaigns/` or submitted over ZeroMQ. A TOML campaign
names its trials by recipe file (relative to the TOML file); the policy says how often to repeat
the list, whether to alternate direction, how to decide the liquid has settled, and how to retry.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, Self

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import PydanticCustomError

from plans.errors import InputFileError, describe
from plans.learnspec import LearnSpec
from plans.recipe import DEFAULT_LIMITS, Limits, Recipe

_CAMPAIGN_NAME = re.compile(r"[A-Za-z0-9._-]*[A-Za-z0-9][A-Za-z0-9._-]*")
MAX_CAMPAIGN_NAME = 80


def _usable_as_folder(name: str) -> str:
    if not _CAMPAIGN_NAME.fullmatch(name):
        raise PydanticCustomError(
            "campaign_name",
            "campaign name '{name}' names the data folder: use letters, digits, '.', '_' and "
            "'-', with at least one letter or digit", {"name": name[:100]})
    return name


CampaignName = Annotated[str, Field(min_length=1, max_length=MAX_CAMPAIGN_NAME),
                         AfterValidator(_usable_as_folder)]
"""A campaign's name is its data folder's name: letters, digits, `.`, `_` and `-`, with at least
one letter or digit (so never `.`, `..` or a name that sanitises to nothing)."""


class SettleRule(BaseModel):
    """When the liquid counts as settled before a trial starts.

    With a camera: |η| below `threshold_m` for `hold_s`, giving up after `timeout_s`. With no
    camera (or `mode = "model"`): wait `model_cycles`/(ζω₁) seconds after the last motion.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    mode: Literal["auto", "camera", "model"] = "auto"
    threshold_m: float = Field(default=0.0005, gt=0, le=0.05, allow_inf_nan=False)
    hold_s: float = Field(default=0.5, ge=0, le=60, allow_inf_nan=False)
    timeout_s: float = Field(default=60.0, gt=0, le=3600, allow_inf_nan=False)
    model_cycles: float = Field(default=4.0, gt=0, le=50, allow_inf_nan=False)
    active: bool | None = Field(
        default=None, description="active settling: estimate the sloshing from the camera and "
        "damp it with a short move (`plans.settling`), falling back to waiting when the estimate "
        "is poor; None: on in simulation, off on the real station")


class RetryPolicy(BaseModel):
    """How a failed trial is retried: up to `max_attempts` runs in all, `backoff_s` apart."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    max_attempts: int = Field(default=2, ge=1, le=10)
    backoff_s: float = Field(default=2.0, ge=0, le=600, allow_inf_nan=False)


class CampaignPolicy(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    repeat: int = Field(default=1, ge=1, le=10_000, description="passes over the recipe list")
    alternate: bool = Field(
        default=True,
        description="mirror a trial that would leave the workspace, so the arm shuttles in place")
    settle: SettleRule = SettleRule()
    retry: RetryPolicy = RetryPolicy()
    learn: LearnSpec | None = Field(
        default=None, description="learning across trials: the campaign repeats one motion, "
        "planned by the daemon and re-planned after each trial from the measured η "
        "(`plans.ilc`); its trials are the budget `learn.trials`")

    @model_validator(mode="before")
    @classmethod
    def _learning_settles_within_its_band(cls, data: Any) -> Any:
        """A learning campaign that names no settle threshold gets half its band (0.125 mm for
        the default 5 % of 5 mm), the loosest it can land with, instead of the 0.5 mm default
        that `_fit_for_learning` would refuse."""
        if not isinstance(data, dict) or data.get("learn") is None:
            return data
        settle = data.get("settle", {})
        if isinstance(settle, SettleRule):
            settle = settle.model_dump(exclude_unset=True)
        if not isinstance(settle, dict) or "threshold_m" in settle:
            return data
        try:
            learn = LearnSpec.model_validate(data["learn"])
        except ValidationError:
            return data  # the field's own validation reports it, with its location
        return {**data, "settle": {**settle, "threshold_m": learn.band * learn.eta_max / 2}}

    @model_validator(mode="after")
    def _fit_for_learning(self) -> Self:
        learn = self.learn
        if learn is None:
            return self
        if self.repeat != 1:
            raise ValueError("policy.repeat must be 1 with policy.learn: the trial budget is "
                             "learn.trials")
        # Liquid still moving when a trial starts adds up to the threshold to its measured
        # peak, at a random phase: above half the band, no correction can land in it.
        most = learn.band * learn.eta_max / 2
        if self.settle.threshold_m > most:
            raise ValueError(
                f"policy.settle.threshold_m = {self.settle.threshold_m:g} m must be at most "
                f"{most:g} m with policy.learn (half its band, learn.band × learn.eta_max / 2): "
                "the liquid left moving at a trial's start shifts its measured peak by as much")
        return self


class Campaign(BaseModel):
    """A named, ordered list of validated recipes and the policy to run them with.

    A learning campaign (`policy.learn`) carries no recipe when submitted: the daemon plans its
    first trial on the station's model, and the journal keeps that plan as its one recipe.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: CampaignName
    policy: CampaignPolicy = CampaignPolicy()
    recipes: list[Recipe] = Field(default_factory=list, max_length=10_000)

    @model_validator(mode="after")
    def _recipes_fit_the_policy(self) -> Self:
        if self.policy.learn is None and not self.recipes:
            raise ValueError("recipes: give at least one recipe (or policy.learn, whose motion "
                             "the daemon plans)")
        if self.policy.learn is not None and len(self.recipes) > 1:
            raise ValueError(f"recipes: a learning campaign repeats one motion, got "
                             f"{len(self.recipes)} recipes")
        return self

    @property
    def n_trials(self) -> int:
        """Queue items the campaign makes: the recipes × repeat, or the learning budget."""
        learn = self.policy.learn
        return learn.trials if learn is not None else len(self.recipes) * self.policy.repeat

    def trials(self) -> list[Recipe]:
        """Every trial in run order: the recipe list `repeat` times (a learning campaign: its
        first plan for every trial of the budget, each re-planned before it runs). Mirroring is
        decided by the scheduler, which knows where the arm is."""
        if self.policy.learn is not None:
            return self.recipes * self.n_trials
        return [recipe for _ in range(self.policy.repeat) for recipe in self.recipes]


class _TrialEntry(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    recipe: Path


class _CampaignFile(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    name: CampaignName
    policy: CampaignPolicy = CampaignPolicy()
    trial: list[_TrialEntry] = Field(default_factory=list)


def load_campaign(path: str | Path, limits: Limits = DEFAULT_LIMITS) -> Campaign:
    """Read a campaign TOML; recipe paths are relative to the TOML file's folder. Raises
    InputFileError naming the file (the TOML or the recipe) and the line or key."""
    path = Path(path)
    spec = _read_campaign_file(path)
    recipes = [Recipe.load(path.parent / entry.recipe, limits=limits) for entry in spec.trial]
    return Campaign(name=spec.name, policy=spec.policy, recipes=recipes)


def campaign_recipe_paths(path: str | Path) -> list[Path]:
    """The recipe files a campaign TOML names, in trial order, unread: for checking each one on
    its own (`labd validate`). Raises InputFileError for the TOML itself."""
    path = Path(path)
    return [path.parent / entry.recipe for entry in _read_campaign_file(path).trial]


def _read_campaign_file(path: Path) -> _CampaignFile:
    with path.open("rb") as f:
        try:
            document = tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise InputFileError(path, f"not valid TOML: {exc}") from None
    try:
        spec = _CampaignFile.model_validate(document)
    except ValidationError as exc:
        raise InputFileError(path, describe(exc)) from None
    if not spec.trial and spec.policy.learn is None:
        raise InputFileError(path, "trial: give at least one [[trial]] (or policy.learn, whose "
                                   "motion the daemon plans)")
    if spec.trial and spec.policy.learn is not None:
        raise InputFileError(path, "trial: a learning campaign (policy.learn) takes no [[trial]]: "
                                   "the daemon plans its motion")
    return spec
