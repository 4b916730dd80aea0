"""Learning across trials in the run engine: the campaigns with `policy.learn`.

A learning campaign is queued as its trial budget (`learn.trials` items), each holding the plan
the daemon made on its model at `queue.add`. After each finished trial, the measured η on the
prediction's window (kept in the result row under `WINDOW_KEY`) goes to the campaign's
`plans.ilc.LearningLoop`. Whether the loop stops is decided at once, before the next trial is
claimed; if it goes on, the re-plan runs in a worker thread while the engine claims the next
trial and the liquid settles, and that trial waits for it before it moves (`prepare`). The new
recipe is checked against the limits and the workspace exactly as `queue.add` checks a recipe,
then kept in the journal with the iteration's row, in one transaction (`Journal.record_iteration`).

The journal is the source of truth: the loop of a campaign is rebuilt from its iteration rows
and results whenever it is not in memory, and a trial that finished before a restart without its
iteration recorded is decided before the campaign's next trial runs (`prepare`), so a restart
neither loses nor repeats one.
"""

from __future__ import annotations

import asyncio
import json
import math
from dataclasses import dataclass

import numpy as np
import structlog
from numpy.typing import NDArray
from pydantic import JsonValue, ValidationError

from labd.journal import AsyncJournal, Journal
from labd.journal.records import ClaimedItem, LearnIteration, LearnIterationRow, TrialResult
from labd.journal.store import learn_rows
from labd.scheduler.placement import Workspace
from plans.ilc import IterationRecord, LearningLoop
from plans.learnspec import LearnSpec
from plans.models import MSDModel
from plans.recipe import Limits, Recipe

log = structlog.get_logger("labd.learning")

WINDOW_KEY = "learn_eta_m"
"""The result row's `details` key holding the measured η (m, None where no trusted frame) on the
prediction's grid over the motion and the settle window, as measured (a mirrored run's η has the
opposite sign to its recipe's): what the loop learns from."""

PEAK_KEY = "learn_peak_m"
"""The result row's `details` key holding the largest |η| (m) of the trusted frames inside the
window: the frames' own, since η follows the static tilt of the acceleration within a millisecond
and the window, resampled on the 4 ms grid, cuts those sharp corners (by 0.1–0.2 mm here)."""

GAP_PERIODS = 1.5
"""Two trusted frames further apart than this many frame periods leave a hole between them."""


class LearningError(Exception):
    """The learning loop could not give the next trial a recipe; the campaign pauses with it."""


class LearningStoppedError(Exception):
    """The loop ended on a trial decided late (after a restart): the claimed trial was removed."""


def measured_window(grid_ns: NDArray[np.int64], times_ns: NDArray[np.int64],
                    eta_m: NDArray[np.float64]) -> list[JsonValue]:
    """The trusted frames' η (m) interpolated on `grid_ns` (the prediction's times, host
    monotonic ns) between consecutive frames at most `GAP_PERIODS` frame periods apart; None
    across a hole (dropped or refused frames) and outside the frames' span."""
    if times_ns.size < 2:
        return [None] * grid_ns.size
    t = (times_ns - grid_ns[0]) / 1e9
    grid = (grid_ns - grid_ns[0]) / 1e9
    values = np.interp(grid, t, eta_m)
    period = float(np.median(np.diff(t)))
    after = np.clip(np.searchsorted(t, grid), 1, t.size - 1)
    spans_hole = (t[after] - t[after - 1]) > GAP_PERIODS * period
    outside = (grid < t[0]) | (grid > t[-1])
    return [None if unmeasured else float(v)
            for v, unmeasured in zip(values, spans_hole | outside, strict=True)]


def learning_measurement(grid_ns: NDArray[np.int64], times_ns: NDArray[np.int64],
                         eta_m: NDArray[np.float64]) -> dict[str, JsonValue]:
    """What a learning campaign's trial keeps in its result's details for the loop: the window
    (`WINDOW_KEY`, see `measured_window`) and the frames' peak inside it (`PEAK_KEY`)."""
    inside = (times_ns >= grid_ns[0]) & (times_ns <= grid_ns[-1])
    peak = float(np.max(np.abs(eta_m[inside]))) if inside.any() else None
    return {WINDOW_KEY: measured_window(grid_ns, times_ns, eta_m), PEAK_KEY: peak}


def window_of(result: TrialResult) -> NDArray[np.float64] | None:
    """The result's measured window in its recipe's own direction: a mirrored run (the arm
    shuttling back) moved the other way, so its η had the opposite sign."""
    window = result.details.get(WINDOW_KEY)
    if not isinstance(window, list):
        return None
    sign = -1.0 if _mirrored(result) else 1.0
    return sign * np.array([math.nan if v is None else v for v in window], dtype=np.float64)


def _mirrored(result: TrialResult) -> bool:
    return bool(result.details.get("mirrored"))


