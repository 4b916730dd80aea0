"""`labd model …`: the analytical sloshing model's modal table and simulations of recipes, and the
learned models' training, tuning and evaluation (seed §2.3).

`train` and `tune` need the `train` extra (torch, optuna); they import `plans.learning` only when
run, so the rest of labd works without it. `evaluate` needs only onnxruntime and h5py."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from labd.config import load_settings
from plans.models import MSDModel, Tank
from plans.recipe import Recipe

DEFAULT_HIDDEN = 32
BLACKBOX_HIDDEN = 64


def register(commands: argparse._SubParsersAction) -> None:
    group = commands.add_parser("model", help="the analytical sloshing model")
    sub = group.add_subparsers(dest="model_command", required=True, metavar="ACTION")

    info = sub.add_parser("info", help="print the modal table of the configured or given tank")
    _tank_options(info)
    info.set_defaults(handler=info_command)

    simulate = sub.add_parser("simulate", help="predict η for a recipe")
    simulate.add_argument("recipe", type=Path, help="recipe JSON")
    simulate.add_argument("-o", "--output", type=Path,
                          help="write t (s), a (m/s²), η (m) as CSV (.csv) or NumPy (.npy)")
    _tank_options(simulate)
    simulate.set_defaults(handler=simulate_command)

    train = sub.add_parser("train", help="train a learned model on a dataset (train extra)")
    _learning_options(train)
    train.add_argument("-o", "--output", type=Path, required=True,
                       help="folder for checkpoint.pt and model.onnx")
    train.add_argument("--name", help="model name in its card (default: architecture-datahash)")
    train.add_argument("--epochs", type=int, default=40, help="most epochs (default 40)")
    train.add_argument("--patience", type=int, default=8,
                       help="stop after this many epochs without a better selection RMSE")
    train.add_argument("--lr-patience", type=int, default=3,
                       help="halve the learning rate after this many epochs without a better "
                       "selection RMSE")
    train.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    train.add_argument("--cell", choices=("lstm", "gru"), default="gru")
    train.add_argument("--hidden", type=int,
                       help="hidden units per layer (default 32; 64 for the black box, which "
                       "carries the whole dynamics: at 32 it did not fit its training data)")
    train.add_argument("--layers", type=int, default=1)
    train.add_argument("--dropout", type=float, default=0.0)
    train.add_argument("--lr", type=float, default=3e-3, help="initial Adam learning rate")
    train.add_argument("--batch-size", type=int, default=64)
    train.add_argument("--loss", choices=("samples", "trials"), default="trials",
                       help="the mean per-trial RMSE that Table 1 reports, squared (default; "
                       "early stopping uses it too), or Eq. 12 over all samples pooled")
    train.add_argument("--scaling-weight", type=float, default=1e-4,
                       help="pull of the tuning scalings towards nominal")
    train.add_argument("--magnitude-weight", type=float, default=1e-2,
                       help="penalty on the residual's size")
    train.add_argument("--roughness-weight", type=float, default=1e-1,
                       help="penalty on the residual's change per step")
    train.set_defaults(handler=train_command)

    tune = sub.add_parser("tune", help="search hyperparameters with Optuna (train extra)")
    _learning_options(tune)
    tune.add_argument("-o", "--output", type=Path, required=True,
                      help="folder for the trials' models (and the default SQLite study)")
    tune.add_argument("--trials", type=int, required=True, help="trials this worker runs")
    tune.add_argument("--storage", help="Optuna storage URL, e.g. postgresql://user@host/db "
                      "(default: sqlite in the output folder)")
    tune.add_argument("--study", default="labd", help="study name (default labd)")
    tune.add_argument("--epochs", type=int, default=30, help="most epochs per trial")
    tune.add_argument("--patience", type=int, default=5)
    tune.add_argument("--trial-budget", type=float, default=1800.0, metavar="SECONDS",
                      help="wall time one trial may take; a trial over it, or that cannot "
                      "finish within it at its pace, is pruned with the reason (default 1800)")
    tune.set_defaults(handler=tune_command)

    evaluate = sub.add_parser("evaluate", help="seed Table 1 for learned models on a dataset")
    evaluate.add_argument("models", type=Path, nargs="+", metavar="MODEL", help="model .onnx")
    evaluate.add_argument("--data", type=Path, required=True, help="dataset (.h5)")
    evaluate.add_argument("--split", choices=("train", "validation", "all"), default="all")
    evaluate.add_argument("--csv", type=Path, help="write per-trial RMSE and P2P (seed Fig. 4)")
    evaluate.set_defaults(handler=evaluate_command)


def _tank_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--length", type=float, help="tank length L along the motion (m)")
    parser.add_argument("--width", type=float, help="tank width ℓ (m)")
    parser.add_argument("--fill-height", type=float, help="fill height h (m)")
    parser.add_argument("--modes", type=int, help="number of modes")


def _learning_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--arch", choices=("tuning", "residual", "blackbox"), required=True,
                        help="parameter tuning, residual correction or black box")
    parser.add_argument("--data", type=Path, required=True, help="dataset (.h5, labd.dataset/1)")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    parser.add_argument("--seed", type=int, default=0, help="seed of weights and shuffling")
    parser.add_argument("--decimation", type=int, default=5,
                        help="controller samples per network step (default 5: 20 ms)")
    parser.add_argument("--selection-fraction", type=float, default=0.1,
                        help="share of the training trials held out to pick the best epoch "
                        "(the validation split stays unseen; default 0.1)")
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _prepare_torch(args: argparse.Namespace) -> str:
    import torch  # the train extra, only for these commands

    from plans.learning.train import resolve_device

    if args.threads:
        torch.set_num_threads(args.threads)
    return resolve_device(args.device)


def train_command(args: argparse.Namespace) -> int:
    device = _prepare_torch(args)
    from plans.learning.dataset import load_dataset
    from plans.learning.networks import Hyperparameters
    from plans.learning.pipeline import fit
    from plans.learning.train import TrainSettings

    hidden = args.hidden
    if hidden is None:
        hidden = BLACKBOX_HIDDEN if args.arch == "blackbox" else DEFAULT_HIDDEN
    hyper = Hyperparameters(cell=args.cell, hidden=hidden, layers=args.layers,
                            dropout=args.dropout, learning_rate=args.lr,
                            batch_size=args.batch_size, decimation=args.decimation,
                            loss=args.loss,
                            scaling_weight=args.scaling_weight,
                            magnitude_weight=args.magnitude_weight,
                            roughness_weight=args.roughness_weight)
    settings = TrainSettings(args.arch, hyper, max_epochs=args.epochs, patience=args.patience,
                             lr_patience=args.lr_patience,
                             selection_fraction=args.selection_fraction, seed=args.seed,
                             device=device, progress=not args.quiet)
    fitted = fit(settings, load_dataset(args.data), args.output, name=args.name,
                 resume=args.resume)
    result = fitted.result
    print(json.dumps({"model": str(fitted.path), "best_epoch": result.best_epoch,
                      "epochs_run": len(result.history), "stopped_early": result.stopped_early,
                      "metrics": fitted.card.metrics}, indent=2))
    return 0


def tune_command(args: argparse.Namespace) -> int:
    device = _prepare_torch(args)
    from plans.learning.dataset import load_dataset
    from plans.learning.tune import TuneSettings, default_storage, summary, tune

    args.output.mkdir(parents=True, exist_ok=True)
    settings = TuneSettings(args.arch, trials=args.trials,
                            storage=args.storage or default_storage(args.output),
                            study=args.study, max_epochs=args.epochs, patience=args.patience,
                            decimation=args.decimation,
                            selection_fraction=args.selection_fraction, seed=args.seed,
                            device=device, progress=not args.quiet,
                            trial_budget_s=args.trial_budget)
    study = tune(settings, load_dataset(args.data), args.output)
    print(json.dumps(summary(study), indent=2))
    return 0


def evaluate_command(args: argparse.Namespace) -> int:
    from plans.learning.dataset import load_dataset
    from plans.learning.evaluate import (
        format_tables,
        table,
        trial_figures,
        write_trial_csv,
    )
    from plans.models.learned import LearnedModel

    data = load_dataset(args.data)
    indices = data.indices(None if args.split == "all" else args.split)
    acc = data.acc[indices]
    per_model = [("analytic", trial_figures(data, indices, data.eta_model[indices]))]
    for path in args.models:
        model = LearnedModel.load(path, tank=data.tank, fluid=data.fluid, dt=data.dt)
        per_model.append((model.name, trial_figures(data, indices, model.simulate(acc, data.dt))))
    print(f"{data.path.name}: {indices.size} trials ({args.split})")
    print(format_tables({name: table(figures) for name, figures in per_model}))
    if args.csv is not None:
        write_trial_csv(args.csv, data, indices, per_model)
    return 0


def model_from_args(args: argparse.Namespace) -> MSDModel:
    """The configured model, with any tank dimension or mode count given on the command line."""
    settings = load_settings(args.config)
    tank_overrides = {k: v for k, v in (("length", args.length), ("width", args.width),
                                         ("fill_height", args.fill_height)) if v is not None}
    tank = Tank(**{**settings.tank.model_dump(), **tank_overrides})
    model = settings.msd_model()
    return MSDModel(tank=tank, fluid=model.fluid, n_modes=args.modes or model.n_modes,
                    c1=model.c1, n1=model.n1, g=model.g)


def modal_table(model: MSDModel) -> str:
    """The modal table as aligned text: f (Hz), ζ, m_n/m_F and the η gain per mode."""
    t = model.tank
    lines = [
        f"tank L = {t.length * 1e3:.1f} mm, ℓ = {t.width * 1e3:.1f} mm,"
        f" h = {t.fill_height * 1e3:.1f} mm; m_F = {model.m_fluid * 1e3:.2f} g,"
        f" m_0 = {model.m_rigid * 1e3:.2f} g",
        f"{'mode':>4}  {'f (Hz)':>8}  {'ω (rad/s)':>9}  {'ζ':>7}  {'m_n/m_F':>8}"
        f"  {'η_n/x_n':>8}",
    ]
    for n in range(model.n_modes):
        lines.append(
            f"{n:>4}  {model.frequency[n]:8.3f}  {model.omega[n]:9.3f}  {model.zeta[n]:7.4f}"
            f"  {model.mass_ratio[n]:8.5f}  {model.eta_gain[n]:8.5f}"
        )
    return "\n".join(lines)


def info_command(args: argparse.Namespace) -> int:
    print(modal_table(model_from_args(args)))
    return 0


def simulate_command(args: argparse.Namespace) -> int:
    model = model_from_args(args)
    settings = load_settings(args.config)
    recipe = Recipe.load(args.recipe, limits=settings.limits)
    _, _, acc = recipe.arrays
    tail = np.zeros(round(recipe.settle_s / recipe.dt))
    acc_full = np.concatenate([acc, tail])
    eta = model.simulate(acc_full, recipe.dt)
    motion = eta[: recipe.n_samples]
    residual = eta[recipe.n_samples:] if tail.size else eta[-1:]
    summary = {
        "recipe": recipe.name,
        "duration_s": recipe.duration,
        "distance_m": recipe.distance,
        "peak_eta_m": float(np.max(np.abs(eta))),
        "peak_eta_motion_m": float(np.max(np.abs(motion))),
        "residual_eta_m": float(np.max(np.abs(residual))),
        "settle_window_s": recipe.settle_s,
    }
    print(json.dumps(summary, indent=2))
    if args.output is not None:
        t = np.arange(acc_full.size) * recipe.dt
        table = np.column_stack([t, acc_full, eta])
        if args.output.suffix == ".npy":
            np.save(args.output, table)
        else:
            np.savetxt(args.output, table, delimiter=",", header="t_s,a_mps2,eta_m", comments="")
    return 0
