"""The journal: campaigns, queue items, trial results and history in one SQLite file.

Every public method is one short transaction. A method that returns has committed (and, with
`synchronous=FULL`, fsync'd) its change; a method that raises has changed nothing. Every change
appends a history entry in the same transaction, so the history is exactly the sequence of
acknowledged changes.

Queue order is the `position` column among the `queued` items, smallest first. Only one item is
`running` at a time (there is one robot). A retried or interrupted item goes back to the front,
so a campaign keeps its order.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from pydantic import JsonValue, ValidationError

from labd.journal.records import (
    ACTIVE_ITEM_STATES,
    CAMPAIGN_TRANSITIONS,
    RUNNABLE_CAMPAIGN_STATES,
    AddResult,
    CampaignRow,
    CampaignState,
    ClaimedItem,
    ConflictError,
    HistoryEntry,
    HistoryPage,
    InvalidInputError,
    ItemDetail,
    ItemRow,
    ItemState,
    LearnIteration,
    LearnIterationRow,
    NotFoundError,
    RecoveredItem,
    ResultRow,
    TrialResult,
)
from labd.journal.schema import DB_NAME, TABLES, connect
from plans.campaign import Campaign, CampaignPolicy
from plans.recipe import DEFAULT_LIMITS, Limits, Recipe

MAX_ITEMS_PER_ADD = 100_000
"""Most queue items one submission may create (recipes × campaign repeat)."""

MAX_PAGE = 10_000
"""Most rows one listing returns."""

ADHOC_CAMPAIGN = "adhoc"
"""The campaign name given to recipes submitted without one."""

INTERRUPTED_ERROR = "labd stopped while this trial was running (crash, kill or power loss)"

_ITEM_COLUMNS = """
    i.id, i.campaign_id, c.name, i.trial_index, r.name, r.duration_s, r.n_samples, i.state,
    ranked.rank, i.attempts, i.last_error, i.created_at, i.updated_at, i.started_at,
    i.finished_at
"""
_ITEM_FROM = """
    FROM items i
    JOIN campaigns c ON c.id = i.campaign_id
    JOIN recipes r ON r.id = i.recipe_id
    LEFT JOIN (SELECT id, ROW_NUMBER() OVER (ORDER BY position, id) - 1 AS rank
               FROM items WHERE state = 'queued') ranked ON ranked.id = i.id
"""
_ITEM_ORDER = """
    ORDER BY CASE i.state WHEN 'running' THEN 0 WHEN 'queued' THEN 1 ELSE 2 END,
             CASE WHEN i.state = 'queued' THEN i.position END, i.id
