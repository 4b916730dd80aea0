"""The recorder's trial file, read back with the official MCAP reader: topics, counts, time
base, images, JSON against its schema, metadata, attachment, index, naming."""

from __future__ import annotations

import gc
import json
import re
import time
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from labd.recorder import Recorder, TrialRecording, topics
from labd.recorder import metadata as md

CAMPAIGN = "night run/7"  # the slash must not create a second directory level
RECIPE = {"schema": "labd.recipe/1", "name": "trap-1200ms", "dt": 0.004,
          "s": [0.0, 0.001, 0.002], "v": [0.0, 0.1, 0.0], "a": [0.0, 0.0, 0.0],
          "settle_s": 1.0, "meta": {"generator": "trapezoid"}}
CONFIG = {"station": "sim", "tank": {"length": 0.06, "width": 0.1}, "limits": {"a_max": 3.0}}
CALIBRATION = {"pixel_size_m": 3.1e-5, "axis_sign": 1}
N_TICKS = 120  # 4 ms ticks: 0.48 s of a trial
FRAME_EVERY = 3  # a frame per 12 ms tick group here, enough to exercise the image path


class JsonDecoderFactory(McapDecoderFactory):
    """Decodes `json` channels (the protobuf ones go to mcap_protobuf's factory)."""

    def decoder_for(self, message_encoding: str,
                    schema: Schema | None) -> Callable[[bytes], Any] | None:
        return json.loads if message_encoding == "json" else None


def pose(k: int) -> dict[str, float]:
    return {"x_mm": 400.0 + 0.1 * k, "y_mm": -20.0, "z_mm": 300.0, "o_deg": 0.0,
            "a_deg": 180.0, "t_deg": 0.25 * k}


def make_image(k: int) -> np.ndarray:
    """A small backlit-looking Mono8 frame that differs per k (bright above a tilted line)."""
    rng = np.random.default_rng(k)
    rows = np.arange(48)[:, None]
    columns = np.arange(80)[None, :]
    surface = 24 + 0.05 * k * (columns - 40) / 40
    mean = np.where(rows < surface, 200.0, 20.0)
    return np.clip(mean + rng.normal(0, 2, mean.shape), 0, 255).astype(np.uint8)