def _peak_of(result: TrialResult) -> float | None:
    peak = result.details.get(PEAK_KEY)
    return float(peak) if isinstance(peak, int | float) else None


def first_plan(spec: LearnSpec, model: MSDModel, limits: Limits, name: str) -> Recipe:
    """The learning campaign's first trial, planned on the station's model (slow: run it in a
    worker thread). Raises `plans.ocp.errors.PlanningError` when no motion meets the spec."""
    return LearningLoop(spec, model, limits, name=name).first_plan()


@dataclass
class _Session:
    """One campaign's loop, and the re-plan in flight for its next trial."""

    campaign_id: int
    loop: LearningLoop
    pending: asyncio.Task[Recipe] | None = None


@dataclass(frozen=True)
class _Observation:
    result_id: int
    window: NDArray[np.float64]
    peak_m: float | None
    mirrored: bool


class Learning:
    """The learning loops of the queued campaigns with `policy.learn`, driven by the engine."""

    def __init__(self, journal: AsyncJournal, model: MSDModel, limits: Limits,
                 workspace: Workspace) -> None:
        self._journal = journal
        self._model = model
        self._limits = limits
        self._workspace = workspace
        self._sessions: dict[int, _Session] = {}

    async def prepare(self, item: ClaimedItem) -> asyncio.Future[Recipe] | None:
        """Before claimed `item` of a learning campaign runs: the re-plan it must wait for (None
        when the journal's recipe is already current). A loop not in memory (after a restart or a
        failed re-plan) is rebuilt from the journal first, deciding any trial it finished
        undecided; if that ends the loop, the journal has removed `item` and this raises
        LearningStoppedError."""
        session = self._sessions.get(item.campaign_id)
        if session is None:
            assert item.policy.learn is not None
            session = await self._catch_up(item.campaign_id, item.campaign, item.policy.learn)
        return session.pending

    async def after_trial(self, item: ClaimedItem) -> None:
        """Take the finished trial of a learning campaign (its result already in the journal) to
        its loop: stop (recorded now) or re-plan (in a worker thread; see `prepare`)."""
        spec = item.policy.learn
        assert spec is not None
        detail = await self._journal.run(Journal.item, item.item_id)
        result = detail.results[-1] if detail.results else None
        if result is None or result.status != "done":
            return  # a failed or aborted trial taught nothing; its retry runs the same plan
        window = window_of(result)
        if window is None:
            raise LearningError(f"trial {item.item_id} finished without a measured η window "
                                "(camera silent?): the loop cannot learn from it")
        session = self._sessions.get(item.campaign_id)
        if session is None:
            await self._catch_up(item.campaign_id, item.campaign, spec)
            return
        if session.pending is not None:
            await asyncio.gather(session.pending, return_exceptions=True)
            if self._sessions.get(item.campaign_id) is not session:  # that re-plan failed
                await self._catch_up(item.campaign_id, item.campaign, spec)
                return
        await self._decide(session, _Observation(result.id, window, _peak_of(result),
                                                 _mirrored(result)))

    async def _catch_up(self, campaign_id: int, name: str, spec: LearnSpec) -> _Session:
        """Rebuild the loop from the journal and decide every finished trial it has not, in
        order, waiting for each re-plan."""
        session, undecided = await self._rebuild(campaign_id, name, spec)
        for observation in undecided:
            if self._sessions.get(campaign_id) is not session:
                break  # stopped: a later result (a retry of a removed trial) teaches nothing
            await self._decide(session, observation)
            if session.pending is not None:
                await session.pending
                session.pending = None
        if self._sessions.get(campaign_id) is not session:
            raise LearningStoppedError(f"campaign {name!r} stopped learning")
        log.info("learn.rebuilt", campaign=name, iterations=len(session.loop.records),
                 decided=len(undecided))
        return session

    async def _decide(self, session: _Session, observation: _Observation) -> None:
        loop = session.loop
        ran, limit = loop.recipe, loop.planned_limit
        assessment = loop.assess(observation.window, observation.peak_m)
        if assessment.stop is not None:
            step = loop.observe(observation.window, observation.peak_m)  # plans nothing
            await self._keep(session, observation, ran, step.record, None, step.reason)
            self._sessions.pop(session.campaign_id, None)
            log.info("learn.stopped", campaign_id=session.campaign_id, reason=step.reason,
                     iterations=len(loop.records))
            return
        session.pending = asyncio.create_task(
            self._replan(session, observation, ran, limit), name="learn.replan")

    async def _replan(self, session: _Session, observation: _Observation, ran: Recipe,
                      limit: float) -> Recipe:
        try:
            step = await asyncio.to_thread(session.loop.observe, observation.window,
                                           observation.peak_m, observation.mirrored)
            assert step.next_recipe is not None
            recipe = self._checked(step.next_recipe)
            await self._keep(session, observation, ran, step.record, recipe, None)
        except Exception as exc:
            # The loop in memory may be half-way through the step: drop it, and the journal
            # (which kept nothing of this step) rebuilds it before the campaign's next trial.
            self._sessions.pop(session.campaign_id, None)
            if isinstance(exc, LearningError):
                raise
            raise LearningError(f"re-planning after learning iteration "
                                f"{len(session.loop.records)} failed: {exc!r}") from exc
        log.info("learn.replanned", campaign_id=session.campaign_id,
                 iteration=step.record.index, action=step.record.action,
                 duration_s=recipe.duration, planned_limit_m=session.loop.planned_limit,
                 from_limit_m=limit)
        return recipe

    def _checked(self, recipe: Recipe) -> Recipe:
        """The re-planned recipe, checked as `queue.add` checks one: the limits through the
        recipe's own validation, then the workspace."""
        try:
            checked = Recipe.model_validate_json(recipe.to_json(),
                                                 context={"limits": self._limits})
        except ValidationError as exc:
            raise LearningError(f"the re-planned recipe {recipe.name!r} fails the limits: "
                                f"{exc.errors()[0]['msg']}") from None
        if (misfit := self._workspace.misfit(checked)) is not None:
            raise LearningError(f"the re-planned recipe {recipe.name!r} does not fit the "
                                f"workspace: {misfit}")
        return checked

    async def _keep(self, session: _Session, observation: _Observation, ran: Recipe,
                    record: IterationRecord, next_recipe: Recipe | None,
                    stop_reason: str | None) -> LearnIterationRow:
        iteration = LearnIteration(
            iteration=record.index, result_id=observation.result_id,
            planned_limit_m=record.planned_limit_m, duration_s=record.duration_s,
            predicted_peak_m=record.predicted_peak_m, measured_peak_m=record.measured_peak_m,
            measured_residual_m=record.measured_residual_m, measured_cost=record.measured_cost,
            in_band=record.in_band, action=record.action,
            next_limit_m=None if next_recipe is None else session.loop.planned_limit)
        return await self._journal.run(Journal.record_iteration, session.campaign_id,
                                       iteration, ran, next_recipe, stop_reason)

    async def _rebuild(self, campaign_id: int, name: str,
                       spec: LearnSpec) -> tuple[_Session, list[_Observation]]:
        """The campaign's loop as its journal rows leave it, and the finished trials it has not
        decided on yet (oldest first)."""
        rows, recipes, current, results = await self._journal.run(_learning_state, campaign_id)
        loop = LearningLoop(spec, self._model, self._limits, name=name)
        observations = {o.result_id: o for o in results}
        for row in rows:
            loop.adopt(recipes[row.recipe_sha256], row.planned_limit_m)
            following = recipes.get(row.next_recipe_sha256 or "")
            seen = observations[row.result_id]
            loop.replay(seen.window, row.action, following, row.next_limit_m, seen.peak_m,
                        seen.mirrored)
        if not rows:
            loop.adopt(current)
        decided = {row.result_id for row in rows}
        undecided = [o for o in results if o.result_id not in decided]
        session = _Session(campaign_id, loop)
        self._sessions[campaign_id] = session
        return session, undecided


