"""The recorder's boundary: bad input is refused with the field named and changes nothing;
the queue's byte budget drops and counts instead of blocking; a failed writer is reported."""

from __future__ import annotations

import json
import math
import re
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from pydantic import ValidationError

from labd.recorder import Recorder, RecorderError, RecordingClosedError, TrialClock, naming
from labd.recorder.mcap_file import TrialFile

POSE = {"x_mm": 1.0, "y_mm": 2.0, "z_mm": 3.0, "o_deg": 0.0, "a_deg": 90.0, "t_deg": 0.0}
SETPOINT = {"seq": 0, "s": 0.0, "v": 0.0, "a": 0.0, "pose": POSE}


@pytest.fixture
def recorder(tmp_path: Path) -> Recorder:
    return Recorder(tmp_path)


def open_trial(recorder: Recorder, **kwargs: Any) -> Any:
    arguments = {"recipe_json": "{}", "config": {}, "calibration": None, **kwargs}
    return recorder.open_trial("c", 1, "r", **arguments)


def topic_counts(path: Path) -> dict[str, int]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    by_id = {c.id: c.topic for c in summary.channels.values()}
    return {by_id[k]: v for k, v in summary.statistics.channel_message_counts.items()}


@pytest.mark.parametrize(("image", "error"), [
    (np.zeros((4, 4), dtype=np.uint16), ValueError),
    (np.zeros((4, 4, 3), dtype=np.uint8), ValueError),
    (np.zeros((0, 4), dtype=np.uint8), ValueError),
    ([[0, 1], [2, 3]], TypeError),
])
def test_bad_images_are_refused(recorder: Recorder, image: Any, error: type) -> None:
    recording = open_trial(recorder)
    with pytest.raises(error, match="image"):
        recording.image(time.monotonic_ns(), 1, image)
    path = recording.finish({}, "completed").result(timeout=30)
    assert "/camera/image" not in topic_counts(path)


@pytest.mark.parametrize("t_ns", [1.5e9, True, "123", None])
def test_timestamps_must_be_integer_ns(recorder: Recorder, t_ns: Any) -> None:
    recording = open_trial(recorder)
    with pytest.raises(TypeError, match="t_ns"):
        recording.setpoint(t_ns, SETPOINT)
    recording.abort("test")


def test_frame_id_must_be_a_non_negative_integer(recorder: Recorder) -> None:
    recording = open_trial(recorder)
    image = np.zeros((2, 2), dtype=np.uint8)
    with pytest.raises(ValueError, match="frame_id"):
        recording.image(time.monotonic_ns(), -1, image)
    with pytest.raises(TypeError, match="frame_id"):
        recording.image(time.monotonic_ns(), 1.0, image)
    recording.abort("test")


@pytest.mark.parametrize(("call", "payload", "field"), [
    ("setpoint", {**SETPOINT, "s": math.nan}, "s"),
    ("setpoint", {**SETPOINT, "pose": {**POSE, "z_mm": math.inf}}, "pose.z_mm"),
    ("setpoint", {**SETPOINT, "seq": -1}, "seq"),
    ("setpoint", {**SETPOINT, "jerk": 1.0}, "jerk"),
    ("setpoint", {k: v for k, v in SETPOINT.items() if k != "pose"}, "pose"),
    ("feedback", {"pose": POSE, "buffer_length": -2, "rtc_switch": True, "error_code": 0},
     "buffer_length"),
    ("eta", {"frame_id": 1, "ok": True, "eta_m": math.nan, "points_used": 5}, "eta_m"),
    ("eta", {"frame_id": 1, "ok": True, "points_used": 5, "coverage": 1.5}, "coverage"),
    ("model_eta", {"analytic": 0.0, "lstm": math.inf}, "lstm"),
    ("model_eta", {"enhanced": 0.0}, "analytic"),
])
def test_bad_json_payloads_name_the_field(recorder: Recorder, call: str,
                                          payload: dict[str, Any], field: str) -> None:
    recording = open_trial(recorder)
    with pytest.raises(ValidationError, match=re.escape(field)):
        getattr(recording, call)(time.monotonic_ns(), payload)
    path = recording.finish({}, "completed").result(timeout=30)
    assert topic_counts(path) == {}


def test_bad_events_are_refused(recorder: Recorder) -> None:
    recording = open_trial(recorder)
    with pytest.raises(ValidationError, match="kind"):
        recording.event(time.monotonic_ns(), "exploded")
    with pytest.raises(ValidationError, match=r"detail\.peak"):
        recording.event(time.monotonic_ns(), "finished", peak=math.nan)
    path = recording.finish({}, "completed").result(timeout=30)
    assert topic_counts(path) == {}


finite = st.floats(allow_nan=False, allow_infinity=False)
any_float = st.floats()


