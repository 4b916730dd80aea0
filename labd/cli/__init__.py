"""The `labd` command: one entry point whose sub-commands live in sibling modules."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from pydantic import ValidationError

from labd import __version__
from labd.cli import (
    calibrate,
    client,
    dataset,
    demo,
    emulator,
    keys,
    model,
    plan,
    results,
    service,
    vision,
)

COMMAND_GROUPS = (service, demo, client, keys, model, plan, vision, calibrate, emulator, dataset,
                  results)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="labd", description=__doc__)
    parser.add_argument("--version", action="version", version=f"labd {__version__}")
    parser.add_argument("--config", metavar="FILE",
                        help="config TOML (default: $LABD_CONFIG, /etc/labd/labd.toml, built-in)")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for group in COMMAND_GROUPS:
        group.register(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv  # recorded by commands that write provenance (dataset files)
    try:
        return int(args.handler(args) or 0)
    except ValidationError as exc:
        print(f"labd: invalid input: {exc}", file=sys.stderr)
    except (ValueError, OSError) as exc:
        print(f"labd: {exc}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
