"""`labd plan …`: make recipes (standard profiles, input shaping, optimal control), acquisition
campaigns, and export the recipe schema.

Each sub-command is one `configure_<name>(parser)` function, which adds its options and sets
its handler, plus one `add_parser` line in `register`. `summarize` and `print_summary` are
shared, so every planner reports a recipe the same way.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from labd.config import load_settings
from labd.datasets.generate import estimate, generate_recipes, write_campaign
from plans import ocp, profiles
from plans.acquisition import SEED_MIX, Mix
from plans.campaign import CampaignPolicy
from plans.kinds import KINDS, kind_of
from plans.models import MSDModel
from plans.recipe import Limits, Recipe, json_schema
from plans.shaping import SHAPERS, for_modes, peaks, shape, time_scaled

PROFILE_KINDS = ("trapezoid", "scurve", "cycloidal", "harmonic", "poly345", "poly4567",
                 "spline", "impulsive")


def register(commands: argparse._SubParsersAction) -> None:
    group = commands.add_parser("plan", help="make recipes: motion profiles and input shaping")
    sub = group.add_subparsers(dest="plan_command", required=True, metavar="ACTION")
    configure_profile(sub.add_parser("profile", help="a standard profile, optionally shaped"))
    configure_schema(sub.add_parser("schema", help="print the recipe JSON Schema"))
    configure_optimal(sub.add_parser("optimal", help="optimal control on the sloshing model"))
    configure_campaign(sub.add_parser("campaign", help="an acquisition campaign (seed mix)"))


# ---- shared by every planner --------------------------------------------------------------

def limits_from_args(args: argparse.Namespace) -> Limits:
    """The configured limits with any --a-max, --j-max or --v-max given on the command line."""
    limits = load_settings(args.config).limits
    overrides = {k: getattr(args, k) for k in ("a_max", "j_max", "v_max")
                 if getattr(args, k, None) is not None}
    return Limits(**{**limits.model_dump(), **overrides})


def add_limit_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--a-max", type=float, help="override the |a| limit (m/s²)")
    parser.add_argument("--j-max", type=float, help="override the |jerk| limit (m/s³)")
    parser.add_argument("--v-max", type=float, help="override the |v| limit (m/s)")


def summarize(recipe: Recipe, model: MSDModel) -> dict[str, Any]:
    """Duration, peaks and the model's predicted peak and residual η of a recipe.

    Residual η is the largest |η| in the settle window (recipe.settle_s after the last sample).
    """
    _, _, a = recipe.arrays
    window = round(recipe.settle_s / recipe.dt)
    eta = model.simulate(np.concatenate([a, np.zeros(window)]), recipe.dt)
    residual = eta[recipe.n_samples:] if window else eta[-1:]
    motion = peaks(recipe)
    return {
        "name": recipe.name,
        "duration_s": recipe.duration,
        "distance_m": recipe.distance,
        "peak_v_mps": motion["v_max"],
        "peak_a_mps2": motion["a_max"],
        "peak_jerk_mps3": motion["j_max"],
        "predicted_eta_peak_m": float(np.max(np.abs(eta))),
        "predicted_eta_residual_m": float(np.max(np.abs(residual))),
        "settle_window_s": recipe.settle_s,
        "model_modes": model.n_modes,
    }


def with_prediction(recipe: Recipe, model: MSDModel, summary: dict[str, Any]) -> Recipe:
    """The recipe with the model and its predicted η recorded in meta."""
    meta = {**recipe.meta,
            "model": {"kind": "msd", "tank": model.tank.model_dump(), "n_modes": model.n_modes,
                      "c1": model.c1, "n1": model.n1},
            "predicted_eta_peak": summary["predicted_eta_peak_m"],
            "predicted_eta_residual": summary["predicted_eta_residual_m"]}
    return recipe.model_copy(update={"meta": meta})


def print_summary(summary: dict[str, Any], as_json: bool = False) -> None:
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    print(f"{summary['name']}: {summary['distance_m'] * 1e3:.1f} mm in "
          f"{summary['duration_s']:.3f} s")
    print(f"  peak |v| {summary['peak_v_mps']:.3f} m/s, |a| {summary['peak_a_mps2']:.3f} m/s², "
          f"|jerk| {summary['peak_jerk_mps3']:.1f} m/s³")
    print(f"  predicted η ({summary['model_modes']} modes): peak "
          f"{summary['predicted_eta_peak_m'] * 1e3:.2f} mm, residual "
          f"{summary['predicted_eta_residual_m'] * 1e3:.2f} mm over the next "
          f"{summary['settle_window_s']:g} s")


def concise(exc: ValidationError) -> str:
    """A recipe validation error as one line per problem, without echoing the input."""
    parts = []
    for error in exc.errors():
        where = ".".join(str(p) for p in error["loc"])
        parts.append(f"{where}: {error['msg']}" if where else error["msg"])
    return "; ".join(parts)


def save_if_asked(recipe: Recipe, output: Path | None) -> None:
    if output is None:
        return
    recipe.save(output)
    print(f"wrote {output}")


def add_mix_options(parser: argparse.ArgumentParser) -> None:
    """--mix, --count, --seed and --share: an acquisition campaign drawn by `plans.acquisition`."""
    parser.add_argument("--mix", choices=["seed"], help="draw the seed's mix of profiles (§2.3)")
    parser.add_argument("--count", type=int, default=9822, help="trials (default 9822)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--share", action="append", default=[], metavar="KIND=SHARE",
                        help=f"change one kind's share of the mix (kinds: {', '.join(KINDS)})")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes making the optimised recipes (default 1)")


def mix_from_args(args: argparse.Namespace) -> Mix:
    shares = SEED_MIX.shares()
    for text in args.share:
        kind, _, value = text.partition("=")
        if kind not in shares:
            raise ValueError(f"--share {text!r}: unknown kind {kind!r}; kinds are "
                             f"{', '.join(KINDS)}")
        try:
            shares[kind] = float(value)
        except ValueError:
            raise ValueError(f"--share {text!r}: SHARE must be a number") from None
    return Mix.model_validate(shares)


def progress_printer(label: str) -> Callable[[int, int], None]:
    """A progress callback printing to stderr about every 5 %."""
    started = time.monotonic()

    def report(done: int, total: int) -> None:
        if done == total or done % max(1, total // 20) == 0:
            print(f"  {label}: {done}/{total} ({time.monotonic() - started:.0f} s)",
                  file=sys.stderr, flush=True)
    return report


# ---- labd plan profile --------------------------------------------------------------------

def configure_profile(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("kind", choices=PROFILE_KINDS, help="profile family")
    parser.add_argument("--distance", type=float, required=True, help="net displacement (m)")
    parser.add_argument("--duration", type=float,
                        help="motion time (s); optional for scurve (default: time-optimal)")
    parser.add_argument("--accel-fraction", type=float,
                        help="trapezoid: share of the duration spent accelerating (0, 0.5]; "
                             "default: reach a_max")
    parser.add_argument("--step", action="store_true",
                        help="trapezoid: strict steps in acceleration (needs a raised --j-max)")
    parser.add_argument("--waypoint", action="append", default=[], metavar="TAU,SIGMA",
                        help="spline: at time TAU·duration be at SIGMA·distance (repeatable)")
    parser.add_argument("--levels", help="impulsive: comma-separated relative plateau levels")
    shapers = "; ".join(f"{s.name}, {s.summary} ({s.impulses} impulses, {s.delay_periods:g}"
                        f" damped periods, ζ ≤ {s.max_zeta:g})" for s in SHAPERS.values())
    parser.add_argument("--shaper", choices=sorted(SHAPERS),
                        help=f"input shaper to apply: {shapers}")
    parser.add_argument("--modes", type=int, default=1,
                        help="shape the first N sloshing modes (convolved shapers; default 1)")
    parser.add_argument("--time-scaled", action="store_true",
                        help="compress the base so the shaped motion keeps the duration")
    parser.add_argument("--name", help="recipe name (default: from the profile)")
    parser.add_argument("--settle", type=float, default=1.0,
                        help="recording time after the motion, also the residual window (s)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("-o", "--output", type=Path, help="write the recipe JSON here")
    add_limit_options(parser)
    parser.set_defaults(handler=profile_command)


def _profile_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    kwargs: dict[str, Any] = {"distance": args.distance}
    if args.kind != "scurve" or args.duration is not None:
        if args.duration is None:
            raise ValueError(f"--duration is required for {args.kind}")
        kwargs["duration"] = args.duration
    if args.kind == "trapezoid":
        kwargs["accel_fraction"] = args.accel_fraction
        kwargs["step"] = args.step
    elif args.accel_fraction is not None or args.step:
        raise ValueError("--accel-fraction and --step apply to the trapezoid only")
    if args.kind == "spline":
        kwargs["waypoints"] = [_pair(text) for text in args.waypoint]
    if args.kind == "impulsive":
        if not args.levels:
            raise ValueError("impulsive needs --levels, e.g. --levels 1,-0.5,0.8,-1")
        kwargs["levels"] = [float(x) for x in args.levels.split(",")]
    return kwargs


def _pair(text: str) -> tuple[float, float]:
    try:
        tau, sigma = (float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"--waypoint must be TAU,SIGMA (two numbers), got {text!r}") from None
    return tau, sigma


def build_profile(args: argparse.Namespace, model: MSDModel, limits: Limits) -> Recipe:
    """The recipe that `labd plan profile` describes, shaped and time-scaled as asked."""
    if args.modes < 1 or args.modes > model.n_modes:
        raise ValueError(f"--modes must be between 1 and the model's {model.n_modes} modes, "
                         f"got {args.modes}")
    if args.time_scaled and args.shaper is None:
        raise ValueError("--time-scaled needs a --shaper")
    if not (math.isfinite(args.settle) and 0 <= args.settle <= 60):
        raise ValueError(f"--settle must be between 0 and 60 s, got {args.settle}")
    generator = profiles.GENERATORS[args.kind]
    kwargs = _profile_kwargs(args)
    base = generator(**kwargs, limits=limits, name=args.name, settle_s=args.settle)
    if args.shaper is None:
        return base
    shaper = for_modes(args.shaper, model.omega[: args.modes], model.zeta[: args.modes])
    if args.time_scaled:
        return time_scaled(base, shaper, limits=limits)
    return shape(base, shaper, limits=limits, name=args.name)


def profile_command(args: argparse.Namespace) -> int:
    model = load_settings(args.config).msd_model()
    limits = limits_from_args(args)
    try:
        recipe = build_profile(args, model, limits)
    except ValidationError as exc:
        raise ValueError(f"the recipe breaks a limit: {concise(exc)}") from None
    summary = summarize(recipe, model)
    recipe = with_prediction(recipe, model, summary)
    print_summary(summary, as_json=args.json)
    save_if_asked(recipe, args.output)
    return 0


# ---- labd plan schema ---------------------------------------------------------------------

def configure_schema(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", type=Path, help="write the schema here")
    parser.set_defaults(handler=schema_command)


def schema_command(args: argparse.Namespace) -> int:
    text = json.dumps(json_schema(), indent=2)
    if args.output is None:
        sys.stdout.write(text + "\n")
    else:
        args.output.write_text(text + "\n")
        print(f"wrote {args.output}")
    return 0


# ---- labd plan optimal --------------------------------------------------------------------

def configure_optimal(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--goal", required=True, choices=[g.value for g in ocp.Goal],
                        help="time: shortest move; slosh: least slosh in --duration; mixing: "
                             "most surface motion in --duration")
    parser.add_argument("--distance", type=float, default=0.6, help="net displacement (m)")
    parser.add_argument("--duration", type=float,
                        help="motion time (s), required for slosh and mixing; with --hybrid "
                             "the total including the shaper's delay")
    parser.add_argument("--eta-max", type=float, default=0.005,
                        help="|η| limit over the motion and the settle window (m)")
    parser.add_argument("--no-eta-limit", action="store_true",
                        help="drop the |η| limit (goals time and slosh)")
    parser.add_argument("--settle", type=float, default=1.0,
                        help="window after the motion where |η| ≤ eta-max must hold (s)")
    parser.add_argument("--hybrid", choices=["zv"],
                        help="optimise through a ZV shaper of the first mode (seed §4.4)")
    parser.add_argument("--weights", metavar="ETA,RATE,JERK",
                        help="weights of the slosh cost J (default 1,0.1,0.001)")
    parser.add_argument("--model", type=Path, metavar="MODEL.onnx",
                        help="plan on this learned model (`labd model train`), goals time and "
                             "slosh: fixed-point iteration for a tuning model, sequential "
                             "convex programming for a residual or black-box one")
    parser.add_argument("--compare", type=Path, nargs="+", default=[], metavar="MODEL.onnx",
                        help="with --model: also report these models' predicted peak")
    parser.add_argument("--name", help="recipe name (default: from the goal and duration)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("-o", "--output", type=Path, help="write the recipe JSON here")
    add_limit_options(parser)
    parser.set_defaults(handler=optimal_command)


def optimal_command(args: argparse.Namespace) -> int:
    model = load_settings(args.config).msd_model()
    weights = {}
    if args.weights:
        try:
            weights = dict(zip(("eta", "eta_rate", "jerk"),
                               (float(x) for x in args.weights.split(",")), strict=True))
        except ValueError:
            raise ValueError(f"--weights must be three numbers ETA,RATE,JERK, got "
                             f"{args.weights!r}") from None
    try:
        problem = ocp.OCPProblem(
            goal=args.goal, distance=args.distance, duration=args.duration,
            eta_max=None if args.no_eta_limit else args.eta_max, settle=args.settle,
            hybrid=args.hybrid, weights=weights, limits=limits_from_args(args), model=model)
    except ValidationError as exc:
        raise ValueError(f"invalid optimal-control request: {concise(exc)}") from None
    if args.model is not None:
        return learned_optimal(problem, args)
    if args.compare:
        raise ValueError("--compare needs --model (the learned model to plan on)")
    recipe = ocp.plan(problem, name=args.name)
    summary = summarize(recipe, model)
    summary["solver"] = {key: recipe.meta[key] for key in
                         ("solver", "status", "iterations", "solve_time_s", "objective")}
    print_summary(summary, as_json=args.json)
    if not args.json:
        solver = summary["solver"]
        print(f"  {solver['solver']}: {solver['status']}, {solver['iterations']} iterations, "
              f"{solver['solve_time_s']:.3f} s, objective {solver['objective']:.6g}")
    save_if_asked(recipe, args.output)
    return 0


def learned_optimal(problem: ocp.OCPProblem, args: argparse.Namespace) -> int:
    """`labd plan optimal --model`: plan on a learned model, report its iterations and every
    model's predicted peak for the final profile."""
    # Imported here: onnxruntime is heavy, and only this path needs it.
    from plans.models.learned import LearnedModel
    from plans.ocp.learned import plan_on_learned

    station = {"tank": problem.model.tank, "fluid": problem.model.fluid, "dt": problem.dt}
    model = LearnedModel.load(args.model, **station)
    compare = tuple(LearnedModel.load(path, **station) for path in args.compare)
    result = plan_on_learned(problem, model, name=args.name, compare=compare)
    summary = summarize(result.recipe, problem.model)
    summary["learned"] = {"model": model.name, "architecture": model.card.architecture,
                          "method": result.method, "converged": result.converged,
                          "iterations": len(result.iterations),
                          "planning_time_s": result.planning_time_s,
                          "predicted_peaks_m": result.peaks_m}
    print_summary(summary, as_json=args.json)
    if not args.json:
        learned = summary["learned"]
        print(f"  planned on {model.name} ({model.card.architecture}): {result.method}, "
              f"{learned['iterations']} iterations, "
              f"{'converged' if result.converged else 'NOT converged'}, "
              f"{result.planning_time_s:.2f} s")
        for name, peak in result.peaks_m.items():
            print(f"  predicted peak |η| by {name}: {peak * 1e3:.2f} mm")
    save_if_asked(result.recipe, args.output)
    return 0