def _learning_state(journal: Journal, campaign_id: int) -> tuple[
        list[LearnIterationRow], dict[str, Recipe], Recipe, list[_Observation]]:
    """A learning campaign's journal rows in one snapshot: its iterations, the recipes they name
    by sha256, the recipe its next trial holds, and what each finished trial measured, in the
    order they were recorded."""
    with journal.snapshot() as conn:
        rows = learn_rows(conn, campaign_id)
        wanted = {row.recipe_sha256 for row in rows} | {
            row.next_recipe_sha256 for row in rows if row.next_recipe_sha256}
        recipes = {sha: Recipe.model_validate_json(conn.execute(
            "SELECT body FROM recipes WHERE sha256 = ?", (sha,)).fetchone()[0]) for sha in wanted}
        current_body = conn.execute(
            "SELECT r.body FROM items i JOIN recipes r ON r.id = i.recipe_id WHERE "
            "i.campaign_id = ? ORDER BY CASE WHEN i.state IN ('queued', 'running') THEN 0 "
            "ELSE 1 END, i.trial_index LIMIT 1", (campaign_id,)).fetchone()[0]
        results = conn.execute(
            "SELECT r.id, r.row FROM results r JOIN items i ON i.id = r.item_id WHERE "
            "i.campaign_id = ? AND r.status = 'done' ORDER BY r.id", (campaign_id,)).fetchall()
    observations = []
    for result_id, body in results:
        result = TrialResult.model_validate(json.loads(body))
        window = window_of(result)
        if window is not None and np.isfinite(window).any():
            observations.append(_Observation(result_id, window, _peak_of(result),
                                             _mirrored(result)))
    return rows, recipes, Recipe.model_validate_json(current_body), observations
