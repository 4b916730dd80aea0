"""The queue journal on a real SQLite file: ordering, claiming, retry, recovery, edits, history."""

from __future__ import annotations

import asyncio
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from labd.journal import (
    MAX_ITEMS_PER_ADD,
    SCHEMA_VERSION,
    AsyncJournal,
    ConflictError,
    InvalidInputError,
    Journal,
    JournalError,
    NotFoundError,
    TrialResult,
)
from plans.campaign import Campaign, CampaignPolicy, RetryPolicy
from plans.recipe import Limits, Recipe

EXAMPLE = Path(__file__).resolve().parents[1] / "recipes" / "examples" / "cycloidal-1200ms.json"
BASE = Recipe.load(EXAMPLE)


def recipe(name: str) -> Recipe:
    return BASE.model_copy(update={"name": name})


def policy(max_attempts: int = 2, repeat: int = 1) -> CampaignPolicy:
    return CampaignPolicy(repeat=repeat, retry=RetryPolicy(max_attempts=max_attempts))


@pytest.fixture
def journal(tmp_path: Path) -> Journal:
    with Journal.in_state_dir(tmp_path) as j:
        yield j


def queued_names(journal: Journal) -> list[str]:
    return [item.recipe_name for item in journal.items(["queued"])]


def test_the_file_is_wal_with_full_sync_and_versioned(tmp_path: Path) -> None:
    with Journal.in_state_dir(tmp_path) as journal:
        conn = journal._conn
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert conn.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
        assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert (tmp_path / "labd.db").exists()


def test_a_newer_schema_is_refused(tmp_path: Path) -> None:
    Journal.in_state_dir(tmp_path).close()
    with sqlite3.connect(tmp_path / "labd.db") as conn:
        conn.execute("PRAGMA user_version = 99")
    with pytest.raises(JournalError, match="schema version 99 is newer"):
        Journal.in_state_dir(tmp_path)


def test_recipes_queue_in_order_with_positions(journal: Journal) -> None:
    first = journal.add_recipes([recipe("a"), recipe("b")])
    second = journal.add_recipe(recipe("c"))
    assert first.item_ids == [1, 2] and second.item_ids == [3]
    assert first.campaign_id != second.campaign_id
    items = journal.items()
    assert [(i.recipe_name, i.position, i.state, i.attempts) for i in items] == [
        ("a", 0, "queued", 0), ("b", 1, "queued", 0), ("c", 2, "queued", 0)]
    assert items[0].n_samples == BASE.n_samples
    assert items[0].duration_s == pytest.approx(BASE.duration)


def test_a_campaign_expands_its_repeats_and_stores_each_recipe_once(journal: Journal) -> None:
    campaign = Campaign(name="night-1", policy=policy(repeat=3),
                        recipes=[recipe("a"), recipe("b")])
    added = journal.add_campaign(campaign)
    assert len(added.item_ids) == 6
    assert queued_names(journal) == ["a", "b"] * 3
    assert [i.trial_index for i in journal.items()] == list(range(6))
    assert len(journal.dump()["recipes"]) == 2
    row = journal.campaign(added.campaign_id)
    assert row.name == "night-1" and row.state == "queued" and row.counts == {"queued": 6}
    assert row.policy == campaign.policy


def test_the_stored_recipe_comes_back_identical(journal: Journal) -> None:
    journal.add_recipe(recipe("exact"))
    claimed = journal.claim_next()
    assert claimed is not None
    assert claimed.recipe == recipe("exact")
    detail = journal.item(claimed.item_id, include_recipe=True)
    assert Recipe.model_validate(detail.recipe) == recipe("exact")


def test_too_many_trials_are_refused_whole(journal: Journal) -> None:
    before = journal.dump()
    campaign = Campaign(name="huge", policy=policy(repeat=10_000), recipes=[recipe("a")] * 11)
    with pytest.raises(InvalidInputError, match=f"more than {MAX_ITEMS_PER_ADD}"):
        journal.add_campaign(campaign)
    assert journal.dump() == before


