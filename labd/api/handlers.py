"""The API methods: queue and history against the journal, running through `RunControl`.

Each method first validates its params (a bad request fails there, before anything is touched),
then makes one journal call or one run-control call. Journal and run-control refusals become the
application error codes, so a client can tell "no such item" from "not now".

The server answers clients side by side, so the methods that change something take a lane: the
queue's (add, remove, move, clear) or the run's (start, stop, pause, resume, abort). A lane is
a first-come lock taken right after the params are validated, so the changes in it are made one
at a time in the order they were validated: a `queue.add` that waits for a learning campaign's
first plan lands after it, never before. Reads take no lane and are answered meanwhile; a pause is
not held up by a plan.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable
from typing import Any

from pydantic import JsonValue

from labd.api.events import EventPublisher, Topic
from labd.api.params import (
    HistoryListParams,
    NoParams,
    Params,
    PlanPreviewParams,
    QueueAddParams,
    QueueClearParams,
    QueueGetParams,
    QueueListParams,
    QueueMoveParams,
    QueueRemoveParams,
    RecipeValidateParams,
    ResultsListParams,
    ResultsSummaryParams,
    RunPauseParams,
    validate_params,
)
from labd.api.preview import preview
from labd.api.protocol import ErrorCode, RpcError
from labd.api.validation import recipe_report
from labd.control import RunControl, RunStateError
from labd.journal import (
    AddResult,
    AsyncJournal,
    ConflictError,
    InvalidInputError,
    Journal,
    NotFoundError,
)
from labd.journal.results import summaries, trial_lines
from labd.journal.store import ADHOC_CAMPAIGN
from labd.scheduler.placement import Workspace
from plans.campaign import Campaign
from plans.models import MSDModel
from plans.recipe import Limits

Method = Callable[[Any], Awaitable[JsonValue]]


class Handlers:
    """The method table. Wire it with the daemon's journal, scheduler, model and limits;
    `events` (optional) announces queue changes on the `queue` topic."""

    def __init__(self, journal: AsyncJournal, control: RunControl, *, model: MSDModel,
                 limits: Limits, workspace: Workspace | None = None,
                 events: EventPublisher | None = None) -> None:
        """`workspace`: the scheduler's, which `queue.add` checks each recipe against
        (default: the default workspace)."""
        self._journal = journal
        self._control = control
        self._model = model
        self._limits = limits
        self._workspace = workspace if workspace is not None else Workspace()
        self._events = events
        queue, run = asyncio.Lock(), asyncio.Lock()
        self._methods: dict[str, tuple[type[Params], Method, asyncio.Lock | None]] = {
            "status": (NoParams, self.status, None),
            "queue.add": (QueueAddParams, self.queue_add, queue),
            "queue.list": (QueueListParams, self.queue_list, None),
            "queue.get": (QueueGetParams, self.queue_get, None),
            "queue.remove": (QueueRemoveParams, self.queue_remove, queue),
            "queue.move": (QueueMoveParams, self.queue_move, queue),
            "queue.clear": (QueueClearParams, self.queue_clear, queue),
            "queue.start": (NoParams, self.queue_start, run),
            "queue.stop": (NoParams, self.queue_stop, run),
            "run.pause": (RunPauseParams, self.run_pause, run),
            "run.resume": (NoParams, self.run_resume, run),
            "run.abort": (NoParams, self.run_abort, run),
            "history.list": (HistoryListParams, self.history_list, None),
            "results.list": (ResultsListParams, self.results_list, None),
            "results.summary": (ResultsSummaryParams, self.results_summary, None),
            "recipe.validate": (RecipeValidateParams, self.recipe_validate, None),
            "plan.preview": (PlanPreviewParams, self.plan_preview, None),
        }

    @property
    def methods(self) -> list[str]:
        return sorted(self._methods)

    async def call(self, method: str, params: dict[str, Any]) -> JsonValue:
        """Run `method` with `params`; raises `RpcError` for anything the client got wrong."""
        entry = self._methods.get(method)
        if entry is None:
            raise RpcError(ErrorCode.METHOD_NOT_FOUND, f"method {method[:100]!r} not found",
                           {"methods": list(self.methods)})
        model, handler, lane = entry
        args = validate_params(model, params, self._limits)
        # No await between the validation and taking the lane: the order is the validation's.
        try:
            async with lane or contextlib.nullcontext():
                return await handler(args)
        except NotFoundError as exc:
            raise RpcError(ErrorCode.NOT_FOUND, str(exc)) from None
        except (ConflictError, RunStateError) as exc:
            raise RpcError(ErrorCode.CONFLICT, str(exc)) from None
        except InvalidInputError as exc:
            raise RpcError(ErrorCode.INVALID_PARAMS, str(exc)) from None

    def _announce(self, change: str, **body: JsonValue) -> None:
        if self._events is not None:
            self._events.publish(Topic.QUEUE, {"change": change, **body})

    # -- status and running ---------------------------------------------------------------------

    async def status(self, _: NoParams) -> JsonValue:
        counts = await self._journal.run(Journal.counts)
        campaigns = await self._journal.run(Journal.campaigns, ["queued", "running", "paused"])
        return {"run": await self._control.status(), "queue": counts,
                "campaigns": [c.model_dump(mode="json") for c in campaigns]}

    async def queue_start(self, _: NoParams) -> JsonValue:
        await self._control.start()
        return await self._control.status()

    async def queue_stop(self, _: NoParams) -> JsonValue:
        await self._control.stop_after_current()
        return await self._control.status()

    async def run_pause(self, params: RunPauseParams) -> JsonValue:
        await self._control.pause(params.immediate)
        return await self._control.status()

    async def run_resume(self, _: NoParams) -> JsonValue:
        await self._control.resume()
        return await self._control.status()

    async def run_abort(self, _: NoParams) -> JsonValue:
        await self._control.abort()
        return await self._control.status()

    # -- queue ----------------------------------------------------------------------------------

    async def queue_add(self, params: QueueAddParams) -> JsonValue:
        if params.campaign is not None and params.campaign.policy.learn is not None:
            params = params.model_copy(update={"campaign": await self._first_plan(params)})
        self._check_workspace(params)
        added: AddResult
        if params.campaign is not None:
            added = await self._journal.run(Journal.add_campaign, params.campaign)
        else:
            added = await self._journal.run(Journal.add_recipes, params.recipe_list(),
                                            name=params.name or ADHOC_CAMPAIGN,
                                            policy=params.policy)
        self._announce("added", campaign_id=added.campaign_id, item_ids=list(added.item_ids))
        self._control.wake()
        return added.model_dump(mode="json")

    async def _first_plan(self, params: QueueAddParams) -> Campaign:
        """The learning campaign with its first trial planned on the station's model (in a worker
        thread: a convex plan takes up to a second or so)."""
        # The planners load the convex solvers: only here, so that the CLI, which imports the
        # API's client beside this module, starts without them.
        from labd.scheduler.learning import first_plan
        from plans.ocp.errors import PlanningError

        campaign = params.campaign
        assert campaign is not None and campaign.policy.learn is not None
        try:
            recipe = await asyncio.to_thread(first_plan, campaign.policy.learn, self._model,
                                             self._limits, campaign.name)
        except PlanningError as exc:
            raise RpcError(ErrorCode.INVALID_PARAMS, f"invalid params: campaign.policy.learn: "
                           f"no first plan: {exc}") from None
        return campaign.model_copy(update={"recipes": [recipe]})

    def _check_workspace(self, params: QueueAddParams) -> None:
        """Refuse a recipe that fits the limits but can run nowhere in the workspace."""
        if params.campaign is not None:
            named = [(f"campaign.recipes[{i}]", r) for i, r in enumerate(params.campaign.recipes)]
        elif params.recipe is not None:
            named = [("recipe", params.recipe)]
        else:
            named = [(f"recipes[{i}]", r) for i, r in enumerate(params.recipes or [])]
        errors: list[JsonValue] = []
        for loc, recipe in named:
            if (misfit := self._workspace.misfit(recipe)) is not None:
                errors.append({"loc": loc, "msg": misfit, "type": "workspace"})
        if errors:
            first = errors[0]
            assert isinstance(first, dict)
            more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
            raise RpcError(ErrorCode.INVALID_PARAMS,
                           f"invalid params: {first['loc']}: {first['msg']}{more}", errors[:20])

    async def queue_list(self, params: QueueListParams) -> JsonValue:
        items = await self._journal.run(Journal.items, params.states,
                                        campaign_id=params.campaign_id, limit=params.limit,
                                        offset=params.offset)
        return {"items": [item.model_dump(mode="json") for item in items]}

    async def queue_get(self, params: QueueGetParams) -> JsonValue:
        detail = await self._journal.run(Journal.item, params.id,
                                         include_recipe=params.include_recipe)
        return detail.model_dump(mode="json")

    async def queue_remove(self, params: QueueRemoveParams) -> JsonValue:
        item = await self._journal.run(Journal.remove, params.id)
        self._announce("removed", item_ids=[item.id])
        return item.model_dump(mode="json")

    async def queue_move(self, params: QueueMoveParams) -> JsonValue:
        item = await self._journal.run(Journal.move, params.id, params.position)
        self._announce("moved", item_ids=[item.id], position=item.position)
        return item.model_dump(mode="json")

    async def queue_clear(self, params: QueueClearParams) -> JsonValue:
        removed = await self._journal.run(Journal.clear, params.campaign_id)
        self._announce("cleared", campaign_id=params.campaign_id, removed=removed)
        return {"removed": removed}

    async def history_list(self, params: HistoryListParams) -> JsonValue:
        page = await self._journal.run(Journal.history, limit=params.limit,
                                       before_id=params.before_id,
                                       campaign_id=params.campaign_id, item_id=params.item_id)
        return page.model_dump(mode="json")

    async def results_list(self, params: ResultsListParams) -> JsonValue:
        lines = await self._journal.run(trial_lines, campaigns=params.campaigns,
                                        since=params.since, limit=params.limit,
                                        offset=params.offset)
        return {"trials": [line.model_dump(mode="json") for line in lines]}

    async def results_summary(self, params: ResultsSummaryParams) -> JsonValue:
        lines = await self._journal.run(trial_lines, campaigns=params.campaigns,
                                        since=params.since)
        return {"summaries": [table.model_dump(mode="json") for table in summaries(lines)]}

    # -- planning -------------------------------------------------------------------------------

    async def recipe_validate(self, params: RecipeValidateParams) -> JsonValue:
        return recipe_report(params.recipe, self._limits, self._workspace)

    async def plan_preview(self, params: PlanPreviewParams) -> JsonValue:
        # A long tail is a few hundred thousand samples: keep that off the event loop.
        return await asyncio.to_thread(preview, self._model, params.recipe,
                                       points=params.points, tail_s=params.tail_s)
