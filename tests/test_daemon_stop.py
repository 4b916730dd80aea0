"""The daemon's stop: cancelling its tasks reports the ones that failed, and never swallows a
cancellation of the stop itself (systemd's stop timeout would then meet a daemon still running)."""

from __future__ import annotations

import asyncio

import pytest

from labd.daemon import _cancel


async def test_the_tasks_that_failed_are_reported_by_name() -> None:
    async def fails() -> None:
        raise ValueError("the engine could not conclude the trial")

    async def runs() -> None:
        await asyncio.Event().wait()

    failing = asyncio.create_task(fails(), name="engine")
    running = asyncio.create_task(runs(), name="api")
    await asyncio.sleep(0)  # let `fails` fail before it is cancelled
    failures = await _cancel([failing, running])
    assert [(name, str(error)) for name, error in failures] == \
        [("engine", "the engine could not conclude the trial")]
    assert running.cancelled()


async def test_a_cancelled_stop_is_cancelled_not_finished() -> None:
    released = asyncio.Event()
    waiting = asyncio.Event()

    async def slow_to_stop() -> None:
        try:
            await asyncio.Event().wait()
        except asyncio.CancelledError:
            waiting.set()
            await released.wait()  # cleaning up, as a recorder closing its file does
            raise

    slow = asyncio.create_task(slow_to_stop())
    await asyncio.sleep(0)
    stopping = asyncio.create_task(_cancel([slow]))
    await asyncio.wait_for(waiting.wait(), 3.0)
    stopping.cancel()
    with pytest.raises(asyncio.CancelledError):
        await asyncio.wait_for(stopping, 3.0)
    released.set()
    await asyncio.wait([slow])
    assert slow.cancelled()
