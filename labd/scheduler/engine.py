"""The run engine: takes queue items one after another and runs them, under the API's control.

States: `idle` (not taking items), `running`, `pausing` (pause after the current trial),
`paused`, `stopping` (idle after the current trial). A fault during a trial pauses the engine
and the trial's campaign with the reason, instead of ploughing on; `resume` resets the
controller's error and carries on. This is the `RunControl` the API drives.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from typing import Any, Literal

import structlog
from pydantic import JsonValue

from drivers.kawasaki.faults import KawasakiError
from labd.control import RunStateError
from labd.journal import AsyncJournal, ConflictError, Journal
from labd.journal.records import ClaimedItem, TrialResult
from labd.scheduler.disk import DiskError
from labd.scheduler.learning import Learning, LearningError, LearningStoppedError
from labd.scheduler.trial import Publish, TrialContext, TrialOutcome, TrialRunner

log = structlog.get_logger("labd.engine")

EngineState = Literal["idle", "running", "pausing", "paused", "stopping"]

IDLE_POLL_S = 0.2
"""How often an idle queue is looked at again; `queue.add` wakes the engine at once
(`wake()`), so the poll only catches changes made behind the API's back."""


class RunEngine:
    """Runs the queue; implements `labd.control.RunControl`."""

    def __init__(self, journal: AsyncJournal, ctx: TrialContext, publish: Publish, *,
                 on_campaign_end: Callable[[int, str], None] | None = None) -> None:
        self._journal = journal
        self._learning = Learning(journal, ctx.model, ctx.limits, ctx.workspace)
        self._ctx = ctx
        self._publish = publish
        self._on_campaign_end = on_campaign_end
        self.state: EngineState = "idle"
        self.reason: str | None = None
        self._runner: TrialRunner | None = None
        self._wake = asyncio.Event()
        self.trials_run = 0
        self.last_result: dict[str, Any] | None = None

    # -- RunControl ------------------------------------------------------------------------

    async def status(self) -> dict[str, JsonValue]:
        runner = self._runner
        current = None if runner is None else {
            "item_id": runner.item.item_id, "campaign": runner.item.campaign,
            "recipe": runner.item.recipe.name, "attempt": runner.item.attempt}
        return {"state": self.state, "reason": self.reason, "current": current,
                "trials_run": self.trials_run, "last": self.last_result}

    async def start(self) -> None:
        if self.state == "paused":
            raise RunStateError(f"the run is paused ({self.reason}); use run.resume")
        self._set("running", None)

    async def stop_after_current(self) -> None:
        if self.state in ("idle", "paused"):
            self._set("idle", "stopped")
        else:
            self._set("stopping" if self._runner is not None else "idle", "stop requested")

    async def pause(self, immediate: bool) -> None:
        if self.state in ("idle", "paused"):
            raise RunStateError(f"nothing to pause: the run is {self.state}")
        if immediate and self._runner is not None:
            self._runner.abort("paused immediately by operator", requeue=True)
            self._set("paused", "paused by operator")
        elif self._runner is not None:
            self._set("pausing", "pause after the current trial")
        else:
            self._set("paused", "paused by operator")

    async def resume(self) -> None:
        if self.state not in ("paused", "pausing"):
            raise RunStateError(f"nothing to resume: the run is {self.state}")
        if self.state == "paused":
            try:
                await self._reset_robot()
            except KawasakiError as exc:
                raise RunStateError(
                    f"cannot resume, the controller refuses a reset: {exc}") from exc
            for campaign in await self._journal.run(Journal.campaigns, ["paused"]):
                await self._journal.run(Journal.set_campaign_state, campaign.id, "queued",
                                        "resumed")
        self._set("running", None)

    async def _reset_robot(self) -> None:
        """Clear the controller's error; after a lost link, connect again first."""
        robot = self._ctx.robot
        try:
            await robot.reset()
        except KawasakiError as exc:
            log.warning("robot.reconnect", reason=str(exc))
            await robot.close()
            await robot.connect()
            await robot.reset()

    async def abort(self) -> None:
        if self._runner is None:
            raise RunStateError("no trial is running")
        self._runner.abort("aborted by operator", requeue=False)
        self._set("paused", "aborted by operator")

    # -- the loop ----------------------------------------------------------------------------

    def wake(self) -> None:
        """Look at the queue now (called when items are added)."""
        self._wake.set()

    async def run_forever(self) -> None:
        while True:
            # Cleared before the queue is looked at, not before the wait: a queue.add that lands
            # while claim_next finds nothing still ends the wait that follows.
            self._wake.clear()
            if self.state != "running":
                await self._sleep()
                continue
            item = await self._journal.run(Journal.claim_next)
            if item is None:
                await self._sleep()
                continue
            if await self._disk_is_short(item):
                continue
            try:
                revision = await self._learning.prepare(item) if item.policy.learn else None
            except LearningStoppedError:
                continue  # the journal removed the item as the loop ended
            except LearningError as exc:
                await self._hold_learning(item, str(exc))
                continue
            self._runner = TrialRunner(self._ctx, item, revision=revision)
            with structlog.contextvars.bound_contextvars(
                    trial_id=item.item_id, campaign=item.campaign, recipe=item.recipe.name):
                log.info("trial.start", attempt=item.attempt)
                # The runner stays current until its result is in the journal: shutdown waits
                # for that, so a SIGTERM never exits between a trial's end and its record.
                try:
                    outcome = await self._run_trial(self._runner)
                    await self._conclude(item.item_id, item.campaign_id, outcome)
                finally:
                    self._runner = None
                if item.policy.learn is not None:
                    await self._learn_from(item)
                log.info("trial.end", status=outcome.result.status, error=outcome.result.error,
                         peak_measured_m=outcome.result.peak_eta_measured_m,
                         peak_predicted_m=outcome.result.peak_eta_predicted_m)
            if outcome.result.status == "failed" and outcome.fault is None and outcome.retry:
                await asyncio.sleep(item.policy.retry.backoff_s)

    async def _run_trial(self, runner: TrialRunner) -> TrialOutcome:
        """The runner's outcome; anything it raises fails this trial, never the daemon."""
        started = time.time()
        try:
            return await runner.run()
        except Exception as exc:
            log.exception("trial.crashed")
            for future in self._ctx.recorder.abort_all(f"the trial crashed: {exc!r}"[:500]):
                with contextlib.suppress(Exception):
                    await asyncio.wrap_future(future)
            # An unexpected error may say the station is in a state nobody planned for: pause
            # so that a person looks before the next trial moves the arm.
            reason = f"internal error ({type(exc).__name__}) in the trial; see the labd log"
            return TrialOutcome(
                TrialResult(status="failed", started_at=started, finished_at=time.time(),
                            error=reason), fault=RuntimeError(reason))

    async def _learn_from(self, item: ClaimedItem) -> None:
        """Give the finished trial to its campaign's learning loop; a loop that cannot go on
        pauses the campaign with the reason."""
        try:
            await self._learning.after_trial(item)
        except LearningError as exc:
            log.warning("campaign.paused", reason=str(exc))
            with contextlib.suppress(ConflictError):  # the campaign has ended meanwhile
                await self._journal.run(Journal.set_campaign_state, item.campaign_id, "paused",
                                        str(exc))

    async def _hold_learning(self, item: ClaimedItem, reason: str) -> None:
        """Put a claimed trial back unstarted and pause its campaign: its loop has no plan."""
        await self._journal.run(Journal.release, item.item_id, reason)
        log.warning("campaign.paused", reason=reason)
        await self._journal.run(Journal.set_campaign_state, item.campaign_id, "paused", reason)

    async def _disk_is_short(self, item: ClaimedItem) -> bool:
        """If the claimed trial's file would not fit on the data disk, put it back unstarted
        and pause the run with reason "disk: …"."""
        budget = self._ctx.disk
        if budget is None:
            return False
        try:
            reason = await asyncio.to_thread(budget.shortfall, item.recipe)
        except OSError as exc:  # the data folder is gone or unreadable: nowhere to record
            reason = f"disk: cannot read the free space of {budget.data_dir}: {exc}"
        if reason is None:
            return False
        await self._journal.run(Journal.release, item.item_id, reason)
        log.warning("campaign.paused", reason=reason)
        for campaign in await self._journal.run(Journal.campaigns, ["queued", "running"]):
            await self._journal.run(Journal.set_campaign_state, campaign.id, "paused", reason)
        self._set("paused", reason)
        return True

    async def shutdown(self, reason: str) -> None:
        """Abort the current trial (requeued) and wait until it has been concluded."""
        self._set("idle", reason)
        runner = self._runner
        if runner is not None:
            runner.abort(reason, requeue=True)
            while self._runner is not None:
                await asyncio.sleep(0.02)

    async def _conclude(self, item_id: int, campaign_id: int, outcome: TrialOutcome) -> None:
        self.trials_run += 1
        self.last_result = outcome.result.model_dump(mode="json", exclude={"details"})
        await self._journal.run(Journal.finish, item_id, outcome.result, requeue=outcome.requeue,
                                retry=outcome.retry)
        if self._on_campaign_end is not None:
            campaign = await self._journal.run(Journal.campaign, campaign_id)
            if campaign.state == "done":
                self._on_campaign_end(campaign_id, campaign.name)
        if outcome.fault is not None:
            reason = (str(outcome.fault) if isinstance(outcome.fault, DiskError)
                      else f"trial {item_id} faulted: {outcome.fault}")
            log.warning("campaign.paused", reason=reason)
            await self._journal.run(Journal.set_campaign_state, campaign_id, "paused", reason)
            self._set("paused", reason)
        elif self.state == "pausing":
            self._set("paused", "paused after the trial, as asked")
        elif self.state == "stopping":
            self._set("idle", "stopped after the trial, as asked")

    async def _sleep(self) -> None:
        # asyncio.timeout, not wait_for: on 3.11 wait_for can swallow a cancellation that
        # arrives as the event is set (as shutdown does), and the loop would never end.
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(IDLE_POLL_S):
                await self._wake.wait()

    def _set(self, state: EngineState, reason: str | None) -> None:
        changed = (state, reason) != (self.state, self.reason)
        self.state, self.reason = state, reason
        self._wake.set()
        if changed:
            self._publish("state", {"state": state, "reason": reason})
