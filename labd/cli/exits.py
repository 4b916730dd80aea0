"""The exit codes of every `labd` command, so that scripts can tell the failures apart."""

from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    OK = 0
    FAILED = 1
    """The command ran but did not succeed: the daemon refused the request, a recipe is
    invalid, a trial or a fit failed."""
    USAGE = 2
    """Bad command line or bad input: an unknown option, a missing or malformed file, a value
    out of its limits (argparse uses 2 for its own errors too)."""
    NO_DAEMON = 3
    """No daemon answered: it is not running, the endpoint is wrong, or it refused this key."""
    INTERRUPTED = 130
    """Ctrl-C (128 + SIGINT, as a shell reports it)."""
    BROKEN_PIPE = 141
    """The reader of the output went away (`labd history | head`): 128 + SIGPIPE, as a shell
    reports a tool that SIGPIPE ended."""


EPILOG = """exit status: 0 success; 1 refused or failed (the daemon refused the request, a recipe
is invalid, a trial or fit failed); 2 bad command line or input; 3 no daemon answered;
130 interrupted; 141 output pipe closed."""
