"""One model from data to file: train, measure on the validation split, export with its card."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from plans.learning.budget import TimeBudget
from plans.learning.dataset import Dataset
from plans.learning.evaluate import table, trial_figures
from plans.learning.export import export_onnx, make_card
from plans.learning.networks import SloshNet, predict
from plans.learning.train import EpochCallback, TrainResult, TrainSettings, train
from plans.models.learned import ModelCard

MODEL_FILE = "model.onnx"


@dataclass(frozen=True)
class Fitted:
    result: TrainResult
    card: ModelCard
    path: Path


def predict_numpy(net: SloshNet, data: Dataset, indices: np.ndarray,
                  batch_size: int = 256) -> np.ndarray:
    """η (m) of the torch model for the trials `indices`, shape (len(indices), T)."""
    net.eval()
    device = next(net.parameters()).device
    out = np.empty((indices.size, data.acc.shape[1]))
    with torch.no_grad():
        for start in range(0, indices.size, batch_size):
            rows = indices[start:start + batch_size]
            acc = torch.as_tensor(data.acc[rows], device=device)
            out[start:start + rows.size] = predict(net, data.model, acc, data.dt)["eta"].cpu()
    return out


def validation_metrics(net: SloshNet, data: Dataset) -> dict[str, float]:
    """Mean Table 1 figures (mm, %) on the validation split, the model's and the analytic one's."""
    indices = data.indices("validation")
    learned = table(trial_figures(data, indices, predict_numpy(net, data, indices)))
    analytic = table(trial_figures(data, indices, data.eta_model[indices]))
    # Table 1 units: errors in mm, P2P in %.
    metrics = {f"validation_{name}": figure["mean"] for name, figure in learned.items()}
    metrics |= {f"analytic_validation_{name}": figure["mean"] for name, figure in analytic.items()}
    return {name: value for name, value in metrics.items() if np.isfinite(value)}


def fit(settings: TrainSettings, data: Dataset, out_dir: Path, *, name: str | None = None,
        resume: bool = False, on_epoch: EpochCallback | None = None,
        budget: TimeBudget | None = None) -> Fitted:
    """Train `settings` on `data` in `out_dir` (within `budget`, if given: `train`), and export
    the best network to model.onnx."""
    result = train(settings, data, out_dir, resume=resume, on_epoch=on_epoch, budget=budget)
    metrics = validation_metrics(result.net, data)
    card = make_card(name or f"{settings.architecture}-{data.sha256[:8]}", result.net, data,
                     settings.hyper, metrics,
                     extra={"seed": settings.seed, "best_epoch": result.best_epoch,
                            "epochs_run": len(result.history),
                            "max_epochs": settings.max_epochs, "patience": settings.patience})
    path = export_onnx(result.net, card, out_dir / MODEL_FILE)
    return Fitted(result=result, card=card, path=path)