"""
_RESULT_COLUMNS = "id, item_id, attempt, recorded_at, row"


def _json(value: Any) -> str:
    return json.dumps(value, allow_nan=False, separators=(",", ":"), ensure_ascii=False)


def _placeholders(values: Sequence[object]) -> str:
    return ",".join("?" * len(values))


class Journal:
    """The queue journal at `path` (use `Journal.in_state_dir` for `<state_dir>/labd.db`).

    `limits` re-validates a stored recipe when it is claimed, so a recipe queued under looser
    limits cannot reach the robot after the limits were tightened. `read_only=True` opens the file
    for inspection while a daemon writes it (every mutating method then raises).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        limits: Limits = DEFAULT_LIMITS,
        read_only: bool = False,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.path = Path(path)
        self.limits = limits
        self._clock = clock
        self._lock = threading.RLock()
        self._conn = connect(self.path, read_only=read_only)

    @classmethod
    def in_state_dir(cls, state_dir: str | Path, **kwargs: Any) -> Journal:
        return cls(Path(state_dir) / DB_NAME, **kwargs)

    def close(self) -> None:
        with self._lock:
            self._conn.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- transactions ---------------------------------------------------------------------------

    @contextmanager
    def _transaction(self, begin: str) -> Iterator[sqlite3.Connection]:
        with self._lock:
            self._conn.execute(begin)
            try:
                yield self._conn
                self._conn.execute("COMMIT")
            except BaseException:
                if self._conn.in_transaction:
                    self._conn.execute("ROLLBACK")
                raise

    def _write(self) -> Any:
        # IMMEDIATE takes the write lock up front, so a read-then-write never meets SQLITE_BUSY.
        return self._transaction("BEGIN IMMEDIATE")

    def _read(self) -> Any:
        # One snapshot for the several SELECTs of a view, also for a reader in another process.
        return self._transaction("BEGIN DEFERRED")

    def snapshot(self) -> Any:
        """A read transaction on the connection, for views kept outside this class
        (`labd.journal.results`): `with journal.snapshot() as conn: conn.execute(…)`."""
        return self._read()

    def _log(self, conn: sqlite3.Connection, event: str, message: str, *,
             campaign_id: int | None = None, item_id: int | None = None,
             data: dict[str, JsonValue] | None = None) -> None:
        conn.execute(
            "INSERT INTO history (at, event, campaign_id, item_id, message, data) "
            "VALUES (?, ?, ?, ?, ?, ?)",
            (self._clock(), event, campaign_id, item_id, message, _json(data or {})))

    # -- submission -----------------------------------------------------------------------------

    def add_recipe(self, recipe: Recipe, *, name: str = ADHOC_CAMPAIGN,
                   policy: CampaignPolicy | None = None) -> AddResult:
        """Queue one recipe as a one-trial campaign called `name`."""
        return self.add_recipes([recipe], name=name, policy=policy)

    def add_recipes(self, recipes: Sequence[Recipe], *, name: str = ADHOC_CAMPAIGN,
                    policy: CampaignPolicy | None = None) -> AddResult:
        """Queue recipes, in order, as one campaign called `name` (`policy.repeat` is applied)."""
        policy = policy or CampaignPolicy()
        campaign = Campaign(name=name, policy=policy, recipes=list(recipes))
        return self.add_campaign(campaign)

    def add_campaign(self, campaign: Campaign) -> AddResult:
        """Queue every trial of `campaign` at the back of the queue, all or nothing."""
        n_items = campaign.n_trials
        if campaign.policy.learn is not None and not campaign.recipes:
            raise InvalidInputError(f"campaign {campaign.name!r} learns across trials but has no "
                                    "first plan: queue it through queue.add, which plans it")
        if n_items > MAX_ITEMS_PER_ADD:
            raise InvalidInputError(
                f"campaign {campaign.name!r} has {len(campaign.recipes)} recipes × repeat "
                f"{campaign.policy.repeat} = {n_items} trials, more than {MAX_ITEMS_PER_ADD}")
        now = self._clock()
        with self._write() as conn:
            campaign_id = conn.execute(
                "INSERT INTO campaigns (name, policy, state, created_at, updated_at) "
                "VALUES (?, ?, 'queued', ?, ?)",
                (campaign.name, campaign.policy.model_dump_json(), now, now)).lastrowid
            assert campaign_id is not None
            recipe_ids = [self._store_recipe(conn, recipe) for recipe in campaign.recipes]
            start = conn.execute(
                "SELECT COALESCE(MAX(position) + 1, 0) FROM items WHERE state = 'queued'"
            ).fetchone()[0]
            item_ids = []
            for index in range(n_items):
                item_ids.append(conn.execute(
                    "INSERT INTO items (campaign_id, trial_index, recipe_id, position, state, "
                    "created_at, updated_at) VALUES (?, ?, ?, ?, 'queued', ?, ?)",
                    (campaign_id, index, recipe_ids[index % len(recipe_ids)], start + index,
                     now, now)).lastrowid)
            self._log(conn, "campaign.added",
                      f"campaign {campaign.name!r} queued with {n_items} trials",
                      campaign_id=campaign_id,
                      data={"items": n_items, "recipes": [r.name for r in campaign.recipes]})
        return AddResult(campaign_id=campaign_id, item_ids=item_ids)

    @staticmethod
    def _store_recipe(conn: sqlite3.Connection, recipe: Recipe) -> int:
        # Recipes are stored once by content, so a campaign repeated 1000 times stays small.
        body = recipe.to_json()
        digest = hashlib.sha256(body.encode()).hexdigest()
        conn.execute(
            "INSERT OR IGNORE INTO recipes (sha256, name, duration_s, n_samples, body) "
            "VALUES (?, ?, ?, ?, ?)",
            (digest, recipe.name, recipe.duration, recipe.n_samples, body))
        return conn.execute("SELECT id FROM recipes WHERE sha256 = ?", (digest,)).fetchone()[0]

    # -- views ----------------------------------------------------------------------------------

    def items(self, states: Iterable[ItemState] | None = ACTIVE_ITEM_STATES, *,
              campaign_id: int | None = None, limit: int = 1000, offset: int = 0) -> list[ItemRow]:
        """Queue items in run order (running, then queued, then finished by id).

        `states=None` lists every state; the default lists what is still to run."""
        _check_page(limit, offset)
        where, args = [], []
        if states is not None:
            wanted = list(states)
            where.append(f"i.state IN ({_placeholders(wanted)})")
            args.extend(wanted)
        if campaign_id is not None:
            where.append("i.campaign_id = ?")
            args.append(campaign_id)
        sql = (f"SELECT {_ITEM_COLUMNS} {_ITEM_FROM} "
               f"{'WHERE ' + ' AND '.join(where) if where else ''} {_ITEM_ORDER} LIMIT ? OFFSET ?")
        with self._read() as conn:
            return [_item_row(row) for row in conn.execute(sql, [*args, limit, offset])]

    def item(self, item_id: int, *, include_recipe: bool = False) -> ItemDetail:
        """One item with its campaign, every result row, and optionally its recipe JSON."""
        with self._read() as conn:
            item = self._item(conn, item_id)
            results = [_result_row(row) for row in conn.execute(
                f"SELECT {_RESULT_COLUMNS} FROM results WHERE item_id = ? ORDER BY id",
                (item_id,))]
            recipe = None
            if include_recipe:
                body = conn.execute(
                    "SELECT r.body FROM items i JOIN recipes r ON r.id = i.recipe_id "
                    "WHERE i.id = ?", (item_id,)).fetchone()[0]
                recipe = json.loads(body)
            return ItemDetail(item=item, campaign=self._campaign(conn, item.campaign_id),
                              results=results, recipe=recipe)

    def campaign(self, campaign_id: int) -> CampaignRow:
        with self._read() as conn:
            return self._campaign(conn, campaign_id)

    def campaigns(self, states: Iterable[CampaignState] | None = None) -> list[CampaignRow]:
        """Every campaign (or those in `states`), oldest first."""
        wanted = None if states is None else list(states)
        where = "" if wanted is None else f"WHERE state IN ({_placeholders(wanted)})"
        with self._read() as conn:
            ids = [row[0] for row in conn.execute(
                f"SELECT id FROM campaigns {where} ORDER BY id", wanted or ())]
            return [self._campaign(conn, campaign_id) for campaign_id in ids]

    def counts(self) -> dict[str, int]:
        """How many items are in each state."""
        with self._read() as conn:
            return dict(conn.execute("SELECT state, COUNT(*) FROM items GROUP BY state"))

    def history(self, *, limit: int = 100, before_id: int | None = None,
                campaign_id: int | None = None, item_id: int | None = None) -> HistoryPage:
        """History entries newest first, `limit` per page, optionally of one campaign or item."""
        _check_page(limit, 0)
        where, args = [], []
        for column, value in (("id <", before_id), ("campaign_id =", campaign_id),
                              ("item_id =", item_id)):
            if value is not None:
                where.append(f"{column} ?")
                args.append(value)
        sql = (f"SELECT id, at, event, campaign_id, item_id, message, data FROM history "
               f"{'WHERE ' + ' AND '.join(where) if where else ''} ORDER BY id DESC LIMIT ?")
        with self._read() as conn:
            rows = conn.execute(sql, [*args, limit + 1]).fetchall()
        entries = [HistoryEntry(id=r[0], at=r[1], event=r[2], campaign_id=r[3], item_id=r[4],
                                message=r[5], data=json.loads(r[6])) for r in rows[:limit]]
        more = len(rows) > limit
        return HistoryPage(entries=entries, next_before_id=entries[-1].id if more else None)

    def dump(self) -> dict[str, list[tuple[Any, ...]]]:
        """Every row of every table, for comparing the whole state before and after something."""
        with self._read() as conn:
            dump = {table: [tuple(row) for row in
                            conn.execute(f"SELECT * FROM {table} ORDER BY rowid")]
                    for table in TABLES}
            dump["user_version"] = [tuple(conn.execute("PRAGMA user_version").fetchone())]
        return dump

    # -- queue edits ----------------------------------------------------------------------------

    def remove(self, item_id: int) -> ItemRow:
        """Take a queued item out of the queue (it stays in the journal as `removed`)."""
        with self._write() as conn:
            item = self._item(conn, item_id)
            if item.state != "queued":
                hint = "; abort the run instead" if item.state == "running" else ""
                raise ConflictError(f"item {item_id} is {item.state}, only a queued item can be "
                                    f"removed{hint}")
            self._set_item_state(conn, item_id, "removed")
            self._log(conn, "item.removed", f"item {item_id} ({item.recipe_name}) removed",
                      campaign_id=item.campaign_id, item_id=item_id)
            self._settle_campaign(conn, item.campaign_id)
            return self._item(conn, item_id)

    def move(self, item_id: int, position: int) -> ItemRow:
        """Put a queued item at `position` (0 = next to run) among the queued items; a position
        past the end puts it last."""
        if position < 0:
            raise InvalidInputError(f"position = {position} must be ≥ 0")
        with self._write() as conn:
            item = self._item(conn, item_id)
            if item.state != "queued":
                raise ConflictError(
                    f"item {item_id} is {item.state}, only a queued item can be moved")
            order = [row[0] for row in conn.execute(
                "SELECT id FROM items WHERE state = 'queued' ORDER BY position, id")]
            order.remove(item_id)
            order.insert(min(position, len(order)), item_id)
            conn.executemany("UPDATE items SET position = ? WHERE id = ?",
                             [(rank, queued_id) for rank, queued_id in enumerate(order)])
            self._log(conn, "item.moved", f"item {item_id} moved from position "
                      f"{item.position} to {order.index(item_id)}",
                      campaign_id=item.campaign_id, item_id=item_id,
                      data={"from": item.position, "to": order.index(item_id)})
            return self._item(conn, item_id)

    def clear(self, campaign_id: int | None = None) -> int:
        """Remove every queued item (of one campaign, if given); returns how many."""
        with self._write() as conn:
            if campaign_id is not None:
                self._campaign(conn, campaign_id)
            where = "state = 'queued'" + ("" if campaign_id is None else " AND campaign_id = ?")
            args = () if campaign_id is None else (campaign_id,)
            rows = conn.execute(f"SELECT id, campaign_id FROM items WHERE {where}",
                                args).fetchall()
            now = self._clock()
            conn.execute(f"UPDATE items SET state = 'removed', updated_at = ? WHERE {where}",
                         (now, *args))
            self._log(conn, "queue.cleared", f"{len(rows)} queued items removed",
                      campaign_id=campaign_id, data={"items": [row[0] for row in rows]})
            for affected in sorted({row[1] for row in rows}):
                self._settle_campaign(conn, affected)
            return len(rows)

    # -- running --------------------------------------------------------------------------------

    def claim_next(self) -> ClaimedItem | None:
        """Mark the next runnable item `running` (attempts + 1) and return it, or None.

        Runnable: queued, in a campaign that is queued or running (not paused or stopped). A stored
        recipe that fails today's limits is marked `failed` with the reason and skipped."""
        with self._write() as conn:
            running = conn.execute("SELECT id FROM items WHERE state = 'running'").fetchone()
            if running:
                raise ConflictError(
                    f"item {running[0]} is still running; finish or recover it first")
            while True:
                row = self._next_runnable(conn)
                if row is None:
                    return None
                item_id, campaign_id, name, policy, campaign_state, index, attempts, body = row
                try:
                    recipe = Recipe.model_validate_json(body, context={"limits": self.limits})
                except ValidationError as exc:
                    self._reject_stored_recipe(conn, item_id, campaign_id, exc)
                    continue
                now = self._clock()
                conn.execute(
                    "UPDATE items SET state = 'running', attempts = attempts + 1, "
                    "started_at = ?, finished_at = NULL, updated_at = ? WHERE id = ?",
                    (now, now, item_id))
                if campaign_state == "queued":
                    self._change_campaign(conn, campaign_id, "queued", "running", None)
                self._log(conn, "trial.claimed", f"item {item_id} attempt {attempts + 1} "
                          f"({recipe.name}) is running", campaign_id=campaign_id,
                          item_id=item_id, data={"attempt": attempts + 1})
                return ClaimedItem(item_id=item_id, campaign_id=campaign_id, campaign=name,
                                   policy=CampaignPolicy.model_validate_json(policy),
                                   trial_index=index, attempt=attempts + 1, recipe=recipe)

    def release(self, item_id: int, reason: str) -> ItemRow:
        """Put a claimed item back, unstarted: queued at the front, its attempt not counted,
        no result recorded (the engine found no room for its file before anything moved)."""
        with self._write() as conn:
            item = self._item(conn, item_id)
            if item.state != "running":
                raise ConflictError(f"item {item_id} is {item.state}, not running")
            self._set_item_state(conn, item_id, "queued")
            conn.execute("UPDATE items SET attempts = attempts - 1, started_at = NULL "
                         "WHERE id = ?", (item_id,))
            self._log(conn, "trial.released", f"item {item_id} put back unstarted: {reason}",
                      campaign_id=item.campaign_id, item_id=item_id)
            return self._item(conn, item_id)

    @staticmethod
    def _next_runnable(conn: sqlite3.Connection) -> tuple[Any, ...] | None:
        row: tuple[Any, ...] | None = conn.execute(
            "SELECT i.id, i.campaign_id, c.name, c.policy, c.state, i.trial_index, "
            "i.attempts, r.body FROM items i "
            "JOIN campaigns c ON c.id = i.campaign_id "
            "JOIN recipes r ON r.id = i.recipe_id "
            f"WHERE i.state = 'queued' AND c.state IN "
            f"({_placeholders(RUNNABLE_CAMPAIGN_STATES)}) "
            "ORDER BY i.position, i.id LIMIT 1", RUNNABLE_CAMPAIGN_STATES).fetchone()
        return row

    def _reject_stored_recipe(self, conn: sqlite3.Connection, item_id: int, campaign_id: int,
                              exc: ValidationError) -> None:
        reason = f"recipe no longer passes the limits: {exc.errors()[0]['msg']}"
        self._set_item_state(conn, item_id, "failed", last_error=reason)
        self._log(conn, "item.rejected", f"item {item_id}: {reason}",
                  campaign_id=campaign_id, item_id=item_id)
        self._settle_campaign(conn, campaign_id)

    def finish(self, item_id: int, result: TrialResult, *, requeue: bool = False,
               retry: bool = True) -> ItemRow:
        """Record the running item's result and set its next state.

        `done` → done. `failed` → back to the front of the queue while its failed runs are fewer
        than the campaign's `retry.max_attempts` and `retry` (False: the failure would repeat),
        else failed. `aborted` → back to the front if `requeue` (an immediate pause), else
        aborted; an aborted run does not use up a retry."""
        if result.status == "interrupted":
            raise InvalidInputError("status 'interrupted' is recorded by recover(), not finish()")
        with self._write() as conn:
            item = self._item(conn, item_id)
            if item.state != "running":
                raise ConflictError(f"item {item_id} is {item.state}, not running")
            result_id = self._insert_result(conn, item_id, item.attempts, result)
            if result.status == "done":
                new_state: ItemState = "done"
            elif result.status == "failed":
                new_state = "queued" if retry and self._retry_left(conn, item) else "failed"
            else:
                new_state = "queued" if requeue else "aborted"
            self._set_item_state(conn, item_id, new_state, last_error=result.error)
            self._log(conn, f"trial.{result.status}",
                      f"item {item_id} attempt {item.attempts} {result.status}"
                      + (" and requeued" if new_state == "queued" else "")
                      + (f": {result.error}" if result.error else ""),
                      campaign_id=item.campaign_id, item_id=item_id,
                      data={"result_id": result_id, "state": new_state})
            self._settle_campaign(conn, item.campaign_id)
            return self._item(conn, item_id)

    def recover(self) -> list[RecoveredItem]:
        """At start-up: record every item left `running` as interrupted, and requeue it at the
        front while its failed runs are fewer than the policy's `max_attempts`."""
        recovered = []
        with self._write() as conn:
            ids = [row[0] for row in conn.execute("SELECT id FROM items WHERE state = 'running'")]
            for item_id in ids:
                item = self._item(conn, item_id)
                result = TrialResult(status="interrupted", started_at=item.started_at,
                                     error=INTERRUPTED_ERROR)
                result_id = self._insert_result(conn, item_id, item.attempts, result)
                requeued = self._retry_left(conn, item)
                self._set_item_state(conn, item_id, "queued" if requeued else "interrupted",
                                     last_error=INTERRUPTED_ERROR)
                self._log(conn, "trial.interrupted",
                          f"item {item_id} attempt {item.attempts} was interrupted"
                          + (" and is requeued" if requeued else ""),
                          campaign_id=item.campaign_id, item_id=item_id,
                          data={"result_id": result_id, "requeued": requeued})
                self._settle_campaign(conn, item.campaign_id)
                recovered.append(RecoveredItem(item_id=item_id, result_id=result_id,
                                               attempt=item.attempts, requeued=requeued))
        return recovered

    def record_iteration(self, campaign_id: int, iteration: LearnIteration, recipe: Recipe,
                         next_recipe: Recipe | None = None,
                         stop_reason: str | None = None) -> LearnIterationRow:
        """Keep one observed trial of a learning campaign, all or nothing: its row; with
        `next_recipe`, every trial of the campaign still to run (queued, or claimed and waiting for
        this plan) gets it; with `stop_reason`, the trials left are removed and the campaign is
        done. Iterations are numbered 1, 2, … in order: recording one twice is a ConflictError."""
        with self._write() as conn:
            self._campaign(conn, campaign_id)
            recorded = conn.execute("SELECT COUNT(*) FROM learn_iterations WHERE campaign_id = ?",
                                    (campaign_id,)).fetchone()[0]
            if iteration.iteration != recorded + 1:
                raise ConflictError(f"campaign {campaign_id} has {recorded} learning iterations; "
                                    f"iteration {iteration.iteration} cannot be recorded next")
            recipe_id = self._store_recipe(conn, recipe)
            next_id = None if next_recipe is None else self._store_recipe(conn, next_recipe)
            now = self._clock()
            row_id = conn.execute(
                "INSERT INTO learn_iterations (campaign_id, iteration, result_id, recipe_id, "
                "planned_limit_m, duration_s, predicted_peak_m, measured_peak_m, "
                "measured_residual_m, measured_cost, in_band, action, next_recipe_id, "
                "next_limit_m, recorded_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (campaign_id, iteration.iteration, iteration.result_id, recipe_id,
                 iteration.planned_limit_m, iteration.duration_s, iteration.predicted_peak_m,
                 iteration.measured_peak_m, iteration.measured_residual_m,
                 iteration.measured_cost, iteration.in_band, iteration.action, next_id,
                 iteration.next_limit_m, now)).lastrowid
            data: dict[str, JsonValue] = {"iteration": iteration.iteration,
                                          "measured_peak_m": iteration.measured_peak_m,
                                          "action": iteration.action}
            self._log(conn, "learn.iteration", f"campaign {campaign_id} learning iteration "
                      f"{iteration.iteration}: {iteration.action}", campaign_id=campaign_id,
                      data=data)
            if next_id is not None:
                conn.execute("UPDATE items SET recipe_id = ?, updated_at = ? WHERE "
                             "campaign_id = ? AND state IN ('queued', 'running')",
                             (next_id, now, campaign_id))
            if stop_reason is not None:
                # A claimed trial is left only when the loop was decided late (after a
                # restart) and stops: the engine then skips it, removed.
                left = [row[0] for row in conn.execute(
                    "SELECT id FROM items WHERE campaign_id = ? AND state IN "
                    "('queued', 'running')", (campaign_id,))]
                for item_id in left:
                    self._set_item_state(conn, item_id, "removed",
                                         last_error=f"learning stopped: {stop_reason}")
                self._log(conn, "learn.stopped", f"campaign {campaign_id} stopped learning after "
                          f"iteration {iteration.iteration}: {stop_reason}",
                          campaign_id=campaign_id, data={"removed": left})
                self._settle_campaign(conn, campaign_id)
            assert row_id is not None
            return _learn_row(conn, row_id)

    def set_result_file(self, result_id: int, file_path: str) -> None:
        """Attach a file to a result after the fact (a recovered `.part` of an interrupted run)."""
        with self._write() as conn:
            row = conn.execute("SELECT item_id, row FROM results WHERE id = ?",
                               (result_id,)).fetchone()
            if row is None:
                raise NotFoundError(f"no result with id {result_id}")
            updated = TrialResult.model_validate_json(row[1]).model_copy(
                update={"file_path": file_path})
            conn.execute("UPDATE results SET file_path = ?, row = ? WHERE id = ?",
                         (file_path, updated.model_dump_json(), result_id))
            self._log(conn, "result.file", f"result {result_id} file set to {file_path}",
                      item_id=row[0], data={"result_id": result_id, "file_path": file_path})

    def results_with_file(self, file_path: str) -> list[int]:
        """The ids of the results whose file is `file_path` (a `.part` a failed write left)."""
        with self._read() as conn:
            return [row[0] for row in conn.execute(
                "SELECT id FROM results WHERE file_path = ? ORDER BY id", (file_path,))]

    def set_campaign_state(self, campaign_id: int, state: CampaignState,
                           reason: str | None = None) -> CampaignRow:
        """Move a campaign to `state` with a `reason` (kept until the next change).

        Allowed changes are `CAMPAIGN_TRANSITIONS`; asking for the current state changes nothing,
        and only a campaign with nothing left to run can be made done. Stopping a campaign removes
        its queued items. A queued or running campaign with nothing left to run becomes done."""
        if state not in CAMPAIGN_TRANSITIONS:
            raise InvalidInputError(
                f"state = {state!r} is not one of {sorted(CAMPAIGN_TRANSITIONS)}")
        with self._write() as conn:
            current = self._campaign(conn, campaign_id).state
            if state != current:
                if state not in CAMPAIGN_TRANSITIONS[current]:
                    raise ConflictError(f"campaign {campaign_id} is {current} and cannot become "
                                        f"{state}")
                active = self._active_items(conn, campaign_id)
                if state == "done" and active:
                    raise ConflictError(f"campaign {campaign_id} still has {active} items to "
                                        "run; stop it instead")
                self._change_campaign(conn, campaign_id, current, state, reason)
                if state == "stopped":
                    conn.execute("UPDATE items SET state = 'removed', updated_at = ? "
                                 "WHERE campaign_id = ? AND state = 'queued'",
                                 (self._clock(), campaign_id))
                self._settle_campaign(conn, campaign_id)
            return self._campaign(conn, campaign_id)

    # -- helpers (inside a transaction) ---------------------------------------------------------

    def _item(self, conn: sqlite3.Connection, item_id: int) -> ItemRow:
        row = conn.execute(f"SELECT {_ITEM_COLUMNS} {_ITEM_FROM} WHERE i.id = ?",
                           (item_id,)).fetchone()
        if row is None:
            raise NotFoundError(f"no queue item with id {item_id}")
        return _item_row(row)

    @staticmethod
    def _campaign(conn: sqlite3.Connection, campaign_id: int) -> CampaignRow:
        row = conn.execute("SELECT id, name, policy, state, reason, created_at, updated_at "
                           "FROM campaigns WHERE id = ?", (campaign_id,)).fetchone()
        if row is None:
            raise NotFoundError(f"no campaign with id {campaign_id}")
        counts = dict(conn.execute("SELECT state, COUNT(*) FROM items WHERE campaign_id = ? "
                                   "GROUP BY state", (campaign_id,)))
        return CampaignRow(id=row[0], name=row[1],
                           policy=CampaignPolicy.model_validate_json(row[2]), state=row[3],
                           reason=row[4], created_at=row[5], updated_at=row[6], counts=counts)

    def _change_campaign(self, conn: sqlite3.Connection, campaign_id: int,
                         old: CampaignState, new: CampaignState, reason: str | None) -> None:
        conn.execute("UPDATE campaigns SET state = ?, reason = ?, updated_at = ? WHERE id = ?",
                     (new, reason, self._clock(), campaign_id))
        self._log(conn, f"campaign.{new}", f"campaign {campaign_id} {old} → {new}"
                  + (f": {reason}" if reason else ""), campaign_id=campaign_id,
                  data={"from": old, "to": new, "reason": reason})

    def _settle_campaign(self, conn: sqlite3.Connection, campaign_id: int) -> None:
        state = self._campaign(conn, campaign_id).state
        if state not in RUNNABLE_CAMPAIGN_STATES:
            return
        if self._active_items(conn, campaign_id) == 0:
            self._change_campaign(conn, campaign_id, state, "done", None)

    @staticmethod
    def _active_items(conn: sqlite3.Connection, campaign_id: int) -> int:
        return int(conn.execute(
            f"SELECT COUNT(*) FROM items WHERE campaign_id = ? AND state IN "
            f"({_placeholders(ACTIVE_ITEM_STATES)})", (campaign_id, *ACTIVE_ITEM_STATES)
        ).fetchone()[0])

    def _set_item_state(self, conn: sqlite3.Connection, item_id: int, state: ItemState, *,
                        last_error: str | None = None) -> None:
        now = self._clock()
        if state == "queued":
            # Back to the front: a retried or interrupted trial runs next, keeping campaign order.
            front = conn.execute(
                "SELECT COALESCE(MIN(position) - 1, 0) FROM items WHERE state = 'queued'"
            ).fetchone()[0]
            conn.execute("UPDATE items SET state = 'queued', position = ?, last_error = ?, "
                         "updated_at = ? WHERE id = ?", (front, last_error, now, item_id))
            return
        finished = None if state == "removed" else now
        conn.execute("UPDATE items SET state = ?, last_error = COALESCE(?, last_error), "
                     "finished_at = COALESCE(?, finished_at), updated_at = ? WHERE id = ?",
                     (state, last_error, finished, now, item_id))

    def _retry_left(self, conn: sqlite3.Connection, item: ItemRow) -> bool:
        failures = conn.execute(
            "SELECT COUNT(*) FROM results WHERE item_id = ? AND status IN "
            "('failed', 'interrupted')", (item.id,)).fetchone()[0]
        policy = self._campaign(conn, item.campaign_id).policy
        return bool(failures < policy.retry.max_attempts)

    def _insert_result(self, conn: sqlite3.Connection, item_id: int, attempt: int,
                       result: TrialResult) -> int:
        result_id = conn.execute(
            "INSERT INTO results (item_id, attempt, status, peak_eta_measured_m, "
            "peak_eta_predicted_m, metrics, file_path, frame_drops, stream_jitter_p99_s, "
            "started_at, finished_at, recorded_at, row) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (item_id, attempt, result.status, result.peak_eta_measured_m,
             result.peak_eta_predicted_m, _json(result.metrics), result.file_path,
             result.frame_drops, result.stream_jitter_p99_s, result.started_at,
             result.finished_at, self._clock(), result.model_dump_json())).lastrowid
        assert result_id is not None
        return result_id