@settings(max_examples=60, deadline=None)
@given(s=any_float, v=any_float, a=any_float, x=any_float)
def test_a_setpoint_is_accepted_exactly_when_every_number_is_finite(
        s: float, v: float, a: float, x: float) -> None:
    from labd.recorder.topics import Setpoint
    payload = {"seq": 3, "s": s, "v": v, "a": a, "pose": {**POSE, "x_mm": x}}
    if all(math.isfinite(value) for value in (s, v, a, x)):
        message = Setpoint.model_validate(payload)
        assert json.loads(message.model_dump_json()) == payload
    else:
        with pytest.raises(ValidationError, match="finite"):
            Setpoint.model_validate(payload)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"recipe_json": "{not json"}, "recipe_json is not valid JSON"),
    ({"recipe_json": '{"dt": NaN}'}, "recipe_json contains NaN"),
    ({"recipe_json": "[1, 2]"}, "recipe_json must be a JSON object"),
    ({"config": {"tank": {"length": math.nan}}}, "config.tank"),
    ({"calibration": {"pixel_size_m": math.inf}}, "calibration.pixel_size_m"),
    ({"config": {"path": Path("/x")}}, "config.path"),
])
def test_bad_trial_inputs_are_refused_before_any_file_exists(
        tmp_path: Path, kwargs: dict[str, Any], match: str) -> None:
    recorder = Recorder(tmp_path)
    with pytest.raises(ValueError, match=re.escape(match)):
        open_trial(recorder, **kwargs)
    assert recorder.open_recordings == ()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("campaign", "seq", "recipe", "match"), [
    ("///", 1, "r", "campaign"), ("c", -1, "r", "seq"), ("c", 1, "  ", "recipe name")])
def test_bad_names_are_refused(tmp_path: Path, campaign: str, seq: int, recipe: str,
                               match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Recorder(tmp_path).open_trial(campaign, seq, recipe, recipe_json="{}", config={},
                                      calibration=None)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"queue_bytes": 0}, "queue_bytes"), ({"queue_bytes": 1.5e9}, "queue_bytes"),
    ({"flush_interval_s": 0.0}, "flush_interval_s"),
    ({"flush_interval_s": math.nan}, "flush_interval_s"),
    ({"flush_interval_s": 60.0}, "flush_interval_s"), ({"image_frame": ""}, "image_frame")])
