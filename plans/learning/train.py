"""Training one learned model on a dataset's train split, early-stopped on a selection split.

The loss is the seed's Eq. 12, the mean squared error between predicted and measured η over the
valid samples (η in units of `networks.eta_scale`, so it is of order one), plus the architecture's
regularisation. A selection split carved from the training trials (`Dataset.selection_split`)
picks the best epoch, lowers the learning rate when it stalls and stops the run; the validation
split is never looked at here, so the figures reported on it are of unseen trajectories.

Every epoch ends with a checkpoint; a run resumed from it replays the same batches (the shuffle is
seeded per epoch, and torch's RNG state is saved), so it continues where it stopped.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from plans.learning.budget import NonFiniteLossError, TimeBudget
from plans.learning.dataset import Dataset
from plans.learning.networks import Hyperparameters, SloshNet, eta_scale, predict, regularisation
from plans.models.learned import Architecture

CHECKPOINT = "checkpoint.pt"

EpochCallback = Callable[[int, float], None]
"""Called after each epoch with (epoch, selection RMSE in m); it may raise to stop the run
(Optuna's pruning does)."""

GRADIENT_CLIP = 1.0
"""Largest gradient norm of a step: one violent batch must not undo the recurrent weights."""
RMSE_FLOOR = 1e-6
"""Normalised η: keeps the per-trial loss's square root differentiable at a perfect fit."""
LR_FACTOR = 0.5
"""The learning rate is multiplied by this after `lr_patience` epochs without a better epoch."""


@dataclass(frozen=True)
class TrainSettings:
    """One training run: architecture, hyperparameters, stopping rule, seed and device."""

    architecture: Architecture
    hyper: Hyperparameters = field(default_factory=Hyperparameters)
    max_epochs: int = 40
    patience: int = 8
    lr_patience: int = 3
    selection_fraction: float = 0.1
    seed: int = 0
    device: str = "cpu"
    progress: bool = True


@dataclass
class TrainResult:
    """The best network (by selection RMSE) and the per-epoch history."""

    net: SloshNet
    best_epoch: int
    best_selection_rmse_m: float
    history: list[dict[str, float]]
    stopped_early: bool


def resolve_device(choice: str) -> str:
    """`auto` → cuda when torch sees a GPU, else cpu; `cuda` without one is an error."""
    if choice == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if choice == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: torch sees no CUDA device")
    if choice not in ("cpu", "cuda"):
        raise ValueError(f"device must be auto, cpu or cuda, got {choice!r}")
    return choice


class _Split:
    """One split's tensors on the device: acceleration (m/s²), η and mask."""

    def __init__(self, data: Dataset, indices: np.ndarray, device: str) -> None:
        if indices.size == 0:
            raise ValueError(f"{data.path}: the split to train or validate on is empty")
        self.indices = indices
        self.acc = torch.as_tensor(data.acc[indices], device=device)
        self.eta = torch.as_tensor(data.eta[indices], device=device)
        valid = np.arange(data.acc.shape[1])[None, :] < data.n_valid[indices, None]
        self.mask = torch.as_tensor(data.mask[indices] & valid, device=device)


def _masked_mse(predicted: torch.Tensor, measured: torch.Tensor, mask: torch.Tensor,
                per_trial: bool = False) -> torch.Tensor:
    """Eq. 12 over the valid samples; `per_trial`: the square of the mean of each trial's RMSE
    instead, the RMSE that Table 1 averages, in which a small trial counts as much as a large
    one (pooled samples let the large industrial motions choose the fit)."""
    weights = mask.to(predicted.dtype)
    squared = (predicted - measured) ** 2 * weights
    if not per_trial:
        return squared.sum() / weights.sum().clamp(min=1.0)
    rmse = torch.sqrt(squared.sum(-1) / weights.sum(-1).clamp(min=1.0) + RMSE_FLOOR**2)
    return rmse.mean() ** 2


def _data_losses(outputs: dict[str, torch.Tensor], measured: torch.Tensor, mask: torch.Tensor,
                 scale: float, per_trial: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """(Eq. 12 of the prediction, the data term to minimise), η in units of `scale` (m).

    For the residual the two differ: its tuned model must stand on its own, so the scalings are
    fitted by Eq. 12 of the tuned η alone, and the correction by Eq. 12 of the sum with the tuned
    η held fixed. Trained jointly through the sum, the flexible correction took over part of the
    transport delay, which it reproduces less well than the exact kernel (peaks came out high).
    """
    eta = outputs["eta"] / scale
    eq12 = _masked_mse(eta, measured, mask, per_trial)
    if "eta_tuned" not in outputs:
        return eq12, eq12
    tuned = outputs["eta_tuned"] / scale
    corrected = tuned.detach() + (eta - tuned)
    return eq12, (_masked_mse(tuned, measured, mask, per_trial)
                  + _masked_mse(corrected, measured, mask, per_trial))


def evaluate_rmse(net: SloshNet, data: Dataset, split: _Split, batch_size: int,
                  per_trial: bool = False) -> float:
    """RMSE (m) over every valid sample of `split`, or with `per_trial` the mean of each trial's
    RMSE; the network in eval mode."""
    net.eval()
    squared, count, trial_rmse = 0.0, 0.0, []
    with torch.no_grad():
        for start in range(0, split.acc.shape[0], batch_size):
            rows = slice(start, start + batch_size)
            eta = predict(net, data.model, split.acc[rows], data.dt)["eta"]
            weights = split.mask[rows].to(eta.dtype)
            errors = (eta - split.eta[rows]) ** 2 * weights
            squared += float(errors.sum())
            count += float(weights.sum())
            trial_rmse += torch.sqrt(errors.sum(-1) / weights.sum(-1).clamp(min=1.0)).tolist()
    if per_trial:
        return float(np.mean(trial_rmse))
    return math.sqrt(squared / max(count, 1.0))


def build_net(settings: TrainSettings, data: Dataset) -> SloshNet:
    torch.manual_seed(settings.seed)
    net = SloshNet(settings.architecture, settings.hyper, eta_scale(data.model))
    return net.to(settings.device)


def _identity(settings: TrainSettings, data: Dataset) -> dict[str, Any]:
    return {"architecture": settings.architecture, "hyper": settings.hyper.model_dump(),
            "seed": settings.seed, "selection_fraction": settings.selection_fraction,
            "dataset_sha256": data.sha256}


def train(settings: TrainSettings, data: Dataset, out_dir: Path, *, resume: bool = False,
          on_epoch: EpochCallback | None = None, budget: TimeBudget | None = None) -> TrainResult:
    """Train until `max_epochs` or `patience` epochs without a better selection RMSE.

    A checkpoint is written to `out_dir/checkpoint.pt` after every epoch. With `resume`, training
    continues from it (refused if it was made with other settings or data). With a `budget`, the
    run raises `OverBudgetError` once it cannot finish within it; a NaN or infinite loss raises
    `NonFiniteLossError` at the batch where it appears.
    """
    if budget is not None:
        budget.start()
    out_dir.mkdir(parents=True, exist_ok=True)
    h = settings.hyper
    per_trial = h.loss == "trials"
    fit_indices, selection_indices = data.selection_split(settings.selection_fraction)
    train_split = _Split(data, fit_indices, settings.device)
    selection = _Split(data, selection_indices, settings.device)
    net = build_net(settings, data)
    optimiser = torch.optim.Adam(net.parameters(), lr=h.learning_rate)
    schedule = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimiser, factor=LR_FACTOR, patience=settings.lr_patience)
    scale = float(net.eta_scale)
    history: list[dict[str, float]] = []
    best = {"rmse": math.inf, "epoch": -1, "state": _state_copy(net)}
    bad_epochs = 0
    start_epoch = 0
    checkpoint_path = out_dir / CHECKPOINT
    if resume:
        checkpoint = torch.load(checkpoint_path, map_location=settings.device, weights_only=False)
        if checkpoint["identity"] != _identity(settings, data):
            raise ValueError(f"{checkpoint_path}: made with other settings or data; checkpoint "
                             f"{checkpoint['identity']}, now {_identity(settings, data)}")
        net.load_state_dict(checkpoint["net"])
        optimiser.load_state_dict(checkpoint["optimiser"])
        schedule.load_state_dict(checkpoint["schedule"])
        torch.set_rng_state(checkpoint["torch_rng"].cpu())  # map_location moved it
        history, best, bad_epochs = checkpoint["history"], checkpoint["best"], checkpoint["bad"]
        start_epoch = len(history)

    n_train = train_split.acc.shape[0]
    stopped_early = bad_epochs >= settings.patience
    if settings.progress:
        tqdm.write(f"{n_train} training, {selection.acc.shape[0]} selection trajectories "
                   f"(the {data.split_counts()['validation']} of validation are kept unseen); "
                   f"selection RMSE of the analytic model "
                   f"{_analytic_rmse(data, selection, per_trial) * 1e3:.4f} mm")
    for epoch in range(start_epoch, settings.max_epochs):
        if stopped_early:
            break
        net.train()
        order = np.random.default_rng([settings.seed, epoch]).permutation(n_train)
        batches = [order[i:i + h.batch_size] for i in range(0, n_train, h.batch_size)]
        bar = tqdm(batches, desc=f"epoch {epoch + 1}/{settings.max_epochs}", unit="batch",
                   leave=False, disable=not settings.progress)
        data_loss_sum, reg_sum = 0.0, 0.0
        for batch, rows in enumerate(bar, start=1):
            index = torch.as_tensor(rows, device=settings.device)
            outputs = predict(net, data.model, train_split.acc[index], data.dt)
            data_loss, fit_loss = _data_losses(outputs, train_split.eta[index] / scale,
                                               train_split.mask[index], scale, per_trial)
            reg = regularisation(net, outputs, h)
            loss = fit_loss + reg
            if not torch.isfinite(loss):
                # Past this point every weight would turn NaN and the run would idle to its end.
                raise NonFiniteLossError(
                    f"epoch {epoch + 1}, batch {batch}/{len(batches)}: the training loss is "
                    f"{loss.item()} (learning rate {optimiser.param_groups[0]['lr']:.3g})")
            optimiser.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), GRADIENT_CLIP)
            optimiser.step()
            data_loss_sum += data_loss.item() * len(rows)
            reg_sum += reg.item() * len(rows)
            bar.set_postfix(eq12=f"{data_loss.item():.4f}", reg=f"{reg.item():.4f}")
            if budget is not None:
                budget.check_batch(epoch + 1, batch, len(batches))
        selection_rmse = evaluate_rmse(net, data, selection, max(h.batch_size, 64), per_trial)
        if not math.isfinite(selection_rmse):
            raise NonFiniteLossError(f"epoch {epoch + 1}: the selection RMSE is {selection_rmse}")
        record = {"epoch": epoch + 1, "train_loss": data_loss_sum / n_train,
                  "train_regularisation": reg_sum / n_train, "selection_rmse_m": selection_rmse,
                  "learning_rate": optimiser.param_groups[0]["lr"]}
        history.append(record)
        schedule.step(selection_rmse)
        if selection_rmse < best["rmse"]:
            best = {"rmse": selection_rmse, "epoch": epoch + 1, "state": _state_copy(net)}
            bad_epochs = 0
        else:
            bad_epochs += 1
        stopped_early = bad_epochs >= settings.patience
        if settings.progress:
            tqdm.write(f"epoch {epoch + 1}: Eq.12 loss {record['train_loss']:.5f}, "
                       f"regularisation {record['train_regularisation']:.5f}, "
                       f"selection RMSE {selection_rmse * 1e3:.4f} mm, "
                       f"lr {record['learning_rate']:.2g}"
                       + (" (best)" if best["epoch"] == epoch + 1 else ""))
        torch.save({"identity": _identity(settings, data), "net": net.state_dict(),
                    "optimiser": optimiser.state_dict(), "schedule": schedule.state_dict(),
                    "torch_rng": torch.get_rng_state(), "history": history, "best": best,
                    "bad": bad_epochs}, checkpoint_path)
        if on_epoch is not None:
            on_epoch(epoch + 1, selection_rmse)
        if budget is not None and not stopped_early:
            # Early stopping cannot end the run before `patience` epochs without a better one.
            budget.check_epoch(epoch + 1 - start_epoch,
                               min(settings.max_epochs - epoch - 1, settings.patience - bad_epochs))

    net.load_state_dict(best["state"])
    net.eval()
    return TrainResult(net=net, best_epoch=int(best["epoch"]),
                       best_selection_rmse_m=float(best["rmse"]), history=history,
                       stopped_early=stopped_early)


def _analytic_rmse(data: Dataset, split: _Split, per_trial: bool) -> float:
    """RMSE (m) of the dataset's analytic prediction over the split's valid samples: the figure
    the selection RMSE of each epoch is to beat."""
    model = torch.as_tensor(data.eta_model[split.indices], device=split.eta.device)
    return math.sqrt(float(_masked_mse(model, split.eta, split.mask, per_trial)))


def _state_copy(net: SloshNet) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in net.state_dict().items()}
