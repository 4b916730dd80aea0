"""kill -9 at random points: a restarted journal still holds everything it acknowledged.

A child process adds recipes and runs claim/finish cycles on the journal, printing an
acknowledgement after each call returns. The parent reads a random number of acknowledgements,
SIGKILLs the child wherever it happens to be, and checks the file; then the next child starts
(recovering the interrupted trial) and is killed in turn.
"""

from __future__ import annotations

import os
import random
import signal
import sqlite3
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from labd.journal import Journal

pytestmark = pytest.mark.slow

EXAMPLE = Path(__file__).resolve().parents[1] / "recipes" / "examples" / "cycloidal-1200ms.json"

WORKER = """
import random, sys
from labd.journal import Journal, TrialResult
from plans.recipe import Recipe

db, example, seed = sys.argv[1], sys.argv[2], int(sys.argv[3])
base = Recipe.load(example)
rng = random.Random(seed)
journal = Journal(db)
for recovered in journal.recover():
    print("recovered", recovered.item_id, flush=True)
n = 0
while True:
    if rng.random() < 0.6:
        recipes = [base.model_copy(update={"name": f"{seed}-{n}-{k}"})
                   for k in range(rng.randint(1, 3))]
        n += 1
        added = journal.add_recipes(recipes)
        print("added", " ".join(f"{i}:{r.name}" for i, r in zip(added.item_ids, recipes)),
              flush=True)
    else:
        claimed = journal.claim_next()
        if claimed is None:
            continue
        print("claimed", claimed.item_id, flush=True)
        status = rng.choice(["done", "failed", "aborted"])
        journal.finish(claimed.item_id, TrialResult(status=status, error="test"),
                       requeue=rng.random() < 0.5)
        print("finished", claimed.item_id, status, flush=True)
"""


def run_until_killed(db: Path, seed: int, acks: int, rng: random.Random) -> list[list[str]]:
    """Start a worker, read `acks` acknowledgements, then SIGKILL it; returns what it acked."""
    child = subprocess.Popen([sys.executable, "-c", WORKER, str(db), str(EXAMPLE), str(seed)],
                             stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None
    lines = []
    try:
        while len(lines) < acks:
            line = child.stdout.readline()
            assert line, f"worker exited early with {child.wait()}"
            lines.append(line.split())
        # Land the kill at an arbitrary point of whatever call the worker is in now.
        for _ in range(rng.randint(0, 2000)):
            pass
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait()
        child.stdout.close()
    assert child.returncode == -signal.SIGKILL
    return lines


def test_nothing_acknowledged_is_lost_across_kill_9(tmp_path: Path) -> None:
    db = tmp_path / "labd.db"
    rng = random.Random(8)
    added: dict[int, str] = {}
    finished: Counter[tuple[int, str]] = Counter()
    recovered: set[int] = set()
    for seed in range(6):
        for ack in run_until_killed(db, seed, rng.randint(1, 40), rng):
            if ack[0] == "added":
                added.update((int(i), name) for i, name in (p.split(":") for p in ack[1:]))
            elif ack[0] == "finished":
                finished[(int(ack[1]), ack[2])] += 1
            elif ack[0] == "recovered":
                recovered.add(int(ack[1]))

        with sqlite3.connect(db) as conn:
            assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        with Journal(db) as journal:
            names = {item.id: item.recipe_name for item in journal.items(None, limit=10_000)}
            assert names.items() >= added.items()
            recorded: Counter[tuple[int, str]] = Counter()
            for item_id, _ in finished:
                for result in journal.item(item_id).results:
                    recorded[(item_id, result.status)] += 1
            assert all(recorded[key] >= count for key, count in finished.items())
            assert len(journal.items(["running"])) <= 1
            for item_id in recovered:
                statuses = [r.status for r in journal.item(item_id).results]
                assert "interrupted" in statuses

    with Journal(db) as journal:
        journal.recover()
        assert journal.items(["running"]) == []
        assert sum(journal.counts().values()) >= len(added)
    assert added and finished
