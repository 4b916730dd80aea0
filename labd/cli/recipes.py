"""`labd validate FILE…` and `labd preview FILE`: check a recipe and see what the model predicts,
with no daemon: the same functions the daemon's `recipe.validate` and `plan.preview` run, on the
configured limits, workspace and model. `validate` also takes campaign TOML files, checking each
of their trials.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from labd.api.preview import preview
from labd.api.protocol import error_list
from labd.api.validation import recipe_report
from labd.cli.client import print_json
from labd.cli.exits import EPILOG, ExitCode
from labd.config import load_settings
from labd.scheduler.placement import Workspace
from plans.campaign import campaign_recipe_paths, load_campaign
from plans.recipe import Limits, Recipe


def register(commands: argparse._SubParsersAction) -> None:
    validate = commands.add_parser(
        "validate", help="check recipe files as queue.add would (limits and workspace)",
        description="Check recipe files against the configured limits and workspace, as "
                    "queue.add does, without a daemon. Exit 1 if any recipe is invalid.",
        epilog=EPILOG)
    validate.add_argument("files", nargs="+", type=Path, metavar="FILE",
                          help="recipe .json or campaign .toml")
    validate.add_argument("--json", action="store_true",
                          help="print a list of recipe.validate results, one per file")
    validate.set_defaults(handler=validate_command)

    show = commands.add_parser(
        "preview", help="the model's η for a recipe: peak, residual and the series",
        description="Simulate the configured sloshing model over a recipe and a rest tail, "
                    "as plan.preview does, without a daemon.", epilog=EPILOG)
    show.add_argument("file", type=Path, metavar="FILE", help="recipe .json")
    show.add_argument("--tail", type=float, metavar="S",
                      help="rest simulated after the motion (s; default: the recipe's settle_s)")
    show.add_argument("--points", type=int, default=500,
                      help="samples in the η series of the JSON output (default 500)")
    show.add_argument("--json", action="store_true", help="print plan.preview's result as JSON")
    show.set_defaults(handler=preview_command)


def _read_json(path: Path) -> Any:
    """The file's JSON; a missing file raises FileNotFoundError, malformed JSON ValueError, both
    naming the file by its resolved path."""
    text = path.read_text()
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path.resolve()}: not JSON: {exc.msg} at line {exc.lineno},"
                         f" column {exc.colno}") from None


def file_reports(path: Path, limits: Limits, workspace: Workspace) -> list[dict[str, Any]]:
    """recipe.validate's result for a recipe file, or for each trial of a campaign TOML: every
    trial is checked, so one bad recipe does not hide the next."""
    if path.suffix != ".toml":
        return [{"file": str(path.resolve()),
                 **recipe_report(_read_json(path), limits, workspace)}]
    reports = []
    for index, recipe_path in enumerate(campaign_recipe_paths(path)):
        where = {"file": str(recipe_path.resolve()), "trial": index}
        try:
            document = _read_json(recipe_path)
        except (OSError, ValueError) as exc:
            problem = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            reports.append({**where, "valid": False,
                            "errors": [{"loc": "recipe", "msg": problem, "type": "recipe_file"}]})
            continue
        reports.append({**where, **recipe_report(document, limits, workspace)})
    if all(report["valid"] for report in reports):
        try:  # what only the whole campaign can break (the trial count)
            load_campaign(path, limits=limits)
        except ValidationError as exc:
            reports.append({"file": str(path.resolve()), "valid": False,
                            "errors": error_list(exc, prefix=("campaign",))})
    return reports


def validate_command(args: argparse.Namespace) -> int:
    settings = load_settings(args.config)
    reports = []
    for path in args.files:
        for report in file_reports(path, settings.limits, settings.scheduler.workspace):
            reports.append(report)
            if not args.json:
                where = f"{path} trial {report['trial']}" if "trial" in report else str(path)
                print(_report_line(where, report))
    if args.json:
        print_json(reports)
    return ExitCode.OK if all(r["valid"] for r in reports) else ExitCode.FAILED


def _report_line(where: str, report: dict[str, Any]) -> str:
    if report["valid"]:
        return (f"ok       {where}: {report['name']}, {report['n_samples']} samples,"
                f" {report['duration_s']:.3f} s, {report['distance_m']:+.3f} m,"
                f" |v| ≤ {report['v_peak_m_s']:.3f} m/s, |a| ≤ {report['a_peak_m_s2']:.3f} m/s²")
    errors = report["errors"]
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"invalid  {where}: {errors[0]['loc']}: {errors[0]['msg']}{more}"


def preview_command(args: argparse.Namespace) -> int:
    settings = load_settings(args.config)
    recipe = Recipe.model_validate(_read_json(args.file), context={"limits": settings.limits})
    result = preview(settings.msd_model(), recipe, points=args.points, tail_s=args.tail)
    if args.json:
        print_json(result)
        return ExitCode.OK
    model = result["model"]
    print(f"{result['recipe']}: {result['duration_s']:.3f} s of motion, {result['tail_s']:.3f} s"
          f" of rest simulated; model: {model['n_modes']} modes, f1 = {model['f1_hz']:.3f} Hz,"
          f" ζ = {model['zeta']:.4f}")
    print(f"peak |η|  {result['peak_m'] * 1e3:8.3f} mm at t = {result['peak_time_s']:.3f} s")
    print(f"residual {result['residual_m'] * 1e3:8.3f} mm (bound on |η| once the motion ends;"
          " by mode: " + ", ".join(f"{r * 1e3:.3f}" for r in result["residual_by_mode_m"])
          + " mm)")
    return ExitCode.OK
