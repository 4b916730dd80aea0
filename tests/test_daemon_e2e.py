"""The daemon end to end, as a process, over its real sockets, in simulation.

Each test starts `python -m labd run` with the emulated controller, the twin and the synthetic
camera, drives it over ZeroMQ, and reads what it wrote with the official MCAP reader and SQLite.
"""

from __future__ import annotations

import json
import signal
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from drivers.kawasaki.emulator import EmulatorConfig
from labd.api.client import Subscriber
from labd.recorder.topics import (
    CAMERA_IMAGE,
    MODEL_ETA,
    ROBOT_FEEDBACK,
    ROBOT_SETPOINT,
    SLOSH_ETA,
    TRIAL_EVENT,
)
from tests.daemon_helpers import (
    QUICK_POLICY,
    item_states,
    quick_recipe,
    running,
    wait_for,
    wait_for_motion,
)

pytestmark = pytest.mark.slow

ALL_TOPICS = {CAMERA_IMAGE, ROBOT_SETPOINT, ROBOT_FEEDBACK, SLOSH_ETA, MODEL_ETA, TRIAL_EVENT}
FINAL = {"done", "failed", "aborted", "interrupted"}


def read_trial(path: Path) -> dict:
    """Messages per topic, the decoded images and the metadata of one trial file."""
    out: dict = {"messages": {}, "images": [], "metadata": {}, "attachments": []}
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        out["summary"] = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if channel.topic == CAMERA_IMAGE:
                assert schema is not None and schema.name == "foxglove.RawImage"
                out["images"].append((message.log_time, RawImage.FromString(message.data)))
                out["messages"].setdefault(channel.topic, []).append(message.log_time)
            else:
                assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
                out["messages"].setdefault(channel.topic, []).append(
                    (message.log_time, json.loads(message.data)))
        out["metadata"] = {m.name: m.metadata for m in reader.iter_metadata()}
        out["attachments"] = [a.name for a in reader.iter_attachments()]
    return out


def test_a_campaign_completes_and_every_file_reads_back(tmp_path: Path) -> None:
    # The last two span the whole workspace (±0.31 m): the first of them repositions to an end,
    # the second must run back from where it stopped, mirrored.
    recipes = [quick_recipe("cyc-a"), quick_recipe("cyc-b", distance=0.15, duration=0.7),
               quick_recipe("edge-a", distance=0.62, duration=1.2),
               quick_recipe("edge-b", distance=0.62, duration=1.2)]
    with running(tmp_path) as (daemon, client):
        added = client.add(recipes=recipes, name="e2e", policy=QUICK_POLICY)
        ids = added["item_ids"]
        wait_for(lambda: set(item_states(client, ids)) <= FINAL, 120, "the campaign", daemon)
        details = [client.call("queue.get", {"id": i}) for i in ids]

    for recipe, detail in zip(recipes, details, strict=True):
        assert detail["item"]["state"] == "done", detail
        result = detail["results"][-1]
        path = Path(result["file_path"])
        assert path.suffix == ".mcap" and path.exists() and path.parent.name == "e2e"
        trial = read_trial(path)
        assert trial["summary"] is not None  # indexed, finished file
        assert set(trial["messages"]) == ALL_TOPICS

        n, tail = recipe.n_samples, round(recipe.settle_s / recipe.dt)
        setpoints = [m for _, m in trial["messages"][ROBOT_SETPOINT]]
        assert len(setpoints) == n  # every sample once, in order
        direction = -1.0 if result["details"]["mirrored"] else 1.0  # the trial as it ran
        assert np.allclose([m["s"] for m in setpoints], direction * recipe.arrays[0])
        assert len(trial["messages"][MODEL_ETA]) == n + tail
        # One feedback per cycle and one sample per cycle, then the FIFO drains.
        assert len(trial["messages"][ROBOT_FEEDBACK]) >= n

        # The camera ran at 180 fps over the motion, RTC STOP (MC HOLD, 0.2 s, MC KILL) and the
        # tail, give or take start-up. A frame the simulated camera could not render in time on
        # a busy host (a gap in frame ids) is counted as a drop, never lost silently; how many
        # there are depends on the host, so the file is held to its account, not to a rate.
        image_times = np.array(trial["messages"][CAMERA_IMAGE])
        frame_ids = np.array([m["frame_id"] for _, m in trial["messages"][SLOSH_ETA]])
        assert image_times.size == frame_ids.size and np.all(np.diff(frame_ids) > 0)
        produced = int(frame_ids[-1] - frame_ids[0] + 1)
        expected = 180 * (recipe.duration + EmulatorConfig().hold_before_kill + recipe.settle_s)
        assert 0.8 * expected <= produced <= 1.2 * expected
        assert result["frame_drops"] >= produced - frame_ids.size
        assert frame_ids.size >= 0.25 * expected
        assert np.median(np.diff(image_times)) / 1e9 == pytest.approx(1 / 180, rel=0.05)
        _, first = trial["images"][0]
        assert (first.encoding, first.width, first.height) == ("mono8", 640, 400)
        assert len(first.data) == first.step * first.height

        # The vision measured the twin's liquid: against each frame's exact truth.
        etas = [m for _, m in trial["messages"][SLOSH_ETA]]
        assert sum(m["ok"] for m in etas) >= 0.8 * len(etas)
        assert result["details"]["vision_error_rms_m"] < 2e-5
        assert result["peak_eta_measured_m"] > 1e-3  # the move really sloshed
        assert result["metrics"]["rmse"] < result["peak_eta_measured_m"]

        events = [m["kind"] for _, m in trial["messages"][TRIAL_EVENT]]
        assert events[0] == "started" and events[-1] == "finished" and "motion_done" in events
        assert {"labd.recipe", "labd.trial", "labd.config", "labd.versions"} <= set(
            trial["metadata"])
        assert "recipe.json" in trial["attachments"]
        row = {k: json.loads(v) for k, v in trial["metadata"]["labd.trial"].items()}
        assert row["status"] == "done"
        assert row["peak_eta_measured_m"] == pytest.approx(result["peak_eta_measured_m"])

    placements = [(d["results"][-1]["details"]["mirrored"],
                   d["results"][-1]["details"].get("repositioned_to_m")) for d in details]
    assert placements[:2] == [(False, None), (False, None)]
    assert placements[2] == (False, pytest.approx(-0.31))
    assert placements[3] == (True, None)  # back to back: no slow move between edge to edge


