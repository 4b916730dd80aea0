"""Recording modes (issue 12): the band of rows the vision tracks with a full frame every N, and
frame decimation, both with η at the full rate. Round trips through real MCAP files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from labd.recorder import Recorder
from labd.recorder.modes import FrameSelector, ImageRecording, band_rows, cut_band
from labd.recorder.topics import CAMERA_BAND, CAMERA_BAND_GEOMETRY, CAMERA_IMAGE, SLOSH_ETA
from tests.daemon_helpers import QUICK_POLICY, quick_recipe, running, wait_for

RNG = np.random.default_rng(12)


@settings(max_examples=60, deadline=None)
@given(height=st.integers(8, 120), width=st.integers(1, 90), half=st.integers(1, 70),
       slope=st.floats(-3, 3), intercept=st.floats(-200, 300))
def test_a_band_puts_back_exactly_the_pixels_it_was_cut_from(
        height: int, width: int, half: int, slope: float, intercept: float) -> None:
    frame = RNG.integers(0, 256, size=(height, width), dtype=np.uint8)
    band = cut_band(frame, slope, intercept, half)
    assert band.pixels.shape == (min(2 * half + 1, height), width)
    rows = band_rows(band, height)
    assert rows.min() >= 0 and rows.max() < height
    assert np.array_equal(frame[rows, np.arange(width)[None, :]], band.pixels)


def test_the_band_follows_the_surface_line() -> None:
    frame = np.zeros((100, 50), dtype=np.uint8)
    columns = np.arange(50)
    surface = np.rint(0.5 * columns + 20).astype(int)
    frame[surface, columns] = 255  # a bright line where the surface is
    band = cut_band(frame, 0.5, 20.0, 3)
    assert band.pixels.shape == (7, 50)
    assert np.all(band.pixels[3] == 255) and band.pixels.sum() == 255 * 50  # centred row


def test_selectors_keep_what_their_mode_says() -> None:
    frame = np.ones((40, 30), dtype=np.uint8)
    decimate = FrameSelector(ImageRecording(mode="decimate", keep_every=4))
    kept = [decimate.select(frame, True, 0.0, 20.0) is not None for _ in range(12)]
    assert kept == [True, False, False, False] * 3
    band = FrameSelector(ImageRecording(mode="band", full_frame_every=5, band_half_height_px=2),
                         roi_offset=(0, 10))
    out = [band.select(frame, True, 0.0, 5.0) for _ in range(10)]
    assert [o is frame for o in out] == [True, False, False, False, False] * 2
    assert out[1].pixels.shape == (5, 30) and out[1].intercept_px == 15.0  # ROI row 5 + 10
    assert band.select(frame, False, np.nan, np.nan) is frame  # no fit: kept whole
    full = FrameSelector(ImageRecording())
    assert all(full.select(frame, True, 0.0, 1.0) is frame for _ in range(3))


@pytest.mark.parametrize(("config", "expected"), [
    (ImageRecording(), 1.0),
    (ImageRecording(mode="decimate", keep_every=4), 0.25),
    (ImageRecording(mode="band", band_half_height_px=24, full_frame_every=30),
     1 / 30 + 29 / 30 * 49 / 400)])
def test_stored_fraction(config: ImageRecording, expected: float) -> None:
    assert config.stored_fraction(400) == pytest.approx(expected)


def test_band_frames_round_trip_through_a_trial_file(tmp_path: Path) -> None:
    recording = Recorder(tmp_path).open_trial("modes", 1, "band", recipe_json='{"name": "band"}',
                                              config={}, calibration=None)
    frames = [RNG.integers(0, 256, size=(60, 40), dtype=np.uint8) for _ in range(6)]
    selector = FrameSelector(ImageRecording(mode="band", full_frame_every=3,
                                            band_half_height_px=4))
    t0 = recording.clock.mono0_ns
    for k, frame in enumerate(frames):
        kept = selector.select(frame, True, 0.2, 25.0)
        if kept is frame:
            recording.image(t0 + k, k, frame)
        else:
            recording.band(t0 + k, k, kept, frame.shape)
        recording.eta(t0 + k, {"frame_id": k, "ok": True, "eta_m": 1e-3, "points_used": 10})
    path = recording.finish({}, "done").result(30)

    seen: dict[str, list[tuple[int, object]]] = {}
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message in reader.iter_messages(log_time_order=True):
            data = (RawImage.FromString(message.data) if channel.topic in (CAMERA_IMAGE,
                                                                           CAMERA_BAND)
                    else json.loads(message.data))
            seen.setdefault(channel.topic, []).append((message.sequence, data))
    assert [s for s, _ in seen[SLOSH_ETA]] == list(range(6))  # η for every frame
    assert [s for s, _ in seen[CAMERA_IMAGE]] == [0, 3]
    assert [s for s, _ in seen[CAMERA_BAND]] == [1, 2, 4, 5]
    for (k, image), (_, geometry) in zip(seen[CAMERA_BAND], seen[CAMERA_BAND_GEOMETRY],
                                         strict=True):
        assert geometry["frame_id"] == k and geometry["frame_height"] == 60
        pixels = np.frombuffer(image.data, dtype=np.uint8).reshape(image.height, image.width)
        band = cut_band(frames[k], geometry["image_slope"], geometry["intercept_px"],
                        geometry["half_height_px"])
        assert np.array_equal(pixels, band.pixels)
        rows = band_rows(band, geometry["frame_height"])
        assert np.array_equal(frames[k][rows, np.arange(40)[None, :]], pixels)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["band", "decimate"])
def test_the_daemon_records_in_each_mode_with_eta_at_the_full_rate(
        tmp_path: Path, mode: str) -> None:
    with running(tmp_path, LABD_RECORDER__IMAGES__MODE=mode) as (daemon, client):
        item = client.add(recipe=quick_recipe(mode), name="modes",
                          policy=QUICK_POLICY)["item_ids"][0]
        wait_for(lambda: client.call("queue.get", {"id": item})["item"]["state"] == "done",
                 90, "the trial", daemon)
        result = client.call("queue.get", {"id": item})["results"][-1]
    counts: dict[str, int] = {}
    with open(result["file_path"], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    for channel_id, n in summary.statistics.channel_message_counts.items():
        counts[summary.channels[channel_id].topic] = n
    frames = result["details"]["frames"]
    assert counts[SLOSH_ETA] == frames > 50
    if mode == "decimate":
        assert counts[CAMERA_IMAGE] == -(-frames // 4) and CAMERA_BAND not in counts
    else:
        assert counts[CAMERA_IMAGE] + counts.get(CAMERA_BAND, 0) == frames
        assert counts.get(CAMERA_BAND, 0) > frames // 2  # most frames are bands
        assert counts[CAMERA_BAND_GEOMETRY] == counts[CAMERA_BAND]
