"""The live view: a client speaking the Foxglove WebSocket protocol subscribes to η and the
camera image while labd's recorder writes a trial, and gets the messages the MCAP file holds,
with the file's log times; camera frames decimated; nothing a client could change."""

from __future__ import annotations

import itertools
import json
import re
import threading
import time
from pathlib import Path

import pytest
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader
from pydantic import ValidationError

from labd.config import Settings
from labd.recorder import topics
from labd.telemetry.live import LiveView
from labd.telemetry.live_config import LiveConfig
from tests.foxglove_client import FoxgloveClient
from tests.report_campaign import Recorded, write_campaign

RATE_HZ = 10.0


def _recorded(path: Path, topic: str) -> dict[int, bytes]:
    with path.open("rb") as f:
        return {m.log_time: m.data for _, _, m in make_reader(f).iter_messages(topics=[topic])}


@pytest.fixture
def live() -> LiveView:
    view = LiveView(LiveConfig(port=0, image_rate_hz=RATE_HZ, backlog_messages=100_000))
    view.start()
    yield view
    view.close()


def _until(condition, what: str, timeout: float = 20.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def test_a_client_gets_eta_and_images_with_the_files_timestamps(live: LiveView,
                                                                 tmp_path: Path) -> None:
    with FoxgloveClient(f"ws://127.0.0.1:{live.port}") as client:
        assert set(topics.ALL_TOPICS) <= set(client.channels)  # the file's topics
        image_channel = client.channels[topics.CAMERA_IMAGE]
        assert (image_channel["encoding"], image_channel["schemaName"]) == (
            "protobuf", "foxglove.RawImage")
        client.subscribe(topics.SLOSH_ETA, topics.CAMERA_IMAGE)
        _until(lambda: live.subscribed(topics.SLOSH_ETA) and live.subscribed(
            topics.CAMERA_IMAGE), "the subscription to reach the server")
        done: list[Recorded] = []
        writer = threading.Thread(target=lambda: done.append(write_campaign(tmp_path, 1,
                                                                            tap=live.offer)))
        writer.start()
        while writer.is_alive():
            client.receive_for(0.2)
        writer.join()
        path = done[0].files[0]
        eta_in_file = _recorded(path, topics.SLOSH_ETA)
        deadline = time.monotonic() + 20
        while (sum(m.topic == topics.SLOSH_ETA for m in client.messages) < len(eta_in_file)
               and time.monotonic() < deadline):
            client.receive_for(0.2)
    etas = [m for m in client.messages if m.topic == topics.SLOSH_ETA]
    images = [m for m in client.messages if m.topic == topics.CAMERA_IMAGE]
    # every η the file holds, each with the file's log time and the same content
    assert [m.log_time for m in etas] == sorted(eta_in_file)
    for message in etas:
        assert json.loads(message.payload) == json.loads(eta_in_file[message.log_time])
    # frames: decimated to RATE_HZ, each one a frame of the file at the same log time
    images_in_file = _recorded(path, topics.CAMERA_IMAGE)
    assert 0 < len(images) < len(images_in_file) / 10
    span_s = (max(images_in_file) - min(images_in_file)) / 1e9
    assert len(images) == pytest.approx(span_s * RATE_HZ, abs=2)
    for message in images:
        sent, stored = RawImage(), RawImage()
        sent.ParseFromString(message.payload)
        stored.ParseFromString(images_in_file[message.log_time])
        assert sent.data == stored.data and sent.timestamp == stored.timestamp
    gaps = [b.log_time - a.log_time for a, b in itertools.pairwise(images)]
    assert min(gaps) >= 1e9 / RATE_HZ
    # nothing subscribed to the setpoints: they were skipped, not sent
    assert not any(m.topic == topics.ROBOT_SETPOINT for m in client.messages)
    assert live.stats().idle_skipped > 0


def test_read_only_and_loopback_unless_told(live: LiveView) -> None:
    with FoxgloveClient(f"ws://127.0.0.1:{live.port}") as client:
        assert client.server_info["capabilities"] == []  # no publish, services, parameters
    with pytest.raises(ValidationError, match=re.escape("live.host '0.0.0.0' is not loopback")):
        LiveConfig(host="0.0.0.0")
    assert LiveConfig(host="0.0.0.0", allow_remote=True).host == "0.0.0.0"
    assert LiveConfig(host="::1").host == "::1"
    assert Settings().live.enabled is False


def test_without_a_client_nothing_is_queued(live: LiveView, tmp_path: Path) -> None:
    write_campaign(tmp_path, 1, tap=live.offer)
    stats = live.stats()
    assert stats.offered > 1000 and stats.idle_skipped == stats.offered and stats.sent == 0
