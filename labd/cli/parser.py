"""The `labd` argument parser: argparse that suggests the option or command you meant.

Python 3.14's `suggest_on_error` does this for sub-commands only; labd runs on 3.11, and a
mistyped option (`--untill-idle`) is the more common slip, so both are done here with difflib.
"""

from __future__ import annotations

import argparse
import difflib
import re
from collections.abc import Iterable, Sequence
from typing import Any, NoReturn

_INVALID_CHOICE = re.compile(r"invalid choice: '([^']*)' \(choose from (.*)\)$")


def closest(word: str, candidates: Iterable[str]) -> str | None:
    """The candidate nearest to `word`, if any is near enough to be a likely typo."""
    matches = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.6)
    return matches[0] if matches else None


class LabdParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors end with "did you mean …?" when a near match exists.

    Sub-parsers made with `add_subparsers` are of this class too (argparse's default)."""

    def error(self, message: str) -> NoReturn:
        if match := _INVALID_CHOICE.search(message):
            choices = re.findall(r"'([^']*)'", match.group(2))
            if (near := closest(match.group(1), choices)) is not None:
                message += f"; did you mean {near!r}?"
        super().error(message)

    def parse_args(self, args: Sequence[str] | None = None,  # type: ignore[override]
                   namespace: argparse.Namespace | None = None) -> argparse.Namespace:
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            # Report against the sub-command that was chosen: its options are the candidates,
            # and its usage line is the one that helps.
            leaf = self._chosen_subparser(parsed)
            hints = [f"{arg!r}: did you mean {near!r}?" for arg in extras
                     if arg.startswith("-")
                     and (near := closest(arg.split("=", 1)[0], leaf._all_options())) is not None]
            leaf.error(f"unrecognized arguments: {' '.join(extras)}"
                       + (f" ({'; '.join(hints)})" if hints else ""))
        return parsed

    def _chosen_subparser(self, parsed: argparse.Namespace) -> LabdParser:
        parser: LabdParser = self
        while (action := parser._subparsers_action()) is not None:
            chosen = getattr(parsed, action.dest, None)
            if chosen not in action.choices:
                break
            parser = action.choices[chosen]
        return parser

    def _subparsers_action(self) -> argparse._SubParsersAction[Any] | None:
        for action in self._actions:
            if isinstance(action, argparse._SubParsersAction):
                return action
        return None

    def _all_options(self) -> list[str]:
        return [option for action in self._actions for option in action.option_strings]