def feed_trial(recording: TrialRecording, t0: int) -> dict[str, list[tuple[int, Any]]]:
    """Feed every topic at its own cadence; returns what was sent per topic as (t_ns, value)."""
    sent: dict[str, list[tuple[int, Any]]] = {topic: [] for topic in topics.ALL_TOPICS}

    def send(topic: str, t: int, value: Any, call: Any) -> None:
        assert call() is True
        sent[topic].append((t, value))

    event = {"kind": "started", "detail": {"recipe": "trap-1200ms", "attempt": 1}}
    send(topics.TRIAL_EVENT, t0, event,
         lambda: recording.event(t0, "started", recipe="trap-1200ms", attempt=1))
    for k in range(N_TICKS):
        t = t0 + 1_000_000 + k * 4_000_000
        sp = {"seq": k, "s": 1e-4 * k, "v": 0.01, "a": 0.5, "pose": pose(k)}
        fb = {"pose": pose(k - 1), "buffer_length": 4, "rtc_switch": True, "error_code": 0,
              "seq": k}
        model = {"analytic": -1e-4 * k, "enhanced": -1.1e-4 * k}
        send(topics.ROBOT_SETPOINT, t, sp, lambda sp=sp, t=t: recording.setpoint(t, sp))
        send(topics.ROBOT_FEEDBACK, t + 500_000, fb,
             lambda fb=fb, t=t: recording.feedback(t + 500_000, fb))
        send(topics.MODEL_ETA, t, model, lambda m=model, t=t: recording.model_eta(t, m))
        if k % FRAME_EVERY == 0:
            frame_id = 1000 + k // FRAME_EVERY
            tf = t + 250_000
            image = make_image(k)
            send(topics.CAMERA_IMAGE, tf, (frame_id, image),
                 lambda i=image, f=frame_id, tf=tf: recording.image(tf, f, i))
            ok = k % (2 * FRAME_EVERY) == 0
            eta = ({"frame_id": frame_id, "ok": True, "eta_m": 1e-4 * k, "theta_rad": 0.003,
                    "slope": 0.003, "residual_px": 0.2, "points_used": 640}
                   if ok else {"frame_id": frame_id, "ok": False, "points_used": 3,
                               "reason": "too few points"})
            send(topics.SLOSH_ETA, tf, eta, lambda e=eta, tf=tf: recording.eta(tf, e))
    t_end = t0 + 1_000_000 + N_TICKS * 4_000_000
    done = {"kind": "motion_done", "detail": {}}
    send(topics.TRIAL_EVENT, t_end, done, lambda: recording.event(t_end, "motion_done"))
    return sent


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    data_dir = tmp_path_factory.mktemp("data")
    recorder = Recorder(data_dir)
    recipe_json = json.dumps(RECIPE)
    recording = recorder.open_trial(CAMPAIGN, 3, "trap 1200ms (zv)", recipe_json=recipe_json,
                                    config=CONFIG, calibration=CALIBRATION)
    sent = feed_trial(recording, time.monotonic_ns())
    row = {"peak_eta_measured_m": 0.0123, "metrics": {"mae": 1e-4}, "frames": 40}
    path = recording.finish(row, "completed").result(timeout=30)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        summary = reader.get_summary()
        messages: dict[str, list[Any]] = {topic: [] for topic in topics.ALL_TOPICS}
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            messages[channel.topic].append((schema, channel, message, decoded))
        meta = {record.name: md.decode(record.metadata) for record in reader.iter_metadata()}
        attachments = list(reader.iter_attachments())
    return {"data_dir": data_dir, "path": path, "recording": recording, "sent": sent,
            "summary": summary, "messages": messages, "metadata": meta,
            "attachments": attachments, "recipe_json": recipe_json, "row": row}


def test_file_is_named_and_placed_by_the_contract(recorded: dict[str, Any]) -> None:
    path: Path = recorded["path"]
    assert path.parent == recorded["data_dir"] / "night-run-7"
    assert re.fullmatch(r"\d{8}T\d{6}\.\d{3}Z_0003_trap-1200ms-zv\.mcap", path.name)
    assert not list(recorded["data_dir"].rglob("*.part"))


def test_every_topic_is_present_with_the_counts_sent(recorded: dict[str, Any]) -> None:
    counts = {topic: len(recorded["messages"][topic]) for topic in topics.ALL_TOPICS}
    assert counts == {topic: len(recorded["sent"][topic]) for topic in topics.ALL_TOPICS}
    assert counts[topics.ROBOT_SETPOINT] == N_TICKS
    stats = recorded["recording"].stats()
    assert stats.written == {topic: n for topic, n in counts.items() if n}  # no band here
    assert stats.messages_dropped == 0 and stats.lost == 0 and stats.error is None
    assert stats.state == "finished"
    assert stats.file_bytes == recorded["path"].stat().st_size


def test_log_time_is_wall0_plus_monotonic_offset(recorded: dict[str, Any]) -> None:
    clock = recorded["metadata"]["labd.clock"]
    wall0, mono0 = clock["wall0_ns"], clock["mono0_ns"]
    assert recorded["recording"].clock.wall0_ns == wall0
    assert abs(wall0 - time.time_ns()) < 3600 * 10**9  # a real wall clock, not monotonic
    for topic in topics.ALL_TOPICS:
        log_times = [m.log_time for _, _, m, _ in recorded["messages"][topic]]
        assert log_times == sorted(log_times), topic
        assert log_times == [wall0 + (t - mono0) for t, _ in recorded["sent"][topic]], topic
        assert all(m.publish_time == m.log_time for _, _, m, _ in recorded["messages"][topic])