def test_a_failure_mid_submission_adds_nothing(journal: Journal,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    journal.add_recipe(recipe("kept"))
    before = journal.dump()
    calls = []

    def failing_store(conn: sqlite3.Connection, r: Recipe) -> int:
        calls.append(r.name)
        if len(calls) == 2:
            raise sqlite3.OperationalError("disk I/O error")
        return original(conn, r)

    original = Journal._store_recipe
    monkeypatch.setattr(Journal, "_store_recipe", staticmethod(failing_store))
    with pytest.raises(sqlite3.OperationalError):
        journal.add_recipes([recipe("x"), recipe("y"), recipe("z")])
    assert calls == ["x", "y"]
    assert journal.dump() == before


def test_claim_runs_the_front_item_and_counts_the_attempt(journal: Journal) -> None:
    added = journal.add_recipes([recipe("a"), recipe("b")])
    claimed = journal.claim_next()
    assert claimed is not None
    assert (claimed.item_id, claimed.attempt, claimed.trial_index) == (added.item_ids[0], 1, 0)
    assert claimed.campaign == "adhoc"
    item = journal.item(claimed.item_id).item
    assert item.state == "running" and item.attempts == 1 and item.position is None
    assert item.started_at is not None
    assert journal.campaign(added.campaign_id).state == "running"
    with pytest.raises(ConflictError, match="still running"):
        journal.claim_next()


def test_claim_skips_paused_campaigns_and_returns_none_when_empty(journal: Journal) -> None:
    assert journal.claim_next() is None
    paused = journal.add_recipe(recipe("paused"))
    journal.add_recipe(recipe("free"))
    journal.set_campaign_state(paused.campaign_id, "paused", "operator")
    claimed = journal.claim_next()
    assert claimed is not None and claimed.recipe.name == "free"
    journal.finish(claimed.item_id, TrialResult(status="done"))
    assert journal.claim_next() is None
    journal.set_campaign_state(paused.campaign_id, "running")
    again = journal.claim_next()
    assert again is not None and again.recipe.name == "paused"


def test_done_finishes_the_item_and_the_campaign(journal: Journal) -> None:
    added = journal.add_recipes([recipe("a"), recipe("b")])
    for expected in ("running", "done"):
        claimed = journal.claim_next()
        assert claimed is not None
        result = TrialResult(status="done", peak_eta_measured_m=0.0042,
                             peak_eta_predicted_m=0.0040, metrics={"mae_m": 1e-4},
                             file_path="/data/x.mcap", frame_drops=0, stream_jitter_p99_s=2e-4,
                             started_at=10.0, finished_at=13.5)
        item = journal.finish(claimed.item_id, result)
        assert item.state == "done" and item.finished_at is not None
        assert journal.campaign(added.campaign_id).state == expected
    detail = journal.item(added.item_ids[0])
    (row,) = detail.results
    assert row.attempt == 1 and row.status == "done" and row.peak_eta_measured_m == 0.0042
    assert row.metrics == {"mae_m": 1e-4} and row.file_path == "/data/x.mcap"
    assert detail.campaign.counts == {"done": 2}


def test_a_failed_trial_is_retried_at_the_front_until_max_attempts(journal: Journal) -> None:
    journal.add_recipes([recipe("flaky"), recipe("next")], policy=policy(max_attempts=2))
    claimed = journal.claim_next()
    assert claimed is not None
    item = journal.finish(claimed.item_id, TrialResult(status="failed", error="link drop"))
    assert item.state == "queued" and item.position == 0 and item.last_error == "link drop"
    assert queued_names(journal) == ["flaky", "next"]

    again = journal.claim_next()
    assert again is not None and again.item_id == claimed.item_id and again.attempt == 2
    item = journal.finish(again.item_id, TrialResult(status="failed", error="link drop again"))
    assert item.state == "failed" and item.attempts == 2
    assert [r.attempt for r in journal.item(item.id).results] == [1, 2]
    assert queued_names(journal) == ["next"]


def test_a_requeued_abort_does_not_use_up_a_retry(journal: Journal) -> None:
    journal.add_recipes([recipe("a"), recipe("b")], policy=policy(max_attempts=1))
    first = journal.claim_next()
    assert first is not None
    assert journal.finish(first.item_id, TrialResult(status="aborted"), requeue=True).state == \
        "queued"
    assert queued_names(journal) == ["a", "b"]
    second = journal.claim_next()
    assert second is not None and second.attempt == 2
    assert journal.finish(second.item_id, TrialResult(status="failed")).state == "failed"
    third = journal.claim_next()
    assert third is not None and third.recipe.name == "b"
    assert journal.finish(third.item_id, TrialResult(status="aborted")).state == "aborted"


def test_results_with_nan_metrics_are_kept_as_null(journal: Journal) -> None:
    journal.add_recipe(recipe("a"))
    claimed = journal.claim_next()
    assert claimed is not None
    journal.finish(claimed.item_id, TrialResult(status="done", metrics={"p2p_pct": float("nan")},
                                                peak_eta_measured_m=float("inf")))
    (row,) = journal.item(claimed.item_id).results
    assert row.metrics == {"p2p_pct": None} and row.peak_eta_measured_m is None


def test_recovery_records_an_interrupted_run_and_requeues_it_at_the_front(tmp_path: Path) -> None:
    with Journal.in_state_dir(tmp_path) as journal:
        journal.add_recipes([recipe("a"), recipe("b"), recipe("c")], policy=policy(2))
        journal.move(2, 0)
        claimed = journal.claim_next()
        assert claimed is not None and claimed.recipe.name == "b"
    # The daemon died here; a new one opens the file.
    with Journal.in_state_dir(tmp_path) as journal:
        with pytest.raises(ConflictError):
            journal.claim_next()
        (recovered,) = journal.recover()
        assert recovered.item_id == claimed.item_id and recovered.requeued
        assert queued_names(journal) == ["b", "a", "c"]
        (row,) = journal.item(claimed.item_id).results
        assert row.status == "interrupted" and row.attempt == 1 and "stopped" in row.error
        journal.set_result_file(row.id, "/data/b.mcap")
        assert journal.item(claimed.item_id).results[0].file_path == "/data/b.mcap"
        assert journal.recover() == []


def test_recovery_stops_requeueing_after_max_attempts(tmp_path: Path) -> None:
    with Journal.in_state_dir(tmp_path) as journal:
        journal.add_recipe(recipe("crashes"), policy=policy(max_attempts=1))
        assert journal.claim_next() is not None
        (recovered,) = journal.recover()
        assert not recovered.requeued
        item = journal.item(recovered.item_id).item
        assert item.state == "interrupted"
        assert journal.campaign(item.campaign_id).state == "done"


def test_move_reorders_the_queued_items(journal: Journal) -> None:
    journal.add_recipes([recipe(n) for n in "abcd"])
    assert journal.move(4, 0).position == 0
    assert queued_names(journal) == ["d", "a", "b", "c"]
    assert journal.move(4, 2).position == 2
    assert queued_names(journal) == ["a", "b", "d", "c"]
    assert journal.move(1, 99).position == 3
    assert queued_names(journal) == ["b", "d", "c", "a"]


def test_remove_and_clear_touch_only_queued_items(journal: Journal) -> None:
    first = journal.add_recipes([recipe(n) for n in "abc"])
    second = journal.add_recipes([recipe(n) for n in "xy"])
    running = journal.claim_next()
    assert running is not None and running.recipe.name == "a"
    assert journal.remove(2).state == "removed"
    assert queued_names(journal) == ["c", "x", "y"]
    with pytest.raises(ConflictError, match="abort"):
        journal.remove(running.item_id)
    with pytest.raises(ConflictError, match="removed"):
        journal.remove(2)
    assert journal.clear(second.campaign_id) == 2
    assert journal.campaign(second.campaign_id).state == "done"
    assert [c.id for c in journal.campaigns(["done"])] == [second.campaign_id]
    assert [c.id for c in journal.campaigns()] == [first.campaign_id, second.campaign_id]
    assert queued_names(journal) == ["c"]
    assert journal.clear() == 1
    assert journal.item(running.item_id).item.state == "running"
    assert journal.campaign(first.campaign_id).state == "running"
    assert [i.state for i in journal.items(None)] == ["running"] + ["removed"] * 4


def test_campaign_states_follow_the_transitions(journal: Journal) -> None:
    added = journal.add_recipes([recipe("a"), recipe("b")])
    row = journal.set_campaign_state(added.campaign_id, "paused", "E-stop during trial 1")
    assert row.state == "paused" and row.reason == "E-stop during trial 1"
    assert journal.set_campaign_state(added.campaign_id, "paused").reason == \
        "E-stop during trial 1"
    row = journal.set_campaign_state(added.campaign_id, "stopped", "operator")
    assert row.state == "stopped" and row.counts == {"removed": 2}
    with pytest.raises(ConflictError, match="stopped and cannot become running"):
        journal.set_campaign_state(added.campaign_id, "running")
    other = journal.add_recipe(recipe("c"))
    journal.clear()
    assert journal.campaign(other.campaign_id).state == "done"


def test_refused_operations_change_nothing(journal: Journal) -> None:
    journal.add_recipes([recipe("a"), recipe("b")])
    running = journal.claim_next()
    assert running is not None
    journal.history(limit=1)
    before = journal.dump()
    refused = [
        (NotFoundError, lambda: journal.remove(99)),
        (NotFoundError, lambda: journal.move(99, 0)),
        (NotFoundError, lambda: journal.item(99)),
        (NotFoundError, lambda: journal.clear(99)),
        (NotFoundError, lambda: journal.set_campaign_state(99, "paused")),
        (NotFoundError, lambda: journal.set_result_file(99, "x")),
        (ConflictError, lambda: journal.move(running.item_id, 0)),
        (ConflictError, lambda: journal.remove(running.item_id)),
        (ConflictError, lambda: journal.claim_next()),
        (ConflictError, lambda: journal.finish(2, TrialResult(status="done"))),
        (ConflictError, lambda: journal.set_campaign_state(running.campaign_id, "done")),
        (InvalidInputError, lambda: journal.move(2, -1)),
        (InvalidInputError, lambda: journal.items(limit=0)),
        (InvalidInputError, lambda: journal.history(limit=10**6)),
        (InvalidInputError, lambda: journal.set_campaign_state(1, "bogus")),  # type: ignore
        (InvalidInputError,
         lambda: journal.finish(running.item_id, TrialResult(status="interrupted"))),
    ]
    for error, operation in refused:
        with pytest.raises(error):
            operation()
        assert journal.dump() == before


def test_history_pages_cover_every_change_once(journal: Journal) -> None:
    journal.add_recipes([recipe(n) for n in "abcde"])
    for _ in range(3):
        claimed = journal.claim_next()
        assert claimed is not None
        journal.finish(claimed.item_id, TrialResult(status="done"))
    journal.move(5, 0)
    everything = journal.history(limit=1000).entries
    pages, before = [], None
    while True:
        page = journal.history(limit=2, before_id=before)
        pages.extend(page.entries)
        if page.next_before_id is None:
            break
        before = page.next_before_id
    assert pages == everything
    assert [e.id for e in everything] == sorted((e.id for e in everything), reverse=True)
    assert everything[0].event == "item.moved" and everything[-1].event == "campaign.added"
    assert [e.event for e in journal.history(item_id=1).entries] == [
        "trial.done", "trial.claimed"]


def test_a_stored_recipe_that_fails_tighter_limits_is_failed_not_run(tmp_path: Path) -> None:
    with Journal.in_state_dir(tmp_path) as journal:
        journal.add_recipes([recipe("fast"), recipe("other")])
    tight = Limits(a_max=0.01)
    with Journal.in_state_dir(tmp_path, limits=tight) as journal:
        assert journal.claim_next() is None
        rejected = journal.item(1).item
        assert rejected.state == "failed" and "a_max" in rejected.last_error


def test_another_process_reads_while_the_journal_is_open(journal: Journal) -> None:
    journal.add_recipes([recipe("a"), recipe("b")])
    assert journal.claim_next() is not None
    script = (
        "import sys\n"
        "from labd.journal import Journal\n"
        "j = Journal(sys.argv[1], read_only=True)\n"
        "print(sorted(j.counts().items()))\n"
        "try:\n"
        "    j.remove(2)\n"
        "except Exception as exc:\n"
        "    print(type(exc).__name__)\n")
    out = subprocess.run([sys.executable, "-c", script, str(journal.path)], check=True,
                         capture_output=True, text=True, timeout=60).stdout.splitlines()
    assert out == ["[('queued', 1), ('running', 1)]", "OperationalError"]
    assert journal.counts() == {"queued": 1, "running": 1}


async def test_the_async_wrapper_runs_calls_in_order(tmp_path: Path) -> None:
    journal = AsyncJournal(Journal.in_state_dir(tmp_path))
    try:
        adds = [journal.run(Journal.add_recipe, recipe(f"r{i}")) for i in range(5)]
        results = await asyncio.gather(*adds)
        assert [r.item_ids[0] for r in results] == [1, 2, 3, 4, 5]
        claimed = await journal.run(Journal.claim_next)
        assert claimed is not None and claimed.recipe.name == "r0"
    finally:
        journal.close()
