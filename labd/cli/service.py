"""`labd run`, `labd config …`: the daemon and its configuration."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from labd.api.sockets import check_binds, check_client
from labd.config import load_settings


def register(commands: argparse._SubParsersAction) -> None:
    run = commands.add_parser("run", help="run the daemon (systemd starts this)")
    run.set_defaults(handler=run_command)

    config = commands.add_parser("config", help="show or check the configuration")
    sub = config.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    show = sub.add_parser("show", help="print the effective configuration as JSON")
    show.set_defaults(handler=show_command)
    check = sub.add_parser("check", help="validate a config file")
    check.add_argument("file", type=Path)
    check.add_argument("--client", action="store_true",
                       help="check a client's config (labd status, watch, submit … on a "
                            "workstation): CURVE client keys for a non-loopback daemon")
    check.set_defaults(handler=check_command)


def run_command(args: argparse.Namespace) -> int:
    from labd.daemon import main

    return main(load_settings(args.config))


def show_command(args: argparse.Namespace) -> int:
    print(json.dumps(load_settings(args.config).model_dump(mode="json"), indent=2))
    return 0


def check_command(args: argparse.Namespace) -> int:
    """Valid means `labd run` would accept it (the same validation and the same bind rule), or,
    with --client, that a client could connect with it."""
    settings = load_settings(args.file)
    try:
        if args.client:
            check_client(settings.api)
        else:
            check_binds(settings.api)
    except ValueError as exc:  # InsecureBindError, or a client key file that does not load
        verdict = "a client could not connect with it" if args.client else \
            "labd run would refuse it"
        print(f"labd: {args.file}: {verdict}: {exc}", file=sys.stderr)
        return 2
    print(f"{args.file}: valid")
    return 0