def test_images_decode_as_raw_image_with_identical_pixels(recorded: dict[str, Any]) -> None:
    frames = recorded["messages"][topics.CAMERA_IMAGE]
    assert frames
    for (schema, channel, message, image), (_, (frame_id, original)) in zip(
            frames, recorded["sent"][topics.CAMERA_IMAGE], strict=True):
        assert schema.name == "foxglove.RawImage" and schema.encoding == "protobuf"
        assert channel.message_encoding == "protobuf"
        # The decoder builds its class from the schema in the file, not from our import.
        assert image.DESCRIPTOR.full_name == RawImage.DESCRIPTOR.full_name
        assert RawImage.FromString(message.data) == RawImage.FromString(image.SerializeToString())
        assert (image.encoding, image.width, image.height, image.step) == ("mono8", 80, 48, 80)
        assert image.frame_id == "camera"
        assert image.timestamp.ToNanoseconds() == message.log_time
        assert message.sequence == frame_id
        pixels = np.frombuffer(image.data, dtype=np.uint8).reshape(image.height, image.width)
        np.testing.assert_array_equal(pixels, original)


def test_json_messages_round_trip_and_match_their_schema(recorded: dict[str, Any]) -> None:
    for spec in topics.JSON_TOPICS:
        received = recorded["messages"][spec.topic]
        for (schema, channel, _, document), (_, value) in zip(
                received, recorded["sent"][spec.topic], strict=True):
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            assert schema.name == spec.schema_name
            assert document == value
            assert_conforms(document, json.loads(schema.data), spec.topic)


def test_setpoint_and_frame_ids_are_the_message_sequence(recorded: dict[str, Any]) -> None:
    setpoints = recorded["messages"][topics.ROBOT_SETPOINT]
    assert [m.sequence for _, _, m, _ in setpoints] == list(range(N_TICKS))
    etas = recorded["messages"][topics.SLOSH_ETA]
    assert [m.sequence for _, _, m, _ in etas] == [json.loads(m.data)["frame_id"]
                                                   for _, _, m, _ in etas]


def test_schemas_are_flat_for_foxglove() -> None:
    """Foxglove's jsonschema parser wants plain `type`s: no refs, unions or nullable types."""
    for spec in topics.JSON_TOPICS:
        text = spec.schema_json().decode()
        assert "$ref" not in text and "anyOf" not in text and "oneOf" not in text
        schema = json.loads(text)
        assert schema["type"] == "object" and schema["title"] == spec.schema_name

        def walk(node: dict[str, Any]) -> None:
            assert isinstance(node.get("type", "object"), str)
            for child in node.get("properties", {}).values():
                walk(child)
        walk(schema)


def test_metadata_holds_recipe_config_calibration_versions_and_trial(
        recorded: dict[str, Any]) -> None:
    meta = recorded["metadata"]
    assert meta["labd.recipe"] == RECIPE
    assert meta["labd.config"] == CONFIG
    assert meta["labd.calibration"] == {"available": True, **CALIBRATION}
    assert meta["labd.versions"]["mcap"] and meta["labd.versions"]["python"]
    assert meta["labd.trial"] == {**recorded["row"], "status": "completed"}
    clock = meta["labd.clock"]
    assert (clock["campaign"], clock["seq"]) == (CAMPAIGN, 3)


def test_recipe_is_attached_verbatim(recorded: dict[str, Any]) -> None:
    (attachment,) = recorded["attachments"]
    assert attachment.name == "recipe.json" and attachment.media_type == "application/json"
    assert attachment.data.decode() == recorded["recipe_json"]


def test_summary_and_indexes_are_present_and_chunks_are_lz4(recorded: dict[str, Any]) -> None:
    summary = recorded["summary"]
    assert summary is not None and summary.statistics is not None
    total = sum(len(v) for v in recorded["sent"].values())
    assert summary.statistics.message_count == total
    assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {"lz4"}
    assert all(c.message_index_offsets for c in summary.chunk_indexes)
    assert {c.topic for c in summary.channels.values()} == set(topics.ALL_TOPICS)
    assert len(summary.metadata_indexes) == 6 and len(summary.attachment_indexes) == 1


