"""The journal from asyncio: every call runs on one worker thread, so the loop never waits on
fsync and the calls stay in the order they were made."""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Concatenate, ParamSpec, TypeVar

from labd.journal.store import Journal

P = ParamSpec("P")
T = TypeVar("T")


class AsyncJournal:
    """Wraps a `Journal`: `await journal.run(Journal.claim_next)`.

    A call that was awaited has committed. Cancelling the awaiting task does not undo a call
    that already started; it finishes (and commits) on the worker thread.
    """

    def __init__(self, journal: Journal) -> None:
        self.journal = journal
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="journal")

    async def run(self, method: Callable[Concatenate[Journal, P], T], *args: P.args,
                  **kwargs: P.kwargs) -> T:
        call = functools.partial(method, self.journal, *args, **kwargs)
        return await asyncio.get_running_loop().run_in_executor(self._executor, call)

    def close(self) -> None:
        """Wait for the calls in flight, then close the journal."""
        self._executor.shutdown(wait=True)
        self.journal.close()