def test_bad_recorder_settings_are_refused(tmp_path: Path, kwargs: dict[str, Any],
                                           match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Recorder(tmp_path, **kwargs)


def test_a_bad_trial_row_leaves_the_recording_open(recorder: Recorder) -> None:
    recording = open_trial(recorder)
    recording.setpoint(time.monotonic_ns(), SETPOINT)
    with pytest.raises(ValueError, match=r"trial_row\.peak_eta_m"):
        recording.finish({"peak_eta_m": math.nan}, "completed")
    with pytest.raises(ValueError, match="status"):
        recording.finish({}, "")
    assert recording.stats().state == "recording"
    recording.setpoint(time.monotonic_ns(), {**SETPOINT, "seq": 1})
    path = recording.finish({"peak_eta_m": None}, "completed").result(timeout=30)
    assert topic_counts(path) == {"/robot/setpoint": 2}


def test_nothing_is_accepted_after_finish(recorder: Recorder) -> None:
    recording = open_trial(recorder)
    future = recording.finish({}, "completed")
    with pytest.raises(RecordingClosedError):
        recording.setpoint(time.monotonic_ns(), SETPOINT)
    with pytest.raises(RecordingClosedError):
        recording.finish({}, "completed")
    assert recording.abort("late") is future
    future.result(timeout=30)


def test_a_full_queue_drops_and_counts_instead_of_blocking(tmp_path: Path) -> None:
    """A budget smaller than one frame refuses every frame, while small JSON messages fit."""
    recording = Recorder(tmp_path, queue_bytes=4000).open_trial(
        "c", 1, "r", recipe_json="{}", config={}, calibration=None)
    image = np.full((64, 64), 128, dtype=np.uint8)  # 4096 bytes, more than the whole budget
    t = time.monotonic_ns()
    accepted = [recording.image(t + k, k, image) for k in range(20)]
    assert accepted == [False] * 20
    assert recording.setpoint(t, SETPOINT) is True
    path = recording.finish({}, "completed").result(timeout=30)
    stats = recording.stats()
    assert stats.dropped == {"/camera/image": 20} and stats.messages_dropped == 20
    assert stats.written == {"/robot/setpoint": 1}
    assert topic_counts(path) == {"/robot/setpoint": 1}


def test_a_burst_over_the_budget_keeps_the_books_straight(tmp_path: Path) -> None:
    """Whatever the writer manages during a burst: written + dropped = offered, and the file
    holds exactly what was written; the high-water mark never exceeds the budget."""
    budget = 10 * 4096
    recording = Recorder(tmp_path, queue_bytes=budget).open_trial(
        "c", 1, "r", recipe_json="{}", config={}, calibration=None)
    image = np.full((64, 64), 7, dtype=np.uint8)
    t = time.monotonic_ns()
    for k in range(300):
        recording.image(t + k, k, image)
    path = recording.finish({}, "completed").result(timeout=30)
    stats = recording.stats()
    written = stats.written.get("/camera/image", 0)
    assert written + stats.dropped.get("/camera/image", 0) == 300
    assert topic_counts(path).get("/camera/image", 0) == written
    assert 0 < stats.queue_high_water_bytes <= budget
    assert stats.queued_bytes == 0 and stats.queued_messages == 0


def test_frames_overflowing_the_queue_leave_room_for_the_measurements(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With the writer stalled (a slow disk), frames fill their share of the budget and are
    dropped, while every setpoint-sized message still fits in the reserve."""
    gate = threading.Event()
    write_image = TrialFile.write_image

    def stalled(self: TrialFile, *args: Any) -> int:
        gate.wait(timeout=30)
        return write_image(self, *args)

    monkeypatch.setattr(TrialFile, "write_image", stalled)
    recording = Recorder(tmp_path, queue_bytes=64 * 4096).open_trial(
        "c", 1, "r", recipe_json="{}", config={}, calibration=None)
    image = np.full((64, 64), 9, dtype=np.uint8)
    t = time.monotonic_ns()
    for k in range(100):
        recording.image(t + k, k, image)
        recording.model_eta(t + k, {"analytic": 0.0})
    gate.set()
    path = recording.finish({}, "completed").result(timeout=30)
    stats = recording.stats()
    assert stats.dropped.get("/camera/image", 0) > 0
    assert "/model/eta" not in stats.dropped
    assert topic_counts(path)["/model/eta"] == 100


def test_a_failed_writer_is_reported_and_nothing_is_silently_lost(tmp_path: Path) -> None:
    blocker = tmp_path / "data"
    blocker.write_text("a file where the data directory should be")
    recording = Recorder(blocker).open_trial("c", 1, "r", recipe_json="{}", config={},
                                             calibration=None)
    offered = 50
    for k in range(offered):
        recording.setpoint(time.monotonic_ns(), {**SETPOINT, "seq": k})
    with pytest.raises(RecorderError, match=r"\.part is left for recovery"):
        recording.finish({}, "completed").result(timeout=30)
    stats = recording.stats()
    assert stats.state == "failed" and stats.error is not None
    assert stats.written == {}
    assert stats.lost + stats.messages_dropped == offered


def test_clock_maps_monotonic_to_wall_linearly() -> None:
    clock = TrialClock(wall0_ns=1_700_000_000_000_000_000, mono0_ns=5_000)
    assert clock.log_time(5_000) == clock.wall0_ns
    assert clock.log_time(5_000 + 123) - clock.log_time(5_000) == 123
    with pytest.raises(ValueError, match="outside"):
        clock.log_time(-clock.wall0_ns)
    assert clock.log_time(np.int64(6_000)) == clock.wall0_ns + 1_000


@settings(max_examples=200, deadline=None)
@given(st.text())
def test_safe_names_are_one_portable_path_component(text: str) -> None:
    try:
        name = naming.safe_name(text, "campaign")
    except ValueError as exc:
        assert "campaign" in str(exc)
        assert not re.search(r"[A-Za-z0-9_]", text)  # nothing usable was there
        return
    assert re.fullmatch(r"[A-Za-z0-9_]([A-Za-z0-9._-]*[A-Za-z0-9_])?", name)
    assert len(name) <= 80 and name not in (".", "..")


def test_the_start_instant_names_the_file(tmp_path: Path) -> None:
    an_hour_ago = time.monotonic_ns() - 3600 * 10**9
    recording = Recorder(tmp_path).open_trial("c", 2, "r", recipe_json="{}", config={},
                                              calibration=None, started_monotonic_ns=an_hour_ago)
    expected = naming.utc_stamp(recording.clock.log_time(an_hour_ago))
    assert recording.path.name == f"{expected}_0002_r.mcap"
    assert recording.finish({}, "completed").result(timeout=30).name == recording.path.name


def test_trial_stem_sorts_by_time_and_names_seq_and_recipe() -> None:
    one_day_and_a_bit_ns = 86_400 * 10**9 + 3_661 * 10**9 + 999_999_999
    stem = naming.trial_stem(one_day_and_a_bit_ns, 12, "trap + ZV")
    assert stem == "19700102T010101.999Z_0012_trap-ZV"
    assert naming.trial_stem(0, 12, "a") < naming.trial_stem(1_000_000, 12, "a")
    part = Path("/d/c") / (stem + ".mcap.part")
    assert naming.recovered_path(part).name == stem + ".recovered.mcap"
