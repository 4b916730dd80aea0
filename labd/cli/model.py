"""`labd model …`: the analytical sloshing model's modal table and simulations of recipes."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from labd.config import load_settings
from plans.models import MSDModel, Tank
from plans.recipe import Recipe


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


def _tank_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--length", type=float, help="tank length L along the motion (m)")
    parser.add_argument("--width", type=float, help="tank width ℓ (m)")
    parser.add_argument("--fill-height", type=float, help="fill height h (m)")
    parser.add_argument("--modes", type=int, help="number of modes")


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
