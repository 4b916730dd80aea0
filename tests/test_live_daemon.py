"""The live view on the real daemon in simulation: a Foxglove-protocol client subscribes to η
and the camera image while a trial runs on the emulated arm and the synthetic camera, and every
message it gets is in the trial's MCAP file at the same log time. The file also carries
everything the shipped Foxglove layout reads."""

from __future__ import annotations

import itertools
import json
import threading
from pathlib import Path

import pytest
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader

from labd.recorder import topics
from labd.telemetry.layout import problems_against
from tests.daemon_helpers import QUICK_POLICY, item_states, quick_recipe, running, wait_for
from tests.foxglove_client import FoxgloveClient

pytestmark = pytest.mark.slow

RATE_HZ = 5.0


def _live_port(log: Path) -> int | None:
    for line in log.read_text(errors="replace").splitlines():
        if '"live.serving"' in line:
            return int(json.loads(line)["port"])
    return None


def test_a_client_watches_a_simulated_trial(tmp_path: Path) -> None:
    env = {"LABD_LIVE__ENABLED": "true", "LABD_LIVE__PORT": "0",
           "LABD_LIVE__IMAGE_RATE_HZ": str(RATE_HZ)}
    with running(tmp_path, **env) as (daemon, client):
        port = wait_for(lambda: _live_port(tmp_path / "daemon.log"), 30, "the live view",
                        daemon)
        with FoxgloveClient(f"ws://127.0.0.1:{port}") as watcher:
            watcher.subscribe(topics.SLOSH_ETA, topics.CAMERA_IMAGE)
            stop = threading.Event()

            def receive() -> None:
                while not stop.is_set():
                    watcher.receive_for(0.2)

            receiving = threading.Thread(target=receive)
            receiving.start()
            try:
                ids = client.add(recipe=quick_recipe("live"), name="live",
                                 policy=QUICK_POLICY)["item_ids"]
                client.call("queue.start")
                wait_for(lambda: item_states(client, ids)[0] in ("done", "failed"), 120,
                         "the trial", daemon)
                result = client.call("queue.get", {"id": ids[0]})["results"][-1]
                wait_for(lambda: any(m.topic == topics.CAMERA_IMAGE for m in watcher.messages),
                         10, "a frame over the live view", daemon)
            finally:
                stop.set()
                receiving.join()
    path = Path(result["file_path"])
    with path.open("rb") as f:
        reader = make_reader(f)
        in_file = {(c.topic, m.log_time): m.data for _, c, m in
                   reader.iter_messages(topics=[topics.SLOSH_ETA, topics.CAMERA_IMAGE])}
    etas = [m for m in watcher.messages if m.topic == topics.SLOSH_ETA]
    images = [m for m in watcher.messages if m.topic == topics.CAMERA_IMAGE]
    assert etas and images
    for message in etas:  # the file's message, at the file's log time
        assert json.loads(message.payload) == json.loads(in_file[(message.topic,
                                                                  message.log_time)])
    for message in images:
        sent, stored = RawImage(), RawImage()
        sent.ParseFromString(message.payload)
        stored.ParseFromString(in_file[(message.topic, message.log_time)])
        assert sent.data == stored.data
    # Decimated to RATE_HZ: no two images closer than its period. (A count against the file's
    # frames depends on how many frames a loaded machine's camera lost.)
    times = sorted(m.log_time for m in images)
    assert all(b - a >= 1e9 / RATE_HZ for a, b in itertools.pairwise(times))
    assert len(images) < sum(topic == topics.CAMERA_IMAGE for topic, _ in in_file)
    assert problems_against(path) == []
