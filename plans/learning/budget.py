"""A training run's wall-time budget, and the two ways a run stops for a reason of its own.

A hyperparameter search samples layouts whose cost differs by far more than their accuracy: on
one thread a 3-layer, 128-unit GRU at batch 8 costs tens of times the default run per epoch, and
on the 1,200-trajectory set one such trial ran for minutes with no line of output and looked hung.
A budget turns that into a decision: the run stops as soon as it is over its budget, or as soon as
the epochs it must still run (early stopping needs `patience` epochs without progress before it
may end) cannot fit at the pace so far, and says so.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field


class OverBudgetError(RuntimeError):
    """The run cannot finish within its wall-time budget; the message says where it stood."""


class NonFiniteLossError(RuntimeError):
    """The training loss became NaN or infinite; the message names the epoch and batch."""


@dataclass
class TimeBudget:
    """At most `seconds` of wall time (s) for one run, read from `clock` (monotonic, s)."""

    seconds: float
    clock: Callable[[], float] = time.monotonic
    _started: float | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.seconds > 0:
            raise ValueError(f"trial budget must be more than 0 s, got {self.seconds}")

    def start(self) -> None:
        self._started = self.clock()

    def elapsed_s(self) -> float:
        """Seconds since `start` (0 before it)."""
        return 0.0 if self._started is None else self.clock() - self._started

    def check_batch(self, epoch: int, batch: int, batches: int) -> None:
        """After batch `batch` of `batches` of epoch `epoch` (1-based): over the budget → stop."""
        elapsed = self.elapsed_s()
        if elapsed > self.seconds:
            raise OverBudgetError(f"over its {self.seconds:g} s budget at epoch {epoch}, batch "
                                  f"{batch}/{batches} ({elapsed:.1f} s)")

    def check_epoch(self, epochs_run: int, epochs_still_needed: int) -> None:
        """After `epochs_run` epochs of this run, of which at least `epochs_still_needed` more must
        follow: stop now when those, at the mean epoch time so far, would end past the budget."""
        if epochs_still_needed <= 0:
            return
        elapsed = self.elapsed_s()
        per_epoch = elapsed / epochs_run
        projected = elapsed + per_epoch * epochs_still_needed
        if projected > self.seconds:
            raise OverBudgetError(
                f"cannot finish within its {self.seconds:g} s budget: {elapsed:.1f} s for "
                f"{epochs_run} epoch(s), {per_epoch:.1f} s each, and at least "
                f"{epochs_still_needed} more must run, about {projected:.0f} s in all")
