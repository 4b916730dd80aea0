"""Errors about files a person wrote (recipe JSON, campaign and config TOML), worded for them.

A message names the file, then the place in it (the line for a syntax error, the key path for a
value that fails validation) and what is wrong, without pydantic's documentation links or the
names of internal classes.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import ValidationError

MAX_LISTED = 5
"""Errors spelled out in one message; the rest are counted."""


class InputFileError(ValueError):
    """A file given by the user cannot be used; the message says which and where."""

    def __init__(self, path: str | Path, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = Path(path)
        self.problem = problem


def key_path(loc: tuple[int | str, ...]) -> str:
    """A pydantic error location as a dotted key path: ("tank", "width") → "tank.width",
    ("trial", 2, "recipe") → "trial[2].recipe"."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def describe(exc: ValidationError) -> str:
    """Every error as "key.path: message", joined by "; " (at most `MAX_LISTED`)."""
    errors = exc.errors(include_url=False, include_input=False, include_context=False)
    parts = []
    for error in errors[:MAX_LISTED]:
        where = key_path(tuple(error["loc"]))
        parts.append(f"{where}: {error['msg']}" if where else str(error["msg"]))
    if len(errors) > MAX_LISTED:
        parts.append(f"and {len(errors) - MAX_LISTED} more")
    return "; ".join(parts)
