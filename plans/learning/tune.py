"""Hyperparameter search with Optuna over the seed's space (§2.3): layer type, hidden size, layers,
dropout, learning rate, batch size and the loss weights, with median pruning on the selection RMSE
(the validation split stays unseen: `Dataset.selection_split`).

The study lives in Optuna's storage: an SQLite file by default, or a PostgreSQL URL, where any
number of processes on any number of machines work on one study at once (Optuna's own distributed
mode: each worker asks the database for the next trial). Each trial trains in its own folder.
"""

from __future__ import annotations

import os
import random
import socket
import time
from dataclasses import dataclass
from pathlib import Path

import optuna
import sqlalchemy.exc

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


def default_storage(out_dir: Path) -> str:
    """An SQLite file in the output folder."""
    return f"sqlite:///{(out_dir / 'optuna.db').resolve()}"


def _open_study(settings: TuneSettings, attempts: int = 5) -> optuna.Study:
    """Create the study or join it. Workers started at once on an empty database race to create
    Optuna's tables and the study; the losers see a constraint error, and simply join."""
    for attempt in range(attempts):
        try:
            return optuna.create_study(
                study_name=settings.study, storage=settings.storage, direction="minimize",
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

        def report(epoch: int, selection_rmse: float) -> None:
            trial.report(selection_rmse, epoch)
            if trial.should_prune():
                raise optuna.TrialPruned(f"epoch {epoch}: selection RMSE {selection_rmse:.3g} m")

        fitted = fit(TrainSettings(settings.architecture, hyper, max_epochs=settings.max_epochs,
                                   patience=settings.patience,
                                   selection_fraction=settings.selection_fraction,
                                   seed=settings.seed,
                                   device=settings.device, progress=settings.progress),
                     data, out_dir / f"trial-{trial.number:04d}",
                     name=f"{settings.study}-{trial.number}", on_epoch=report)
        trial.set_user_attr("model", str(fitted.path))
        return fitted.result.best_selection_rmse_m

    study.optimize(objective, n_trials=settings.trials)
    return study
