"""Crash recovery: a `.part` left by a killed writer, or cut at any byte, becomes a readable,
indexed `….recovered.mcap` that keeps every complete message and says it was recovered."""

from __future__ import annotations

import contextlib
import json
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Attachment, Chunk, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk

from labd.recorder import Recorder, recover, recover_part
from labd.recorder import metadata as md

REPO = Path(__file__).resolve().parents[1]
POSE = {"x_mm": 1.0, "y_mm": 2.0, "z_mm": 3.0, "o_deg": 0.0, "a_deg": 90.0, "t_deg": 0.0}


def read_back(path: Path) -> dict[str, Any]:
    """Everything in a file through the official reader's index (so the index must exist)."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(channel.topic, message) for _, channel, message in
                    reader.iter_messages(log_time_order=False)]
        meta = {record.name: md.decode(record.metadata) for record in reader.iter_metadata()}
        attachments = [a.name for a in reader.iter_attachments()]
    return {"summary": summary, "messages": messages, "metadata": meta,
            "attachments": attachments}


def wait_until_flushed(recording: Any, count: int) -> None:
    deadline = time.monotonic() + 20
    while recording.stats().flushed_messages < count:
        assert time.monotonic() < deadline, "the writer never flushed"
        time.sleep(0.002)


CRASHING_WRITER = textwrap.dedent("""
    import json, os, signal, sys, time
    from pathlib import Path
    import numpy as np
    from labd.recorder import Recorder

    recording = Recorder(Path(sys.argv[1]), flush_interval_s=0.05).open_trial(
        "crash", 5, "victim", recipe_json=json.dumps({"name": "victim"}),
        config={"k": 1}, calibration=None)
    pose = {"x_mm": 1.0, "y_mm": 2.0, "z_mm": 3.0, "o_deg": 0.0, "a_deg": 90.0, "t_deg": 0.0}
    image = (np.arange(48 * 64) % 251).astype(np.uint8).reshape(48, 64)
    t0 = time.monotonic_ns()
    def setpoint(k):
        recording.setpoint(t0 + 4_000_000 * k, {"seq": k, "s": 1e-4 * k, "v": 0.0, "a": 0.0,
                                                "pose": pose})
    sent = 0
    for k in range(200):
        setpoint(k)
        sent += 1
        if k % 2 == 0:
            recording.image(t0 + 4_000_000 * k, k, image)
            sent += 1
    deadline = time.monotonic() + 20
    while recording.stats().flushed_messages < sent:
        if time.monotonic() > deadline:
            sys.exit(2)
        time.sleep(0.002)
    print(recording.part_path, flush=True)
    for k in range(200, 260):  # still in the chunk being built when the kill lands
        setpoint(k)
    os.kill(os.getpid(), signal.SIGKILL)
