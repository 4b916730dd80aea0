"""Hyperparameter search with Optuna over the seed's space (§2.3): layer type, hidden size, layers,
dropout, learning rate, batch size and the loss weights, with median pruning on the selection RMSE
(the validation split stays unseen: `Dataset.selection_split`).

The study lives in Optuna's storage: an SQLite file by default, or a PostgreSQL URL, where any
number of processes on any number of machines work on one study at once (Optuna's own distributed
mode: each worker asks the database for the next trial). Each trial trains in its own folder.

A trial has a wall-time budget (`TimeBudget`): the space's slow corner (3 layers of 128 units at
batch 8) costs tens of times a small layout, and such a trial once held a worker for many minutes
in silence. Over its budget, or unable to finish within it, a trial is pruned with the reason; a
trial whose loss turns NaN fails with the reason; either way the search goes on. Every epoch of
every trial is logged with its time. Workers beat a heartbeat into the storage, so a trial whose
worker was killed is marked failed by the next worker instead of staying "running" for ever.
"""

from __future__ import annotations

import logging
import os
import random
import socket
import time
import warnings
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import optuna
import sqlalchemy.exc
from optuna.trial import TrialState

from plans.learning.budget import NonFiniteLossError, OverBudgetError, TimeBudget
from plans.learning.dataset import Dataset
from plans.learning.networks import Hyperparameters
from plans.learning.pipeline import fit
from plans.learning.train import TrainSettings
from plans.models.learned import Architecture


@dataclass(frozen=True)
class TuneSettings:
    """A search: `trials` more trials by this worker on `study` in `storage`."""

    architecture: Architecture
    trials: int
    storage: str
    study: str
    max_epochs: int = 30
    patience: int = 5
    decimation: int = 5
    selection_fraction: float = 0.1
    seed: int = 0
    device: str = "cpu"
    progress: bool = False
    trial_budget_s: float = 1800.0
    """Wall time (s) one trial may take: the 30 minutes a default training run may take here."""
    heartbeat_s: int = 60
    """Seconds between a running trial's heartbeats; after three missed it counts as dead."""
    clock: Callable[[], float] = field(default=time.monotonic, repr=False)
    """Where trial budgets read the time (s); tests give their own."""

    def __post_init__(self) -> None:
        # Refused before the study is opened, so a bad request adds no trial to it.
        for name, value, least in (("trials", self.trials, 1), ("heartbeat_s", self.heartbeat_s, 1),
                                   ("max_epochs", self.max_epochs, 1),
                                   ("patience", self.patience, 1)):
            if value < least:
                raise ValueError(f"{name} must be at least {least}, got {value}")
        if not self.trial_budget_s > 0:
            raise ValueError(f"trial budget must be more than 0 s, got {self.trial_budget_s}")


# A child of Optuna's logger: the search's lines come out with Optuna's own, on stderr, in its
# format and at its verbosity.
_log = logging.getLogger(f"optuna.{__name__}")


def default_storage(out_dir: Path) -> str:
    """An SQLite file in the output folder."""
    return f"sqlite:///{(out_dir / 'optuna.db').resolve()}"


def _open_study(settings: TuneSettings, attempts: int = 5) -> optuna.Study:
    """Create the study or join it. Workers started at once on an empty database race to create
    Optuna's tables and the study; the losers see a constraint error, and simply join."""
    for attempt in range(attempts):
        try:
            with warnings.catch_warnings():
                # Heartbeats are "experimental" in Optuna 5 (since 2.9); their use here is plain.
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                storage = optuna.storages.RDBStorage(settings.storage,
                                                     heartbeat_interval=settings.heartbeat_s,
                                                     grace_period=3 * settings.heartbeat_s)
            return optuna.create_study(
                study_name=settings.study, storage=storage, direction="minimize",
                load_if_exists=True,
                sampler=optuna.samplers.TPESampler(seed=settings.seed),
                pruner=optuna.pruners.MedianPruner(n_startup_trials=3, n_warmup_steps=2),
            )
        except (sqlalchemy.exc.IntegrityError, sqlalchemy.exc.ProgrammingError):
            if attempt == attempts - 1:
                raise
            time.sleep(random.uniform(0.2, 1.0))
    raise AssertionError("unreachable")


