"""What the API asks of the scheduler: the run-control interface, and its refusal."""

from __future__ import annotations

from typing import Protocol

from pydantic import JsonValue


class RunStateError(RuntimeError):
    """The run cannot do that now (resume while not paused, start while stopping, …); the message
    says why. Nothing was changed."""


class RunControl(Protocol):
    """The scheduler as the API drives it.

    Each method requests a change and returns promptly (the API makes the run's changes one at a
    time, in the order it validated them); the scheduler carries the change out and announces it
    on the PUB `state` topic.
    """

    async def status(self) -> dict[str, JsonValue]:
        """The run state: running/paused/idle, the current trial, campaign progress, ETA."""
        ...

    def wake(self) -> None:
        """Items were just queued: look at the queue now rather than at the next poll."""
        ...

    async def start(self) -> None:
        """Start (or continue) taking items from the queue."""
        ...

    async def stop_after_current(self) -> None:
        """Finish the current trial, then take no more items."""
        ...

    async def pause(self, immediate: bool) -> None:
        """Pause after the current trial, or now (controlled stop; the trial is requeued)."""
        ...

    async def resume(self) -> None:
        """Resume after a pause."""
        ...

    async def abort(self) -> None:
        """Stop the current trial now (controlled stop; recorded as aborted, not requeued)."""
        ...
