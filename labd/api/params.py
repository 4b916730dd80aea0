"""The params of each API method, as strict pydantic models (no type coercion, no extra keys).

Recipes inside params are validated against the daemon's `Limits`, passed in as the validation
context (`validate_params`), so a recipe the robot would refuse is refused at the door.
"""

from __future__ import annotations

from typing import Annotated, Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from labd.api.protocol import ErrorCode, RpcError, error_list, summarise
from labd.journal import MAX_ITEMS_PER_ADD, MAX_PAGE, ItemState
from plans.campaign import Campaign, CampaignName, CampaignPolicy
from plans.recipe import Limits, Recipe

MAX_ID = 2**62
"""Largest id accepted; SQLite integers are 64-bit."""

MAX_HISTORY_PAGE = 1000

RowId = Annotated[int, Field(ge=1, le=MAX_ID)]


class Params(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", frozen=True)


class NoParams(Params):
    """For methods that take no params."""


class QueueAddParams(Params):
    """Exactly one of `recipe`, `recipes` or `campaign`. `name` and `policy` apply to the
    campaign made for `recipe`/`recipes`."""

    recipe: Recipe | None = None
    recipes: list[Recipe] | None = Field(default=None, min_length=1, max_length=10_000)
    campaign: Campaign | None = None
    name: CampaignName | None = None
    policy: CampaignPolicy | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> QueueAddParams:
        given = [key for key in ("recipe", "recipes", "campaign") if getattr(self, key) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of recipe, recipes or campaign, got "
                             + (", ".join(given) if given else "none"))
        if self.campaign is not None:
            if self.name is not None or self.policy is not None:
                raise ValueError("name and policy go inside campaign, not beside it")
            if self.campaign.policy.learn is not None and self.campaign.recipes:
                raise ValueError("campaign.recipes must be empty with campaign.policy.learn: the "
                                 "daemon plans the motion the campaign learns on")
            trials = len(self.campaign.recipes) * self.campaign.policy.repeat
            if trials > MAX_ITEMS_PER_ADD:
                raise ValueError(f"campaign.policy.repeat × {len(self.campaign.recipes)} recipes "
                                 f"= {trials} trials, more than {MAX_ITEMS_PER_ADD}")
        elif self.policy is not None and self.policy.learn is not None:
            raise ValueError("policy.learn needs a campaign (queue.add campaign = {name, policy}), "
                             "not recipes: the daemon plans the motion it learns on")
        elif self.recipes is not None and self.policy is not None:
            trials = len(self.recipes) * self.policy.repeat
            if trials > MAX_ITEMS_PER_ADD:
                raise ValueError(f"policy.repeat × {len(self.recipes)} recipes = {trials} trials, "
                                 f"more than {MAX_ITEMS_PER_ADD}")
        return self

    def recipe_list(self) -> list[Recipe]:
        if self.recipe is not None:
            return [self.recipe]
        return list(self.recipes or [])


class QueueListParams(Params):
    """`states` to list (default: what is still to run), optionally of one campaign, paged."""

    states: list[ItemState] = Field(default=["queued", "running"], min_length=1, max_length=7)
    campaign_id: RowId | None = None
    limit: int = Field(default=1000, ge=1, le=MAX_PAGE)
    offset: int = Field(default=0, ge=0, le=MAX_ID)


class QueueGetParams(Params):
    id: RowId
    include_recipe: bool = False


class QueueRemoveParams(Params):
    id: RowId


class QueueMoveParams(Params):
    """Put item `id` at `position` among the queued items (0 = next; past the end = last)."""

    id: RowId
    position: int = Field(ge=0, le=MAX_ID)


class QueueClearParams(Params):
    campaign_id: RowId | None = None


class RunPauseParams(Params):
    """`immediate`: stop the trial now (controlled stop; it is requeued). Default: after it."""

    immediate: bool = False


class HistoryListParams(Params):
    """Newest first; `before_id` pages back (pass the previous page's `next_before_id`)."""

    limit: int = Field(default=100, ge=1, le=MAX_HISTORY_PAGE)
    before_id: RowId | None = None
    campaign_id: RowId | None = None
    item_id: RowId | None = None


CampaignKey = RowId | CampaignName

MAX_RESULTS_PAGE = 10_000


class ResultsListParams(Params):
    """Trial runs, oldest first: of `campaigns` (names or ids; none: all), started at or after
    `since` (Unix seconds), `limit` per page from `offset`."""

    campaigns: list[CampaignKey] = Field(default_factory=list, max_length=1000)
    since: float | None = Field(default=None, allow_inf_nan=False)
    limit: int = Field(default=1000, ge=1, le=MAX_RESULTS_PAGE)
    offset: int = Field(default=0, ge=0, le=MAX_ID)


class ResultsSummaryParams(Params):
    """Each campaign's Table 1 over the same selection as `results.list` (no paging)."""

    campaigns: list[CampaignKey] = Field(default_factory=list, max_length=1000)
    since: float | None = Field(default=None, allow_inf_nan=False)


class RecipeValidateParams(Params):
    """The recipe is checked by the handler, which reports its errors as the result."""

    recipe: dict[str, Any]


class PlanPreviewParams(Params):
    """`points`: samples in the decimated series; `tail_s`: time simulated after the motion (s),
    default the recipe's `settle_s`."""

    recipe: Recipe
    points: int = Field(default=500, ge=2, le=20_000)
    tail_s: float | None = Field(default=None, ge=0, le=600, allow_inf_nan=False)


P = TypeVar("P", bound=Params)


def validate_params(model: type[P], params: dict[str, Any], limits: Limits) -> P:
    """Validate `params` as `model`, or raise INVALID_PARAMS naming every bad field."""
    try:
        return model.model_validate(params, context={"limits": limits})
    except ValidationError as exc:
        raise RpcError(ErrorCode.INVALID_PARAMS, f"invalid params: {summarise(exc)}",
                       error_list(exc)) from None