def suggest(trial: optuna.Trial, architecture: Architecture, decimation: int) -> Hyperparameters:
    """One point of the search space."""
    layers = trial.suggest_int("layers", 1, 3)
    weights = {}
    if architecture != "blackbox":
        weights["scaling_weight"] = trial.suggest_float("scaling_weight", 1e-4, 1.0, log=True)
    if architecture == "residual":
        weights["magnitude_weight"] = trial.suggest_float("magnitude_weight", 1e-4, 1.0, log=True)
        weights["roughness_weight"] = trial.suggest_float("roughness_weight", 1e-3, 10.0,
                                                          log=True)
    return Hyperparameters(
        cell=trial.suggest_categorical("cell", ["lstm", "gru"]),
        hidden=trial.suggest_int("hidden", 8, 128, log=True),
        layers=layers,
        dropout=trial.suggest_float("dropout", 0.0, 0.5) if layers > 1 else 0.0,
        learning_rate=trial.suggest_float("learning_rate", 1e-4, 3e-2, log=True),
        batch_size=trial.suggest_categorical("batch_size", [8, 16, 32, 64, 128]),
        decimation=decimation,
        **weights,
    )


def tune(settings: TuneSettings, data: Dataset, out_dir: Path) -> optuna.Study:
    """Run this worker's trials on the (possibly shared) study; each trial's model goes to
    `out_dir/trial-<number>/model.onnx`. The objective is the best selection RMSE (m)."""
    study = _open_study(settings)

    def objective(trial: optuna.Trial) -> float:
        trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
        hyper = suggest(trial, settings.architecture, settings.decimation)
        budget = TimeBudget(settings.trial_budget_s, settings.clock)

        def report(epoch: int, selection_rmse: float) -> None:
            elapsed = budget.elapsed_s()
            _log.info(f"Trial {trial.number} epoch {epoch}/{settings.max_epochs}: selection RMSE "
                      f"{selection_rmse * 1e3:.4f} mm, {elapsed:.1f} s ({elapsed / epoch:.1f} s "
                      f"an epoch) of its {budget.seconds:g} s budget")
            trial.report(selection_rmse, epoch)
            if trial.should_prune():
                reason = (f"epoch {epoch}: selection RMSE {selection_rmse:.3g} m trails the "
                          "median")
                trial.set_user_attr("stopped", reason)
                raise optuna.TrialPruned(reason)

        train_settings = TrainSettings(settings.architecture, hyper,
                                       max_epochs=settings.max_epochs, patience=settings.patience,
                                       selection_fraction=settings.selection_fraction,
                                       seed=settings.seed, device=settings.device,
                                       progress=settings.progress)
        try:
            fitted = fit(train_settings, data, out_dir / f"trial-{trial.number:04d}",
                         name=f"{settings.study}-{trial.number}", on_epoch=report, budget=budget)
        except OverBudgetError as exc:
            trial.set_user_attr("stopped", str(exc))
            raise optuna.TrialPruned(str(exc)) from exc
        except NonFiniteLossError as exc:
            trial.set_user_attr("stopped", str(exc))
            raise
        finally:
            trial.set_user_attr("seconds", round(budget.elapsed_s(), 3))
        trial.set_user_attr("model", str(fitted.path))
        return fitted.result.best_selection_rmse_m

    # A diverging layout fails its own trial, not the worker (Optuna logs it with the reason).
    study.optimize(objective, n_trials=settings.trials, catch=(NonFiniteLossError,))
    return study


def summary(study: optuna.Study) -> dict[str, Any]:
    """The study's trials by state, why each pruned or diverged one stopped, their wall times (s)
    and the best trial; every worker's trials, when the study is shared."""
    trials = study.get_trials(deepcopy=False)
    states = Counter(t.state for t in trials)
    result: dict[str, Any] = {
        "study": study.study_name, "trials": len(trials),
        "complete": states[TrialState.COMPLETE], "pruned": states[TrialState.PRUNED],
        "failed": states[TrialState.FAIL], "running": states[TrialState.RUNNING],
        "stopped": [{"trial": t.number, "state": t.state.name.lower(),
                     "reason": t.user_attrs["stopped"]}
                    for t in trials if "stopped" in t.user_attrs],
    }
    seconds = [t.user_attrs["seconds"] for t in trials if "seconds" in t.user_attrs]
    if seconds:
        result["seconds_per_trial"] = {"mean": sum(seconds) / len(seconds), "max": max(seconds)}
    if states[TrialState.COMPLETE]:
        best = study.best_trial
        result |= {"best_trial": best.number, "best_selection_rmse_m": best.value,
                   "best_params": best.params, "best_model": best.user_attrs.get("model")}
    return result