""")


def test_a_killed_writer_leaves_a_part_that_recovers_every_flushed_message(
        tmp_path: Path) -> None:
    child = subprocess.run([sys.executable, "-c", CRASHING_WRITER, str(tmp_path)], cwd=REPO,
                           capture_output=True, text=True, timeout=120)
    assert child.returncode == -9, child.stderr
    part = Path(child.stdout.strip())
    assert part.exists() and part.name.endswith(".mcap.part")

    (recovered,) = recover(tmp_path)
    assert recovered == part.with_name(part.name.replace(".mcap.part", ".recovered.mcap"))
    assert not part.exists()
    contents = read_back(recovered)
    assert contents["summary"] is not None and contents["summary"].chunk_indexes
    setpoints = [json.loads(m.data)["seq"] for topic, m in contents["messages"]
                 if topic == "/robot/setpoint"]
    images = [m.sequence for topic, m in contents["messages"] if topic == "/camera/image"]
    assert setpoints[:200] == list(range(200)) and len(setpoints) <= 260
    assert setpoints == list(range(len(setpoints)))
    assert images == list(range(0, 200, 2))
    recovery = contents["metadata"]["labd.recovery"]
    assert recovery["file_was_complete"] is False and recovery["source"] == part.name
    assert recovery["messages"]["/robot/setpoint"] == len(setpoints)
    assert contents["metadata"]["labd.recipe"] == {"name": "victim"}
    assert "labd.trial" not in contents["metadata"]  # the trial never finished
    assert contents["attachments"] == ["recipe.json"]


class Files(dict[str, bytes]):
    def __repr__(self) -> str:  # hypothesis prints fixtures on failure; not the bytes, please
        return f"Files({ {k: len(v) for k, v in self.items()} } bytes)"


@pytest.fixture(scope="module")
def reference_parts(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    """A crashed `.part` (several flushed chunks, no summary) and the same trial finished."""
    data_dir = tmp_path_factory.mktemp("reference")
    recording = Recorder(data_dir, flush_interval_s=0.001).open_trial(
        "c", 1, "r", recipe_json=json.dumps({"name": "r"}), config={"a": 1}, calibration=None)
    t0 = time.monotonic_ns()
    sent = 0
    for batch in range(6):
        for k in range(batch * 8, batch * 8 + 8):
            t = t0 + 4_000_000 * k
            recording.setpoint(t, {"seq": k, "s": 0.0, "v": 0.0, "a": 0.0, "pose": POSE})
            recording.model_eta(t, {"analytic": -1e-5 * k})
            recording.image(t, k, np.full((24, 32), k, dtype=np.uint8))
            sent += 3
        wait_until_flushed(recording, sent)
    crashed = recording.part_path.read_bytes()
    finished = recording.finish({"frames": 48}, "completed").result(timeout=30).read_bytes()
    return Files(crashed=crashed, finished=finished)


def complete_prefix(data: bytes, cut: int) -> tuple[list[tuple[int, bytes]], set[str]]:
    """The oracle: the messages (log_time, data) of the chunks, and the names of the metadata
    records, that end at or before byte `cut` of the untruncated file."""
    messages: list[tuple[int, bytes]] = []
    names: set[str] = set()
    with tempfile.TemporaryFile() as f:
        f.write(data)
        f.seek(0)
        records = StreamReader(f, emit_chunks=True).records
        with contextlib.suppress(EndOfFile):  # a crashed file just stops after its last chunk
            for record in records:
                if f.tell() > cut:
                    break
                if isinstance(record, Chunk):
                    messages += [(r.log_time, r.data) for r in breakup_chunk(record)
                                 if isinstance(r, Message)]
                elif isinstance(record, Metadata):
                    names.add(record.name)
                elif isinstance(record, Attachment):
                    names.add("attachment:" + record.name)
    return messages, names


@settings(max_examples=40, deadline=None)
@given(which=st.sampled_from(["crashed", "finished"]), fraction=st.floats(0.0, 1.0))
@example(which="crashed", fraction=0.0)
@example(which="crashed", fraction=1.0)
@example(which="finished", fraction=1.0)
@example(which="finished", fraction=0.9999)
def test_a_part_cut_at_any_byte_recovers_exactly_its_complete_chunks(
        reference_parts: dict[str, bytes], which: str, fraction: float) -> None:
    data = reference_parts[which]
    cut = round(fraction * len(data))
    expected_messages, expected_names = complete_prefix(data, cut)
    with tempfile.TemporaryDirectory() as directory:
        part = Path(directory) / "20260101T000000.000Z_0001_r.mcap.part"
        part.write_bytes(data[:cut])
        recovered = recover_part(part)
        contents = read_back(recovered)
    assert contents["summary"] is not None
    assert [(m.log_time, m.data) for _, m in contents["messages"]] == expected_messages
    names = set(contents["metadata"]) | {"attachment:" + a for a in contents["attachments"]}
    assert names == expected_names | {"labd.recovery"}
    recovery = contents["metadata"]["labd.recovery"]
    assert recovery["bytes_in_part"] == cut
    footer_read = which == "finished" and cut >= len(data) - 8  # only the end magic cut off
    assert recovery["file_was_complete"] == footer_read
    assert sum(recovery["messages"].values()) == len(expected_messages)


def test_the_reference_has_several_chunks(reference_parts: dict[str, bytes]) -> None:
    """Guard for the property above: cuts only mean something across several chunks."""
    crashed = reference_parts["crashed"]
    messages, _ = complete_prefix(crashed, len(crashed))
    assert len(messages) == 6 * 8 * 3
    with tempfile.TemporaryFile() as f:
        f.write(crashed)
        f.seek(0)
        chunks: list[Chunk] = []
        with contextlib.suppress(EndOfFile):
            chunks += (r for r in StreamReader(f, emit_chunks=True).records
                       if isinstance(r, Chunk))
    assert len(chunks) >= 6 and {c.compression for c in chunks} == {"lz4"}


def test_recovery_skips_files_still_being_written(tmp_path: Path) -> None:
    recorder = Recorder(tmp_path)
    open_now = recorder.open_trial("c", 1, "live", recipe_json="{}", config={},
                                   calibration=None)
    open_now.model_eta(time.monotonic_ns(), {"analytic": 0.0})
    wait_until_flushed(open_now, 1)
    stale = tmp_path / "c" / "20250101T000000.000Z_0009_old.mcap.part"
    shutil.copyfile(open_now.part_path, stale)
    assert recorder.recover() == [tmp_path / "c" / "20250101T000000.000Z_0009_old.recovered.mcap"]
    assert open_now.part_path.exists()
    path = open_now.finish({}, "completed").result(timeout=30)
    assert [t for t, _ in read_back(path)["messages"]] == ["/model/eta"]


def test_a_recovery_interrupted_before_its_rename_is_simply_redone(tmp_path: Path) -> None:
    part = tmp_path / "x.mcap.part"
    part.write_bytes(b"\x89MCAP0\r\n")  # a crash right after the magic
    scratch = tmp_path / "x.recovering"
    scratch.write_bytes(b"half a recovery")
    recovered = recover_part(part)
    assert recovered == tmp_path / "x.recovered.mcap" and not scratch.exists()
    contents = read_back(recovered)
    assert contents["messages"] == [] and "labd.recovery" in contents["metadata"]
