"""The Optuna search's trials that cannot finish: over their wall-time budget, or diverging.

On the 1,200-trajectory set a trial at the slow corner of the space (GRU 52 × 2 layers, batch 8,
~64 s an epoch under load) ran for minutes without a line of output and was taken for a hang.
Each trial now has a budget and stops with the reason, and the search goes on. Time comes from a
clock the test drives, so nothing here depends on how fast the machine is. A trial whose worker
was killed (the 1,200 search's 4th trial stayed "running" in its study) is failed by the next.
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable
from contextlib import closing
from pathlib import Path

import h5py
import numpy as np
import optuna
import pytest
import torch

from labd.cli import main
from plans.learning.budget import OverBudgetError, TimeBudget
from plans.learning.dataset import Dataset, load_dataset
from plans.learning.networks import Hyperparameters
from plans.learning.train import TrainSettings, train
from plans.learning.tune import TuneSettings, default_storage, summary, tune

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
SMALL = Hyperparameters(hidden=8, batch_size=8)


class FakeClock:
    """Seconds that pass only when the test says so, or by `tick` at every reading."""

    def __init__(self, tick: float = 0.0) -> None:
        self.now, self.tick = 0.0, tick

    def __call__(self) -> float:
        self.now += self.tick
        return self.now


@pytest.fixture(scope="module")
def twin_data(twin_dataset: Path) -> Dataset:
    return load_dataset(twin_dataset)


def test_a_budget_stops_a_run_that_is_over_it_or_cannot_finish_within_it() -> None:
    clock = FakeClock()
    budget = TimeBudget(100.0, clock)
    budget.start()
    clock.now = 100.0
    budget.check_batch(epoch=4, batch=3, batches=7)  # at the budget: still allowed
    budget.check_epoch(epochs_run=4, epochs_still_needed=0)  # nothing left to run
    clock.now = 60.0  # 15 s an epoch: 2 more end at 90 s, 3 more at 105 s
    budget.check_epoch(epochs_run=4, epochs_still_needed=2)
    with pytest.raises(OverBudgetError, match="at least 3 more must run, about 105 s"):
        budget.check_epoch(epochs_run=4, epochs_still_needed=3)
    clock.now = 100.5
    with pytest.raises(OverBudgetError, match=r"over its 100 s budget at epoch 4, batch 3/7"):
        budget.check_batch(epoch=4, batch=3, batches=7)
    with pytest.raises(ValueError, match="budget must be more than 0 s"):
        TimeBudget(0.0)


def test_training_stops_once_patience_cannot_fit_in_the_budget(twin_data: Dataset,
                                                               tmp_path: Path) -> None:
    clock = FakeClock()

    def hundred_seconds_an_epoch(epoch: int, selection_rmse: float) -> None:
        clock.now += 100.0

    settings = TrainSettings("tuning", SMALL, max_epochs=10, patience=3, progress=False)
    # After epoch 1 (100 s) early stopping needs at least 3 more epochs: 400 s in all.
    with pytest.raises(OverBudgetError,
                       match=r"100\.0 s for 1 epoch\(s\), 100\.0 s each, and at least 3 more"):
        train(settings, twin_data, tmp_path / "short", on_epoch=hundred_seconds_an_epoch,
              budget=TimeBudget(350.0, clock))
    clock.now = 0.0
    two_epochs = TrainSettings("tuning", SMALL, max_epochs=2, patience=3, progress=False)
    result = train(two_epochs, twin_data, tmp_path / "enough",
                   on_epoch=hundred_seconds_an_epoch, budget=TimeBudget(350.0, clock))
    assert len(result.history) == 2


def test_trials_over_their_budget_are_pruned_with_the_reason_and_the_search_goes_on(
        twin_data: Dataset, tmp_path: Path) -> None:
    storage = default_storage(tmp_path)
    # Every reading of this clock is a second later: no trial gets past its first batch.
    slow = TuneSettings("tuning", trials=3, storage=storage, study="budget", max_epochs=2,
                        trial_budget_s=0.5, clock=FakeClock(tick=1.0))
    report = summary(tune(slow, twin_data, tmp_path))
    assert (report["trials"], report["pruned"], report["complete"]) == (3, 3, 0)
    assert [s["trial"] for s in report["stopped"]] == [0, 1, 2]
    assert all(s["state"] == "pruned" and "over its 0.5 s budget at epoch 1, batch 1/"
               in s["reason"] for s in report["stopped"])

    # The same study goes on, on real time, with the budget a trial here needs.
    normal = TuneSettings("tuning", trials=1, storage=storage, study="budget", max_epochs=1)
    report = summary(tune(normal, twin_data, tmp_path))
    assert (report["trials"], report["pruned"], report["complete"]) == (4, 3, 1)
    assert report["best_trial"] == 3 and Path(report["best_model"]).is_file()
    assert report["seconds_per_trial"]["max"] > 0


def test_a_diverging_trial_fails_with_the_reason_and_the_search_goes_on(
        twin_dataset: Path, twin_data: Dataset, tmp_path: Path) -> None:
    poisoned = tmp_path / "nan.h5"
    shutil.copy(twin_dataset, poisoned)
    fit_trials, _ = twin_data.selection_split(0.1)
    with h5py.File(poisoned, "r+") as f:
        f["eta"][fit_trials[0], 10] = np.nan  # a valid sample of a trial that is fitted
    settings = TuneSettings("tuning", trials=2, storage=default_storage(tmp_path),
                            study="nan", max_epochs=1)
    report = summary(tune(settings, load_dataset(poisoned), tmp_path))
    assert (report["trials"], report["failed"], report["complete"]) == (2, 2, 0)
    assert all(s["state"] == "fail" and "epoch 1, batch" in s["reason"]
               and "training loss is nan" in s["reason"] for s in report["stopped"])
    study = optuna.load_study(study_name="nan", storage=default_storage(tmp_path))
    assert all(t.state == optuna.trial.TrialState.FAIL for t in study.trials)


def test_a_bad_budget_is_refused_before_the_study_is_touched(twin_dataset: Path, tmp_path: Path,
                                                             capsys) -> None:
    assert main(["model", "tune", "--arch", "tuning", "--data", str(twin_dataset),
                 "-o", str(tmp_path), "--trials", "2", "--trial-budget", "0", "--quiet"]) == 2
    assert "trial budget must be more than 0 s, got 0.0" in capsys.readouterr().err
    assert not (tmp_path / "optuna.db").exists()


@pytest.mark.slow  # a worker process, killed
def test_a_trial_whose_worker_was_killed_is_failed_by_the_next_worker(twin_dataset: Path,
                                                                      tmp_path: Path) -> None:
    storage = default_storage(tmp_path)
    database = tmp_path / "optuna.db"
    # A worker with a one-second heartbeat and a trial that would run for a long time.
    worker = subprocess.Popen(
        [sys.executable, "-c",
         "import sys, torch; from pathlib import Path\n"
         "from plans.learning.dataset import load_dataset\n"
         "from plans.learning.tune import TuneSettings, tune\n"
         "torch.set_num_threads(1)\n"
         f"tune(TuneSettings('tuning', trials=1, storage={storage!r}, study='killed', "
         "max_epochs=10_000, patience=10_000, heartbeat_s=1), "
         f"load_dataset({str(twin_dataset)!r}), Path({str(tmp_path / 'dead')!r}))"],
        env={**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"},
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        _wait_for(lambda: _heartbeat_age_s(database) is not None or worker.poll() is not None)
        assert worker.poll() is None, worker.stderr.read().decode(errors="replace")
    finally:
        worker.kill()
        worker.wait()
    # Its trial stays "running" until a worker sees three heartbeats missed (3 s here; the
    # database keeps whole seconds, hence the margin).
    _wait_for(lambda: (_heartbeat_age_s(database) or 0.0) > 5.0)
    report = summary(tune(TuneSettings("tuning", trials=1, storage=storage, study="killed",
                                       max_epochs=1, heartbeat_s=1), load_dataset(twin_dataset),
                          tmp_path / "next"))
    assert (report["trials"], report["failed"], report["complete"], report["running"]) == (
        2, 1, 1, 0)
    study = optuna.load_study(study_name="killed", storage=storage)
    assert study.trials[0].state == optuna.trial.TrialState.FAIL


def _heartbeat_age_s(database: Path) -> float | None:
    """Seconds since the newest heartbeat in an Optuna SQLite file (its clock: UTC), if any."""
    if not database.exists():
        return None
    with closing(sqlite3.connect(database)) as db:
        try:
            (age,), = db.execute("SELECT (julianday('now') - julianday(max(heartbeat))) * 86400 "
                                 "FROM trial_heartbeats").fetchall()
        except sqlite3.OperationalError:  # the tables are not made yet
            return None
    return age


def _wait_for(condition: Callable[[], bool], timeout_s: float = 600.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met"
        time.sleep(0.2)