def _check_page(limit: int, offset: int) -> None:
    if not 1 <= limit <= MAX_PAGE:
        raise InvalidInputError(f"limit = {limit} must be between 1 and {MAX_PAGE}")
    if offset < 0:
        raise InvalidInputError(f"offset = {offset} must be ≥ 0")


def _item_row(row: Sequence[Any]) -> ItemRow:
    return ItemRow(id=row[0], campaign_id=row[1], campaign=row[2], trial_index=row[3],
                   recipe_name=row[4], duration_s=row[5], n_samples=row[6], state=row[7],
                   position=row[8], attempts=row[9], last_error=row[10], created_at=row[11],
                   updated_at=row[12], started_at=row[13], finished_at=row[14])


_LEARN_COLUMNS = """
    l.id, l.campaign_id, l.iteration, l.result_id, r.sha256, l.planned_limit_m, l.duration_s,
    l.predicted_peak_m, l.measured_peak_m, l.measured_residual_m, l.measured_cost, l.in_band,
    l.action, n.sha256, l.next_limit_m, l.recorded_at
"""
_LEARN_FROM = """
    FROM learn_iterations l JOIN recipes r ON r.id = l.recipe_id
    LEFT JOIN recipes n ON n.id = l.next_recipe_id
"""


def learn_rows(conn: sqlite3.Connection, campaign_id: int) -> list[LearnIterationRow]:
    """A campaign's learning iterations in order (inside a read transaction)."""
    rows = conn.execute(f"SELECT {_LEARN_COLUMNS} {_LEARN_FROM} WHERE l.campaign_id = ? "
                        "ORDER BY l.iteration", (campaign_id,)).fetchall()
    return [_learn_from(row) for row in rows]


def _learn_row(conn: sqlite3.Connection, row_id: int) -> LearnIterationRow:
    return _learn_from(conn.execute(f"SELECT {_LEARN_COLUMNS} {_LEARN_FROM} WHERE l.id = ?",
                                    (row_id,)).fetchone())


def _learn_from(row: Sequence[Any]) -> LearnIterationRow:
    return LearnIterationRow(
        id=row[0], campaign_id=row[1], iteration=row[2], result_id=row[3], recipe_sha256=row[4],
        planned_limit_m=row[5], duration_s=row[6], predicted_peak_m=row[7],
        measured_peak_m=row[8], measured_residual_m=row[9], measured_cost=row[10],
        in_band=bool(row[11]), action=row[12], next_recipe_sha256=row[13], next_limit_m=row[14],
        recorded_at=row[15])


def _result_row(row: Sequence[Any]) -> ResultRow:
    result = TrialResult.model_validate_json(row[4])
    return ResultRow(id=row[0], item_id=row[1], attempt=row[2], recorded_at=row[3],
                     **result.model_dump())