def test_the_queue_survives_a_restart(tmp_path: Path) -> None:
    recipes = [quick_recipe(f"kept-{k}") for k in range(3)]
    with running(tmp_path, LABD_SCHEDULER__AUTOSTART="false") as (daemon, client):
        ids = client.add(recipes=recipes, name="persist")["item_ids"]
    assert daemon.process is not None and daemon.process.returncode == 0
    with running(tmp_path, LABD_SCHEDULER__AUTOSTART="false") as (_, client):
        items = client.call("queue.list")["items"]
        assert [item["id"] for item in items] == ids
        assert [item["recipe_name"] for item in items] == [r.name for r in recipes]
        assert {item["state"] for item in items} == {"queued"}


def test_kill_9_mid_trial_loses_nothing(tmp_path: Path) -> None:
    first = quick_recipe("short")
    long = quick_recipe("long", distance=0.3, duration=3.0, settle_s=0.5)
    with (running(tmp_path) as (daemon, client),
          Subscriber(daemon.events_endpoint, ["trial.progress"]) as events):
        ids = client.add(recipes=[first, long], name="crash", policy=QUICK_POLICY)["item_ids"]
        wait_for(lambda: item_states(client, ids)[0] == "done", 90, "the first trial", daemon)
        wait_for_motion(events, ids[1], 0.3, 60, daemon)
        daemon.signal(signal.SIGKILL)
        daemon.wait()
    parts = list((daemon.data_dir / "crash").glob("*.mcap.part"))
    assert len(parts) == 1, "the interrupted trial leaves its partial file"

    with running(tmp_path, LABD_SCHEDULER__AUTOSTART="false") as (_, client):
        detail = client.call("queue.get", {"id": ids[1]})
        assert detail["item"]["state"] == "queued"  # requeued at the front
        interrupted = detail["results"][0]
        assert interrupted["status"] == "interrupted"
        recovered = Path(interrupted["file_path"])
        assert recovered.name.endswith(".recovered.mcap") and recovered.exists()
        first_file = Path(client.call("queue.get", {"id": ids[0]})["results"][0]["file_path"])
    assert not list((daemon.data_dir / "crash").glob("*.mcap.part"))
    intact = read_trial(first_file)
    assert intact["summary"] is not None and set(intact["messages"]) == ALL_TOPICS
    salvaged = read_trial(recovered)
    assert "labd.recovery" in salvaged["metadata"]
    assert salvaged["messages"][ROBOT_SETPOINT], "what was written before the kill is kept"

    # Restarted for real: the pose is measured again and the requeued trial runs to the end.
    with running(tmp_path) as (daemon, client):
        wait_for(lambda: item_states(client, ids)[1] == "done", 90, "the rerun", daemon)
        results = client.call("queue.get", {"id": ids[1]})["results"]
        assert [r["status"] for r in results] == ["interrupted", "done"]


def test_sigterm_mid_trial_stops_it_cleanly(tmp_path: Path) -> None:
    long = quick_recipe("long", distance=0.3, duration=3.0, settle_s=0.5)
    with (running(tmp_path) as (daemon, client),
          Subscriber(daemon.events_endpoint, ["trial.progress"]) as events):
        item = client.add(recipe=long, name="term", policy=QUICK_POLICY)["item_ids"][0]
        wait_for_motion(events, item, 0.3, 60, daemon)
        daemon.signal(signal.SIGTERM)
        assert daemon.wait(30) == 0
    assert not list((daemon.data_dir / "term").glob("*.part"))
    with sqlite3.connect(tmp_path / "state" / "labd.db") as db:
        state, = db.execute("SELECT state FROM items WHERE id = ?", (item,)).fetchone()
        results = db.execute("SELECT status, file_path FROM results WHERE item_id = ?"
                             " ORDER BY id", (item,)).fetchall()
    assert len(results) == 1, (results, daemon.log_tail())
    (status, path), = results
    assert state == "queued" and status == "aborted", daemon.log_tail()  # requeued, not lost
    assert path is not None, daemon.log_tail()
    trial = read_trial(Path(path))
    kinds = [m["kind"] for _, m in trial["messages"][TRIAL_EVENT]]
    assert "aborted" in kinds and kinds[-1] == "finished"
