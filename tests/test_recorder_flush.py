"""Flush cadence: while a trial is open its `.part` grows chunk by chunk, at least once per
flush interval while data flows, and is readable up to the last flush. Counted, not timed."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import time
from pathlib import Path

from mcap.exceptions import EndOfFile
from mcap.records import Message
from mcap.stream_reader import StreamReader

from labd.recorder import Recorder, TrialRecording


def messages_on_disk(part: Path) -> list[Message]:
    """The messages a reader gets from the `.part` as it is now (it ends after a chunk)."""
    found: list[Message] = []
    with part.open("rb") as f, contextlib.suppress(EndOfFile):
        found += (r for r in StreamReader(f, validate_crcs=True).records
                  if isinstance(r, Message))
    return found


def open_trial(tmp_path: Path, flush_interval_s: float) -> TrialRecording:
    return Recorder(tmp_path, flush_interval_s=flush_interval_s).open_trial(
        "c", 1, "r", recipe_json="{}", config={}, calibration=None)


def wait_until_flushed(recording: TrialRecording, count: int) -> None:
    deadline = time.monotonic() + 20
    while recording.stats().flushed_messages < count:
        assert time.monotonic() < deadline, "the writer never flushed"
        time.sleep(0.002)


def test_written_data_reaches_the_disk_with_no_further_traffic(tmp_path: Path) -> None:
    recording = open_trial(tmp_path, flush_interval_s=0.1)
    t0 = time.monotonic_ns()
    for k in range(10):
        recording.model_eta(t0 + k, {"analytic": 1e-4 * k})
    wait_until_flushed(recording, 10)  # the timer flushes: nothing else arrives
    on_disk = messages_on_disk(recording.part_path)
    assert [m.log_time for m in on_disk] == [recording.clock.log_time(t0 + k) for k in range(10)]
    stats = recording.stats()
    assert stats.flushes >= 1 and stats.file_bytes == recording.part_path.stat().st_size
    recording.finish({}, "completed").result(timeout=30)


async def test_the_part_grows_chunk_by_chunk_while_data_flows(tmp_path: Path) -> None:
    interval = 0.1
    recording = open_trial(tmp_path, flush_interval_s=interval)
    sizes: list[int] = []
    started = time.monotonic()
    sent = 0
    while time.monotonic() - started < 1.2:
        recording.model_eta(time.monotonic_ns(), {"analytic": 1e-5 * sent})
        sent += 1
        sizes.append(recording.part_path.stat().st_size if recording.part_path.exists() else 0)
        await asyncio.sleep(0.01)
    elapsed = time.monotonic() - started
    await asyncio.to_thread(wait_until_flushed, recording, sent)
    stats = recording.stats()
    growths = sum(1 for before, after in itertools.pairwise(sizes) if after > before)
    # A chunk per interval of flowing data: never more, and never all in one at the end.
    assert 3 <= stats.flushes <= elapsed / interval + 2
    assert growths >= 3
    assert stats.max_flush_latency_s > 0
    assert len(messages_on_disk(recording.part_path)) == sent
    path = await asyncio.wrap_future(recording.finish({}, "completed"))
    assert path.exists()


def test_messages_wait_in_the_chunk_until_the_interval_is_up(tmp_path: Path) -> None:
    recording = open_trial(tmp_path, flush_interval_s=10.0)
    t0 = time.monotonic_ns()
    for k in range(10):
        recording.model_eta(t0 + k, {"analytic": 0.0})
    deadline = time.monotonic() + 20
    while recording.stats().messages_written < 10:
        assert time.monotonic() < deadline
        time.sleep(0.002)
    assert recording.stats().flushes == 0
    assert messages_on_disk(recording.part_path) == []  # still in the chunk being built
    path = recording.finish({}, "completed").result(timeout=30)
    assert recording.stats().flushes == 1 and path.exists()
