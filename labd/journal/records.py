"""What the journal stores and hands back: states, the trial result, and the row views.

Times are wall-clock seconds since the Unix epoch (float), as `time.time()` gives them; they are
for people and ordering of history, never for control loops.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, JsonValue

from plans.campaign import CampaignPolicy
from plans.recipe import Recipe

CampaignState = Literal["queued", "running", "paused", "stopped", "done"]
ItemState = Literal["queued", "running", "done", "failed", "aborted", "interrupted", "removed"]
TrialStatus = Literal["done", "failed", "aborted", "interrupted"]

ACTIVE_ITEM_STATES: tuple[ItemState, ...] = ("queued", "running")
RUNNABLE_CAMPAIGN_STATES: tuple[CampaignState, ...] = ("queued", "running")

CAMPAIGN_TRANSITIONS: dict[CampaignState, frozenset[CampaignState]] = {
    "queued": frozenset({"running", "paused", "stopped"}),
    "running": frozenset({"queued", "paused", "stopped", "done"}),
    "paused": frozenset({"queued", "running", "stopped"}),
    "stopped": frozenset(),
    "done": frozenset(),
}
"""Which campaign state may follow which; `stopped` and `done` are final."""


class JournalError(Exception):
    """A journal operation that cannot be done; nothing was changed."""


class NotFoundError(JournalError, LookupError):
    """No campaign, item or result with that id."""


class ConflictError(JournalError):
    """The operation does not fit the current state (e.g. removing a running item)."""


class InvalidInputError(JournalError, ValueError):
    """An argument the journal refuses (e.g. too many trials in one submission)."""


def _finite_or_none(value: Any) -> Any:
    # NaN metrics happen (a P2P ratio against a zero peak); JSON and SQLite cannot hold them, and
    # losing a trial's result over one would be worse than recording "no value".
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


FiniteOrNone = Annotated[float | None, BeforeValidator(_finite_or_none)]


class TrialResult(BaseModel):
    """One run of one queue item, as the scheduler reports it.

    Peaks are |η| maxima (m); `stream_jitter_p99_s` is the 99th percentile of the setpoint stream's
    period error (s); `metrics` holds the seed Table 1 figures (MAE, RMSE, max error in m, P2P %).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    status: TrialStatus
    started_at: FiniteOrNone = None
    finished_at: FiniteOrNone = None
    peak_eta_measured_m: FiniteOrNone = None
    peak_eta_predicted_m: FiniteOrNone = None
    metrics: dict[str, FiniteOrNone | dict[str, FiniteOrNone]] = Field(
        default_factory=dict, description="the analytic model's figures, and each learned "
        "model's under its name")
    file_path: str | None = None
    frame_drops: int | None = Field(default=None, ge=0)
    stream_jitter_p99_s: FiniteOrNone = None
    error: str | None = Field(default=None, max_length=4000)
    details: dict[str, JsonValue] = Field(default_factory=dict,
                                          description="anything else the scheduler keeps")


class _Row(BaseModel):
    model_config = ConfigDict(frozen=True)


class CampaignRow(_Row):
    id: int
    name: str
    policy: CampaignPolicy
    state: CampaignState
    reason: str | None
    created_at: float
    updated_at: float
    counts: dict[str, int] = Field(description="items per state")


class ItemRow(_Row):
    """One queue item without its recipe samples. `position` is its 0-based place among the
    queued items (None unless queued); `trial_index` its place in the campaign's run order."""

    id: int
    campaign_id: int
    campaign: str
    trial_index: int
    recipe_name: str
    duration_s: float
    n_samples: int
    state: ItemState
    position: int | None
    attempts: int
    last_error: str | None
    created_at: float
    updated_at: float
    started_at: float | None
    finished_at: float | None


class ResultRow(TrialResult):
    id: int
    item_id: int
    attempt: int
    recorded_at: float


class ItemDetail(_Row):
    item: ItemRow
    campaign: CampaignRow
    results: list[ResultRow]
    recipe: dict[str, JsonValue] | None = Field(description="the recipe JSON, if asked for")


class ClaimedItem(_Row):
    """The item the scheduler runs next, with everything it needs to run it."""

    item_id: int
    campaign_id: int
    campaign: str
    policy: CampaignPolicy
    trial_index: int
    attempt: int = Field(description="1 for the first run of this item")
    recipe: Recipe


class AddResult(_Row):
    campaign_id: int
    item_ids: list[int]


class RecoveredItem(_Row):
    """An item found `running` at start-up: its result row and whether it went back in the queue."""

    item_id: int
    result_id: int
    attempt: int
    requeued: bool


class LearnIteration(_Row):
    """One observed trial of a learning campaign (`policy.learn`): the limit its plan was made for
    and what it measured (m; duration s, cost s), and what the loop did next (`action`, and
    `next_limit_m`, the limit of the next plan, None when it stopped or kept the plan)."""

    iteration: int = Field(ge=1)
    result_id: int
    planned_limit_m: float
    duration_s: float
    predicted_peak_m: FiniteOrNone
    measured_peak_m: float
    measured_residual_m: float
    measured_cost: float
    in_band: bool
    action: str = Field(max_length=1000)
    next_limit_m: FiniteOrNone = None


class LearnIterationRow(LearnIteration):
    """A `LearnIteration` as stored, with the sha256 of the recipe it ran and of the next plan."""

    id: int
    campaign_id: int
    recipe_sha256: str
    next_recipe_sha256: str | None
    recorded_at: float


class HistoryEntry(_Row):
    id: int
    at: float
    event: str
    campaign_id: int | None
    item_id: int | None
    message: str
    data: dict[str, JsonValue]


class HistoryPage(_Row):
    """Newest first; pass `next_before_id` as `before_id` for the next (older) page."""

    entries: list[HistoryEntry]
    next_before_id: int | None
