"""`labd dataset …`: training datasets (HDF5, `labd.dataset/1`) from the twin or from MCAP files.

    labd dataset synth --count 9822 --mix seed -o data.h5     # the twin's liquid truth
    labd dataset synth --campaign night/campaign.toml -o data.h5 --noise
    labd dataset build state/data/night -o night.h5               # recorded trials (MCAP)
    labd dataset info data.h5
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

from drivers.twin.liquid import LiquidTruth
from labd.cli.plan import add_mix_options, mix_from_args, progress_printer
from labd.config import load_settings
from labd.datasets.build import build, find_inputs, iter_skipped
from labd.datasets.format import DEFAULT_LENGTH_S
from labd.datasets.generate import generate_recipes
from labd.datasets.info import describe, render
from labd.datasets.mcap_trial import Quality
from labd.datasets.splits import VALIDATION_FRACTION
from labd.datasets.synth import VisionNoise, synthesise
from labd.datasets.writer import DatasetWriter
from plans.campaign import load_campaign


def register(commands: argparse._SubParsersAction) -> None:
    group = commands.add_parser("dataset", help="training datasets (HDF5) from the twin or MCAP")
    sub = group.add_subparsers(dest="dataset_command", required=True, metavar="ACTION")
    configure_synth(sub.add_parser("synth", help="a dataset from the twin's liquid truth"))
    configure_build(sub.add_parser("build", help="a dataset from recorded trials (MCAP)"))
    configure_info(sub.add_parser("info", help="counts, splits, η statistics and Table 1"))


def command_line(args: argparse.Namespace) -> str:
    """The command as typed, for the file's `command` attribute."""
    argv = getattr(args, "argv", None)
    return shlex.join(["labd", *(sys.argv[1:] if argv is None else argv)])


# ---- labd dataset synth -------------------------------------------------------------------

