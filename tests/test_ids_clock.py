"""Device → host clock mapping and the thread → asyncio frame channel."""

from __future__ import annotations

import asyncio
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.ids.channel import ChannelClosedError, FrameChannel
from drivers.ids.clock import ClockMap, Latch


@settings(max_examples=60, deadline=None)
@given(drift_ppm=st.floats(-200, 200), offset_s=st.floats(0, 1e5),
       jitter_us=st.floats(0, 200), seed=st.integers(0, 2**16))
def test_clock_map_recovers_offset_and_drift(drift_ppm: float, offset_s: float,
                                             jitter_us: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    host0 = 7_000_000_000_000
    rate = 1 + drift_ppm * 1e-6  # device ns per host ns
    clock = ClockMap(window=32)
    for k in range(40):  # a latch every 0.5 s over 20 s
        host = host0 + k * 500_000_000
        before = host - round(rng.uniform(0, jitter_us * 1e3))
        after = host + round(rng.uniform(0, jitter_us * 1e3))
        device = round(offset_s * 1e9) + round((host - host0) * rate)
        clock.add(Latch(device, before, after))
    host = host0 + 21_000_000_000  # just past the last latch
    device = round(offset_s * 1e9) + round((host - host0) * rate)
    assert abs(clock.to_host(device) - host) < max(3 * jitter_us * 1e3, 10)
    # A latch midpoint errs by (u₂ − u₁)/2 with u ~ U(0, jitter): σ = jitter/(2√6). Over 32
    # latches 0.5 s apart, √Σ(t − t̄)² = 26.1 s, so the rate's σ is jitter_us·0.0078 ppm; allow ~6σ.
    assert clock.drift_ppm == pytest.approx(1e6 * (1 / rate - 1), abs=0.1 + jitter_us / 20)


def test_clock_map_needs_a_latch_and_sane_readings() -> None:
    clock = ClockMap()
    with pytest.raises(RuntimeError, match="no latch"):
        clock.to_host(0)
    with pytest.raises(ValueError, match="host_after_ns"):
        clock.add(Latch(0, 10, 5))
    clock.add(Latch(1_000, 5_000, 5_000))
    assert clock.to_host(3_000) == 7_000  # one latch: a pure offset


async def test_channel_drops_when_full_and_counts_it() -> None:
    channel: FrameChannel[int] = FrameChannel(3, wait_when_full=False)
    results = await asyncio.to_thread(lambda: [channel.put(k) for k in range(5)])
    assert results == [True, True, True, False, False]
    assert channel.overflows == 2
    assert [await channel.get() for _ in range(3)] == [0, 1, 2]


async def test_waiting_channel_loses_nothing_and_ends_with_the_producer_error() -> None:
    channel: FrameChannel[int] = FrameChannel(2, wait_when_full=True)

    def produce() -> None:
        for k in range(50):
            channel.put(k)
        channel.finish(RuntimeError("sensor fell off"))

    thread = threading.Thread(target=produce)
    thread.start()
    received = [await channel.get() for _ in range(50)]
    with pytest.raises(ChannelClosedError) as info:
        await channel.get()
    thread.join()
    assert received == list(range(50))
    assert isinstance(info.value.__cause__, RuntimeError)


async def test_closing_releases_a_blocked_producer() -> None:
    channel: FrameChannel[int] = FrameChannel(1, wait_when_full=True)
    assert await asyncio.to_thread(channel.put, 1)
    blocked = asyncio.create_task(asyncio.to_thread(channel.put, 2))
    await asyncio.sleep(0.01)
    channel.close()
    assert await blocked is False