# ---- labd plan campaign -------------------------------------------------------------------

def configure_campaign(parser: argparse.ArgumentParser) -> None:
    add_mix_options(parser)
    parser.add_argument("--record", type=float, default=6.0,
                        help="recording per trial, motion plus settle (s; default 6, the "
                             "dataset window)")
    parser.add_argument("--name", help="campaign name (default acq-seed-SEED)")
    parser.add_argument("-o", "--output", type=Path, required=True,
                        help="directory for campaign.toml and recipes/")
    parser.add_argument("--force", action="store_true", help="replace an existing campaign")
    parser.set_defaults(handler=campaign_command)


def campaign_command(args: argparse.Namespace) -> int:
    if args.mix is None:
        raise ValueError("--mix is required (the only mix is 'seed')")
    if not (math.isfinite(args.record) and 1.0 <= args.record <= 60.0):
        raise ValueError(f"--record must be between 1 and 60 s, got {args.record}")
    settings = load_settings(args.config)
    model = settings.msd_model()
    name = args.name or f"acq-seed-{args.seed}"
    target = args.output / "campaign.toml"
    if target.exists() and not args.force:  # before hours of planning, not after
        raise FileExistsError(f"{target} already exists; pass --force to replace it")
    recipes = generate_recipes(args.count, args.seed, model, mix=mix_from_args(args),
                               limits=settings.limits, record_s=args.record,
                               workers=args.workers, progress=progress_printer("recipes"))
    policy = CampaignPolicy()
    path = write_campaign(recipes, args.output, name, policy=policy, force=args.force)
    roi = settings.camera.roi
    cost = estimate(recipes, model, policy, roi.width * roi.height, settings.camera.frame_rate)
    kinds: dict[str, int] = {}
    for recipe in recipes:
        kinds[kind_of(recipe)] = kinds.get(kind_of(recipe), 0) + 1
    print(f"wrote {path}: {len(recipes)} recipes ("
          + ", ".join(f"{k} {v}" for k, v in sorted(kinds.items())) + ")")
    hours = {key: getattr(cost, key) / 3600 for key in
             ("total_s", "motion_s", "recording_s", "settle_wait_s", "overhead_s")}
    print(f"  on the robot: about {hours['total_s']:.1f} h (motion {hours['motion_s']:.2f} h, "
          f"recording with settle {hours['recording_s']:.2f} h, waiting for the liquid "
          f"{hours['settle_wait_s']:.2f} h, overhead {hours['overhead_s']:.2f} h)")
    print(f"  disk: up to {cost.disk_bytes / 1e9:.0f} GB of MCAP "
          f"({cost.disk_bytes / max(cost.trials, 1) / 1e6:.0f} MB per trial, frames uncompressed)")
    return 0
