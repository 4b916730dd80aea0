"""Faults on the emulated controller during a trial: the trial ends under control, the campaign
pauses itself with a reason instead of ploughing on, and `run.resume` carries on.

The daemon runs in this test's event loop (`run_daemon(started=…)`) so the test can reach the
emulator's fault injection; the requests still go over the daemon's real ZeroMQ socket.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import AsyncIterator, Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zmq
import zmq.asyncio

from drivers.ids.synthetic import SyntheticCamera
from labd.api.client import AsyncClient, add_params
from labd.cli.demo import daemon_environment
from labd.config import load_settings
from labd.daemon import run_daemon
from labd.station import Station
from tests.daemon_helpers import QUICK_POLICY, motion_reached, quick_recipe

pytestmark = pytest.mark.slow


@contextlib.asynccontextmanager
async def daemon_in_loop(folder: Path, monkeypatch: pytest.MonkeyPatch
                         ) -> AsyncIterator[tuple[Station, AsyncClient]]:
    for key, value in daemon_environment(folder).items():
        if key.startswith("LABD_"):
            monkeypatch.setenv(key, value)
    settings = load_settings()
    stop = asyncio.Event()
    started: asyncio.Future[Station] = asyncio.get_running_loop().create_future()
    task = asyncio.create_task(run_daemon(settings, install_signals=False, stop=stop,
                                          started=started))
    station = await asyncio.wait_for(started, 60)
    client = AsyncClient(settings.api.endpoint, timeout_s=10)
    try:
        yield station, client
    finally:
        client.close()
        stop.set()
        assert await asyncio.wait_for(task, 60) == 0


async def until(predicate: Callable[[], Any], timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if value := await predicate():
            return value
        await asyncio.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def settings_endpoint() -> str:
    """The events endpoint of the daemon `daemon_in_loop` started (from its environment)."""
    return load_settings().api.events_endpoint


@contextlib.contextmanager
def progress_events(endpoint: str) -> Iterator[zmq.asyncio.Socket]:
    """A SUB on the daemon's `trial.progress` events, on this test's event loop."""
    socket = zmq.asyncio.Context.instance().socket(zmq.SUB)
    socket.setsockopt(zmq.LINGER, 0)
    socket.setsockopt(zmq.SUBSCRIBE, b"trial.progress")
    socket.connect(endpoint)
    try:
        yield socket
    finally:
        socket.close()


async def until_motion(events: zmq.asyncio.Socket, item_id: int, fraction: float,
                       timeout: float) -> None:
    """Wait until item `item_id` is `fraction` into its motion (its progress events say so)."""
    async with asyncio.timeout(timeout):
        while True:
            _, body = await events.recv_multipart()
            if motion_reached(json.loads(body), item_id, fraction):
                return


async def recording_started(folder: Path) -> bool:
    return bool(list((folder / "data" / "faults").glob("*.mcap.part")))


@pytest.mark.parametrize("fault", ["estop", "link_drop"])
async def test_a_fault_aborts_the_trial_and_pauses_the_campaign(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fault: str) -> None:
    recipe = quick_recipe("long", distance=0.3, duration=3.0, settle_s=0.3)
    async with daemon_in_loop(tmp_path, monkeypatch) as (station, client):
        emulator = station.emulator
        assert emulator is not None
        with progress_events(settings_endpoint()) as events:
            added = await client.call("queue.add", add_params(recipe=recipe, name="faults",
                                                              policy=QUICK_POLICY))
            item = added["item_ids"][0]
            await until_motion(events, item, 0.2, 60)
        if fault == "estop":
            emulator.press_estop()
        else:
            emulator.drop_link()

        async def paused() -> dict[str, Any] | None:
            status = await client.call("status")
            return status if status["run"]["state"] == "paused" else None

        status = await until(paused, 30, "the run to pause")
        assert f"trial {item} faulted" in status["run"]["reason"]
        detail = await client.call("queue.get", {"id": item})
        first = detail["results"][0]
        assert first["status"] == "failed" and first["error"]
        assert first["details"]["samples_sent"] < recipe.n_samples  # stopped mid-motion
        assert Path(first["file_path"]).suffix == ".mcap"  # the file was closed, not left
        assert detail["campaign"]["state"] == "paused"
        assert detail["campaign"]["reason"] == status["run"]["reason"]
        assert detail["item"]["state"] == "queued"  # back in the queue, per the retry policy

        # Nothing moves while paused: an absence, so this one can only be watched for a while.
        await asyncio.sleep(1.0)
        assert (await client.call("queue.get", {"id": item}))["item"]["attempts"] == 1

        if fault == "estop":
            emulator.release_estop()
        await client.call("run.resume")

        async def finished() -> bool:
            return (await client.call("queue.get", {"id": item}))["item"]["state"] == "done"

        await until(finished, 90, "the retried trial")
        results = (await client.call("queue.get", {"id": item}))["results"]
        assert [r["status"] for r in results] == ["failed", "done"]


async def test_a_camera_outage_fails_the_trial_and_pauses_the_campaign(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # The arm finishes its move (losing the camera is no reason to stop it), but the trial's
    # measurement has a hole: the trial fails with the camera's fault and the campaign pauses.
    recipe = quick_recipe("long", distance=0.3, duration=3.0, settle_s=0.3)
    async with daemon_in_loop(tmp_path, monkeypatch) as (station, client):
        camera = station.camera
        assert isinstance(camera, SyntheticCamera)
        added = await client.call("queue.add", add_params(recipe=recipe, name="faults",
                                                          policy=QUICK_POLICY))
        item = added["item_ids"][0]
        await until(lambda: recording_started(tmp_path), 60, "the trial's recording")
        camera.inject_outage(1.5)

        async def paused() -> dict[str, Any] | None:
            status = await client.call("status")
            return status if status["run"]["state"] == "paused" else None

        status = await until(paused, 30, "the run to pause")
        assert f"trial {item} faulted: camera: no frame within" in status["run"]["reason"]
        first = (await client.call("queue.get", {"id": item}))["results"][0]
        assert first["status"] == "failed" and first["error"].startswith("camera: ")
        assert first["details"]["samples_sent"] == recipe.n_samples  # the move was completed
        assert first["frame_drops"] >= 180  # 1.5 s at 180 fps, give or take the edges
        # The trial's camera figures show the same loss as one hole of the outage's length.
        camera_figures = first["details"]["camera"]
        assert camera_figures["lost"] == first["frame_drops"]
        assert camera_figures["longest_hole_frames"] >= 180
        assert camera_figures["longest_gap_s"] >= 180 / 180
        assert camera_figures["latency_ms"]["p50"] > 0 and camera_figures["vision_ms"]["max"] > 0

        await client.call("run.resume")  # the camera is back: the retry runs and completes

        async def finished() -> bool:
            return (await client.call("queue.get", {"id": item}))["item"]["state"] == "done"

        await until(finished, 90, "the retried trial")
