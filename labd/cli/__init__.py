"""The `labd` command: one entry point whose sub-commands live in sibling modules.

`main` turns what a command raises into one line on stderr and an exit code (`labd.cli.exits`),
so no operator sees a traceback for a refusal, a missing file or a daemon that is not there.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from pydantic import ValidationError

from labd import __version__
from labd.api.client import RemoteError
from labd.api.protocol import summarise
from labd.cli import (
    calibrate,
    client,
    dataset,
    demo,
    emulator,
    export,
    keys,
    model,
    plan,
    recipes,
    report,
    results,
    service,
    vision,
    watch,
)
from labd.cli.exits import EPILOG, ExitCode
from labd.cli.parser import LabdParser

# One per line, in the order `labd --help` lists them (a new group is a one-line change).
COMMAND_GROUPS = (
    service,
    demo,
    client,
    watch,
    recipes,
    results,
    report,
    dataset,
    keys,
    model,
    plan,
    vision,
    calibrate,
    export,
    emulator,
)


def build_parser() -> argparse.ArgumentParser:
    parser = LabdParser(prog="labd", description=__doc__.splitlines()[0], epilog=EPILOG)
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
    except BrokenPipeError:
        # The reader left (`labd history | head`): say nothing, and send what Python still
        # flushes at exit to /dev/null instead of into a second "Broken pipe" error.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return ExitCode.BROKEN_PIPE
    except KeyboardInterrupt:
        print(file=sys.stderr)
        return ExitCode.INTERRUPTED
    except RemoteError as exc:
        print(f"labd: refused: {exc}", file=sys.stderr)
        return ExitCode.FAILED
    except TimeoutError as exc:
        print(f"labd: {exc}", file=sys.stderr)
        return ExitCode.NO_DAEMON
    except FileNotFoundError as exc:
        # The OS's own error names the path as given; say which file that was from here.
        what = exc if exc.filename is None else f"no such file: {_resolved(exc.filename)}"
        print(f"labd: {what}", file=sys.stderr)
    except ValidationError as exc:
        print(f"labd: invalid input: {summarise(exc)}", file=sys.stderr)
    except (ValueError, OSError) as exc:
        print(f"labd: {exc}", file=sys.stderr)
    return ExitCode.USAGE


def _resolved(filename: str | bytes) -> str:
    return str(Path(os.fsdecode(filename)).resolve())


if __name__ == "__main__":
    sys.exit(main())