def test_no_calibration_is_recorded_as_absent(tmp_path: Path) -> None:
    recording = Recorder(tmp_path).open_trial("c", 0, "r", recipe_json="{}", config={},
                                              calibration=None)
    path = recording.finish({}, "completed").result(timeout=30)
    with path.open("rb") as f:
        records = {r.name: md.decode(r.metadata) for r in make_reader(f).iter_metadata()}
    assert records["labd.calibration"] == {"available": False}


def test_abort_closes_the_file_with_the_reason(tmp_path: Path) -> None:
    recording = Recorder(tmp_path).open_trial("c", 1, "r", recipe_json="{}", config={},
                                              calibration=None)
    recording.setpoint(time.monotonic_ns(), {"seq": 0, "s": 0.0, "v": 0.0, "a": 0.0,
                                             "pose": pose(0)})
    future = recording.abort("E-stop")
    assert recording.abort("again") is future  # idempotent
    path = future.result(timeout=30)
    with path.open("rb") as f:
        reader = make_reader(f)
        events = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/trial/event"])]
        trial = {r.name: md.decode(r.metadata) for r in reader.iter_metadata()}["labd.trial"]
    assert events == [{"kind": "aborted", "detail": {"reason": "E-stop"}}]
    assert trial == {"reason": "E-stop", "status": "aborted"}


async def test_shutdown_closes_every_open_trial(tmp_path: Path) -> None:
    recorder = Recorder(tmp_path)
    first = recorder.open_trial("c", 1, "a", recipe_json="{}", config={}, calibration=None)
    second = recorder.open_trial("c", 2, "b", recipe_json="{}", config={}, calibration=None)
    first.model_eta(time.monotonic_ns(), {"analytic": 0.001})
    paths = await recorder.shutdown()
    assert sorted(paths) == sorted([first.path, second.path])
    assert all(p.exists() and p.suffix == ".mcap" for p in paths)
    assert recorder.open_recordings == ()
    assert not list(tmp_path.rglob("*.part"))


def assert_conforms(value: Any, schema: dict[str, Any], where: str) -> None:
    """A check of the JSON Schema subset the recorder emits (type, properties, required,
    additionalProperties, enum, minimum, maximum): enough to catch a message and its schema
    drifting apart."""
    kind = schema.get("type")
    python_types = {"object": dict, "array": list, "string": str, "boolean": bool,
                    "integer": int, "number": (int, float)}
    if kind is not None:
        assert isinstance(value, python_types[kind]), f"{where}: {value!r} is not {kind}"
        if kind in ("integer", "number"):
            assert not isinstance(value, bool), f"{where}: bool is not a {kind}"
    if "enum" in schema:
        assert value in schema["enum"], where
    if "minimum" in schema:
        assert value >= schema["minimum"], where
    if "maximum" in schema:
        assert value <= schema["maximum"], where
    if kind == "object":
        properties = schema.get("properties", {})
        assert set(schema.get("required", [])) <= set(value), f"{where}: missing fields"
        for key, item in value.items():
            if key in properties:
                assert_conforms(item, properties[key], f"{where}.{key}")
            else:
                extra = schema.get("additionalProperties", True)
                assert extra is not False, f"{where}: {key} is not in the schema"
                if isinstance(extra, dict):
                    assert_conforms(item, extra, f"{where}.{key}")


def test_a_finished_recording_is_not_kept_alive_by_the_recorder(tmp_path: Path) -> None:
    # The soak (benchmarks/bench_soak.py) found the daemon's memory growing by ~40 kB a trial:
    # the recorder held every finished recording (its opening records, config and all).
    recorder = Recorder(tmp_path)

    def one_trial(seq: int) -> TrialRecording:
        recording = recorder.open_trial(CAMPAIGN, seq, "leak", recipe_json=json.dumps(RECIPE),
                                        config=CONFIG, calibration=None)
        recording.finish({}, "done").result(timeout=30)
        return recording

    finished = weakref.ref(one_trial(1))
    one_trial(2)
    gc.collect()
    assert finished() is None