def configure_synth(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--campaign", type=Path, help="campaign TOML whose recipes to simulate")
    add_mix_options(parser)
    parser.add_argument("--length", type=float, default=DEFAULT_LENGTH_S,
                        help="row length (s): trials are truncated or padded to it (default 6)")
    parser.add_argument("--noise", action="store_true",
                        help="η as the vision would measure it (frames, noise, drops)")
    parser.add_argument("--noise-sigma", type=float, default=VisionNoise().sigma_m,
                        help="vision noise per frame (m, default 6e-5)")
    parser.add_argument("--drop-rate", type=float, default=0.0,
                        help="share of camera frames lost, with --noise (default 0)")
    parser.add_argument("--validation-fraction", type=float, default=VALIDATION_FRACTION,
                        help="share of optimised trials kept for validation (default 0.26)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="dataset file (.h5)")
    parser.add_argument("--force", action="store_true", help="replace an existing output file")
    parser.set_defaults(handler=synth_command)


def synth_command(args: argparse.Namespace) -> int:
    settings = load_settings(args.config)
    model = settings.msd_model()
    if (args.campaign is None) == (args.mix is None):
        raise ValueError("give either --campaign TOML or --mix seed")
    noise = (VisionNoise(sigma_m=args.noise_sigma, drop_rate=args.drop_rate) if args.noise
             else None)
    started = time.monotonic()
    # Open the output first: an existing file is refused before any work is done.
    with DatasetWriter(args.output, model=model, dt=settings.limits.dt, length_s=args.length,
                       source="synth", command=command_line(args), force=args.force,
                       validation_fraction=args.validation_fraction) as writer:
        if args.campaign is not None:
            campaign = load_campaign(args.campaign, limits=settings.limits)
            recipes, name = campaign.trials(), campaign.name
        else:
            recipes = generate_recipes(args.count, args.seed, model, mix=mix_from_args(args),
                                       limits=settings.limits, record_s=args.length,
                                       workers=args.workers, progress=progress_printer("recipes"))
            name = f"acq-seed-{args.seed}"
        planned = time.monotonic()
        synthesise(recipes, LiquidTruth(model, settings.twin), writer, campaign=name,
                   noise=noise, seed=args.seed, progress=progress_printer("twin"))
    done = time.monotonic()
    print(f"wrote {args.output}: {len(recipes)} trials × {args.length:g} s "
          f"(recipes {planned - started:.1f} s, twin and file {done - planned:.1f} s)")
    return 0


# ---- labd dataset build -------------------------------------------------------------------

def configure_build(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", nargs="+", type=Path, metavar="MCAP_OR_DIR",
                        help="trial files, or folders searched for *.mcap")
    parser.add_argument("-o", "--output", type=Path, required=True, help="dataset file (.h5)")
    parser.add_argument("--force", action="store_true", help="replace an existing output file")
    parser.add_argument("--length", type=float, default=DEFAULT_LENGTH_S,
                        help="row length (s): trials are truncated or padded to it (default 6)")
    parser.add_argument("--reextract", action="store_true",
                        help="run the current vision extractor on the recorded frames")
    parser.add_argument("--max-missing", type=float, default=Quality().max_missing,
                        help="skip a trial missing more than this share of η samples (0.1)")
    parser.add_argument("--max-gap", type=float, default=Quality().max_gap_s,
                        help="skip a trial with a run of missing η longer than this (s, 0.1)")
    parser.add_argument("--workers", type=int,
                        help="local processes reading files (default: datasets.workers)")
    parser.add_argument("--scheduler", metavar="tcp://HOST:8786",
                        help="read on a Dask distributed cluster (default: datasets.scheduler)")
    parser.add_argument("--skip-bad", action="store_true",
                        help="count unreadable files as skipped instead of stopping")
    parser.add_argument("--validation-fraction", type=float, default=VALIDATION_FRACTION,
                        help="share of optimised trials kept for validation (default 0.26)")
    parser.set_defaults(handler=build_command)


def build_command(args: argparse.Namespace) -> int:
    settings = load_settings(args.config)
    if not (0 <= args.max_missing <= 1 and args.max_gap >= 0):
        raise ValueError("--max-missing must be in [0, 1] and --max-gap ≥ 0 s")
    workers = args.workers or settings.datasets.workers
    scheduler = args.scheduler or settings.datasets.scheduler
    files = find_inputs(args.inputs)
    if not files:
        raise FileNotFoundError(f"no .mcap files in {', '.join(map(str, args.inputs))}")
    with DatasetWriter(args.output, model=settings.msd_model(), dt=settings.limits.dt,
                       length_s=args.length, source="build", command=command_line(args),
                       force=args.force,
                       validation_fraction=args.validation_fraction) as writer:
        report = build(files, writer, quality=Quality(args.max_missing, args.max_gap),
                       reextract=args.reextract, vision=settings.vision, workers=workers,
                       scheduler=scheduler, skip_bad=args.skip_bad,
                       progress=progress_printer("files"))
        if report.written == 0:
            raise ValueError(f"no trial of the {len(files)} files can go in a dataset: "
                             + "; ".join(iter_skipped(report)))
    for line in (*report.notes, *iter_skipped(report)):
        print(f"  {line}")
    skipped = ", ".join(f"{reason} {n}" for reason, n in sorted(report.skipped.items()))
    where = scheduler or (f"{workers} processes" if workers > 1 else "this process")
    print(f"wrote {args.output}: {report.written} trials from {len(files)} files "
          f"(skipped: {skipped or 'none'}); {report.bytes_read / 1e6:.0f} MB read in "
          f"{report.seconds:.1f} s on {where}")
    return 0


# ---- labd dataset info --------------------------------------------------------------------

def configure_info(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="dataset file (.h5)")
    parser.add_argument("--json", action="store_true", help="print as JSON")
    parser.set_defaults(handler=info_command)


def info_command(args: argparse.Namespace) -> int:
    info = describe(args.file)
    print(json.dumps(info, indent=2) if args.json else render(info))
    return 0
