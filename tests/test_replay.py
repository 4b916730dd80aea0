"""The file-backed mock: an MCAP written with the official writer, replayed frame for frame."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap_protobuf.writer import Writer
from pydantic import ValidationError

from drivers.ids.config import CameraConfig, ReplayConfig
from drivers.ids.replay import ReplayCamera
from drivers.ids.source import CameraError

T0 = 1_765_000_000_000_000_000
PERIOD = 5_555_556


def recorded_images(n: int, shape: tuple[int, int] = (24, 40)) -> list[np.ndarray]:
    rng = np.random.default_rng(11)
    return [rng.integers(0, 256, size=shape, dtype=np.uint8) for _ in range(n)]


def write_mcap(path: Path, images: list[np.ndarray], sequences: list[int], *,
               encoding: str = "mono8", pad: int = 0) -> None:
    with path.open("wb") as f, Writer(f) as writer:
        for image, seq in zip(images, sequences, strict=True):
            h, w = image.shape
            step = w + pad
            rows = np.zeros((h, step), np.uint8)
            rows[:, :w] = image
            t = T0 + seq * PERIOD
            msg = RawImage(width=w, height=h, encoding=encoding, step=step, data=rows.tobytes(),
                           frame_id="camera")
            msg.timestamp.FromNanoseconds(t)
            writer.write_message("/camera/image", msg, log_time=t, publish_time=t, sequence=seq)


def replay_config(path: Path, **replay: object) -> CameraConfig:
    return CameraConfig(driver="replay", replay=ReplayConfig(path=path, **replay))


async def read_all(camera: ReplayCamera) -> list:
    async with camera:
        await camera.start()
        frames = [frame async for frame in camera]
        await camera.stop()
    return frames


async def test_mcap_replays_frame_for_frame_with_its_gap(tmp_path: Path) -> None:
    images = recorded_images(30)
    sequences = [100 + k for k in range(31) if k != 10]  # frame 110 was lost when recording
    path = tmp_path / "trial.mcap"
    write_mcap(path, images, sequences, pad=8)
    camera = ReplayCamera(replay_config(path, speed=0))
    frames = await read_all(camera)
    assert [f.frame_id for f in frames] == sequences
    assert [f.device_time_ns for f in frames] == [T0 + s * PERIOD for s in sequences]
    for frame, image in zip(frames, images, strict=True):
        np.testing.assert_array_equal(frame.image, image)
    gap = next(f for f in frames if f.frame_id == 111)
    assert gap.drops.missing == 1
    assert frames[-1].drops.missing_total == 1
    # Host times keep the recorded spacing.
    host = np.array([f.host_time_ns for f in frames])
    np.testing.assert_array_equal(np.diff(host), np.diff([f.device_time_ns for f in frames]))
    assert camera.settings is not None
    assert (camera.settings.roi.width, camera.settings.roi.height) == (40, 24)
    assert camera.settings.frame_rate == pytest.approx(1e9 / PERIOD)


async def test_mcap_replays_at_its_recorded_rate_times_speed(tmp_path: Path) -> None:
    images = recorded_images(12)
    path = tmp_path / "trial.mcap"
    write_mcap(path, images, list(range(12)))
    frames = await read_all(ReplayCamera(replay_config(path, speed=4.0)))
    assert len(frames) == 12
    # Each frame is scheduled at its recorded offset divided by the speed.
    offsets = np.array([f.host_time_ns - frames[0].host_time_ns for f in frames])
    np.testing.assert_allclose(offsets, np.arange(12) * PERIOD / 4, atol=1)


async def test_loop_plays_the_file_again_with_ids_that_keep_counting(tmp_path: Path) -> None:
    path = tmp_path / "trial.mcap"
    write_mcap(path, recorded_images(5), list(range(5)))
    camera = ReplayCamera(replay_config(path, speed=0, loop=True))
    async with camera:
        await camera.start()
        frames = [await camera.next_frame() for _ in range(12)]
        await camera.stop()
    assert [f.frame_id for f in frames] == list(range(12))
    assert all(f.drops.missing == 0 for f in frames)
    assert np.all(np.diff([f.host_time_ns for f in frames]) > 0)


async def test_image_folder_replays_in_name_order(tmp_path: Path) -> None:
    images = recorded_images(6)
    for k, image in enumerate(images):
        cv2.imwrite(str(tmp_path / f"frame_{k:04d}.png"), image)
    (tmp_path / "notes.txt").write_text("not an image")
    frames = await read_all(ReplayCamera(replay_config(tmp_path, speed=0, folder_rate=100.0)))
    assert [f.frame_id for f in frames] == list(range(6))
    for frame, image in zip(frames, images, strict=True):
        np.testing.assert_array_equal(frame.image, image)
    assert frames[1].device_time_ns - frames[0].device_time_ns == 10_000_000


async def test_a_non_mono8_recording_is_refused_with_its_encoding(tmp_path: Path) -> None:
    path = tmp_path / "rgb.mcap"
    write_mcap(path, recorded_images(2), [0, 1], encoding="rgb8")
    camera = ReplayCamera(replay_config(path, speed=0))
    with pytest.raises(CameraError, match="'rgb8'"):
        await camera.open()


async def test_missing_file_and_empty_topic_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(CameraError, match="does not exist"):
        await ReplayCamera(replay_config(tmp_path / "nope.mcap")).open()
    path = tmp_path / "trial.mcap"
    write_mcap(path, recorded_images(2), [0, 1])
    with pytest.raises(CameraError, match="no /other frames"):
        await ReplayCamera(replay_config(path, topic="/other")).open()


def test_replay_config_needs_a_path_and_a_sane_speed() -> None:
    with pytest.raises(ValidationError, match=r"replay\.path is required"):
        CameraConfig(driver="replay")
    with pytest.raises(ValidationError, match="speed"):
        ReplayConfig(path=Path("x.mcap"), speed=-1)


async def test_a_synthetic_trial_recorded_by_labd_replays_frame_for_frame(tmp_path: Path) -> None:
    import asyncio
    import math

    from drivers.ids.config import Roi, SyntheticConfig
    from drivers.ids.synthetic import SyntheticCamera
    from labd.recorder.recorder import Recorder

    config = CameraConfig(roi=Roi(x=0, y=520, width=256, height=96),
                          synthetic=SyntheticConfig(realtime=False, drop_frames=(7, 8, 30)))
    camera = SyntheticCamera(config, lambda t: 0.001 * math.sin(t * 2e-8), tank_length_m=0.06)
    async with camera:
        await camera.start()
        originals = [await camera.next_frame() for _ in range(40)]
        await camera.stop()
    recording = Recorder(tmp_path).open_trial("replay", 1, "synthetic", recipe_json="{}",
                                              config={}, calibration=None)
    for frame in originals:
        assert recording.image(frame.host_time_ns, frame.frame_id, frame.image)
    path = await asyncio.wrap_future(recording.finish({}, "completed"))

    replayed = await read_all(ReplayCamera(replay_config(path, speed=0)))
    assert [f.frame_id for f in replayed] == [f.frame_id for f in originals]
    assert [f.drops.missing for f in replayed] == [f.drops.missing for f in originals]
    for copy, original in zip(replayed, originals, strict=True):
        np.testing.assert_array_equal(copy.image, original.image)
    # log_time is the host time on the trial's wall clock: the spacing survives exactly.
    np.testing.assert_array_equal(np.diff([f.device_time_ns for f in replayed]),
                                  np.diff([f.host_time_ns for f in originals]))
