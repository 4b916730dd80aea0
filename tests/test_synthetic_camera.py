"""The synthetic camera: the twin's η on the right time base, drops where they were injected."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from pydantic import ValidationError

from drivers.ids.config import CameraConfig, Roi, SyntheticConfig
from drivers.ids.source import CameraError, Frame
from drivers.ids.synthetic import FrameBuffers, SyntheticCamera, render_spec
from drivers.twin.render import render_mean

TANK_LENGTH = 0.060
SMALL_ROI = Roi(x=800, y=520, width=320, height=160)


def wave(t_ns: int) -> float:
    """A 3 Hz slosh of 2 mm, as a function of host time."""
    return 0.002 * math.sin(2 * math.pi * 3.0 * t_ns * 1e-9)


def camera(**synthetic: object) -> SyntheticCamera:
    options = {"realtime": False, **synthetic}
    config = CameraConfig(roi=SMALL_ROI, synthetic=SyntheticConfig(**options))
    return SyntheticCamera(config, wave, tank_length_m=TANK_LENGTH)


async def take(source: SyntheticCamera, n: int) -> list[Frame]:
    async with source:
        await source.start()
        frames = [await source.next_frame() for _ in range(n)]
        await source.stop()
    return frames


async def test_frames_carry_the_twin_eta_at_their_host_time() -> None:
    frames = await take(camera(clock_drift_ppm=80.0, clock_offset_s=5000.0), 400)
    assert [f.frame_id for f in frames] == list(range(400))
    for frame in frames:
        assert frame.image.shape == SMALL_ROI.shape and frame.image.dtype == np.uint8
        assert frame.truth is not None
        assert frame.truth.eta_m == wave(frame.truth.time_ns)
        # The host time comes from the device clock through the latch fit: within 1 ms.
        assert abs(frame.host_time_ns - frame.truth.time_ns) < 1_000_000
        assert frame.drops.missing_total == 0
    device = np.diff([f.device_time_ns for f in frames])
    # The device clock runs 80 ppm fast against the 180 fps exposure grid.
    assert np.mean(device) == pytest.approx(1e9 / 180 * (1 + 80e-6), rel=1e-7)
    assert frames[0].device_time_ns == pytest.approx(5000e9, abs=1e7)


async def test_a_drop_injected_at_frame_k_is_reported_at_frame_k() -> None:
    injected = (5, 17, 18, 100)
    frames = await take(camera(drop_frames=injected, incomplete_frames=(40,)), 120)
    delivered = [f.frame_id for f in frames]
    assert not set(injected) & set(delivered)
    reported = [i for f in frames for i in range(f.frame_id - f.drops.missing, f.frame_id)]
    assert reported == list(injected)
    assert frames[-1].drops.missing_total == len(injected)
    by_id = {f.frame_id: f for f in frames}
    assert by_id[19].drops.missing == 2
    assert by_id[40].incomplete and not by_id[41].incomplete
    assert by_id[40].drops.incomplete_total == 1
    assert np.all(by_id[40].image[SMALL_ROI.height // 2:] == 0)


async def test_random_drops_are_accounted_for_exactly() -> None:
    frames = await take(camera(drop_probability=0.1, seed=4), 300)
    ids = [f.frame_id for f in frames]
    lost = set(range(ids[-1] + 1)) - set(ids)
    assert lost, "with p = 0.1 over 300 frames some must be lost"
    assert frames[-1].drops.missing_total == len(lost)


async def test_image_shows_the_truth_surface() -> None:
    (frame,) = await take(camera(noise=False), 1)
    assert frame.truth is not None
    line = frame.truth.render
    columns = np.arange(SMALL_ROI.width)
    rows = np.arange(SMALL_ROI.height)[:, None]
    surface = line.rows(columns)[None, :]
    image = frame.image.astype(float)
    assert np.all(image[rows < surface - 6] > 150)  # lit air above
    assert np.all(image[rows > surface + 6] < 40)  # dark liquid below
    # The truth line's slope is 2η/L in the image (rows grow downward, s with the column).
    assert line.image_slope == pytest.approx(-2 * frame.truth.eta_m / TANK_LENGTH)


async def test_realtime_frames_map_to_the_host_clock_within_a_millisecond() -> None:
    frames = await take(camera(realtime=True), 20)
    for frame in frames:
        assert frame.truth is not None
        assert abs(frame.host_time_ns - frame.truth.time_ns) < 1_000_000
        assert frame.received_ns >= frame.truth.time_ns


async def test_configure_is_validated_and_refused_while_running() -> None:
    source = camera()
    async with source:
        with pytest.raises(ValueError, match="exposure_s"):
            await source.configure(exposure_s=0.01)  # longer than 1/180 s
        with pytest.raises(ValueError, match="width"):
            await source.configure(roi={"x": 0, "y": 0, "width": 0, "height": 10})
        assert source.settings is not None and source.settings.roi == SMALL_ROI
        applied = await source.configure(roi=Roi(x=0, y=500, width=200, height=100))
        assert applied.roi.shape == (100, 200)
        await source.start()
        with pytest.raises(CameraError, match="stop the camera"):
            await source.configure(frame_rate=100.0)
        frame = await source.next_frame()
        assert frame.image.shape == (100, 200)
        await source.stop()


def test_synthetic_config_names_bad_fields() -> None:
    with pytest.raises(ValidationError, match="drop_probability"):
        SyntheticConfig(drop_probability=1.5)
    with pytest.raises(ValidationError, match="axis_sign"):
        SyntheticConfig(axis_sign=2)


def test_make_source_builds_the_configured_driver() -> None:
    from drivers.ids import PeakCamera, ReplayCamera, make_source

    assert isinstance(make_source(CameraConfig(driver="ids")), PeakCamera)
    replay = CameraConfig(driver="replay", replay={"path": "x.mcap"})
    assert isinstance(make_source(replay), ReplayCamera)
    synthetic = make_source(CameraConfig(), eta_at=wave, tank_length_m=TANK_LENGTH)
    assert isinstance(synthetic, SyntheticCamera)
    with pytest.raises(ValueError, match="eta_at"):
        make_source(CameraConfig())


async def test_meniscus_frames_come_from_the_exact_renderer() -> None:
    frames = await take(camera(meniscus=True, noise=False), 2)
    assert frames[1].truth is not None
    config = CameraConfig(roi=SMALL_ROI, synthetic=SyntheticConfig(meniscus=True, noise=False))
    mean, _ = render_mean(render_spec(config, TANK_LENGTH), frames[1].truth.eta_m)
    np.testing.assert_array_equal(frames[1].image, np.clip(np.rint(mean), 0, 255))


def test_frame_buffers_lose_only_exposures_that_find_every_buffer_waiting() -> None:
    buffers = FrameBuffers(2)
    assert buffers.admits(0)
    buffers.hand_over(100)  # frame 0, exposed at 0, handed over late at 100
    assert buffers.admits(10)
    buffers.hand_over(100)  # frame 1 waited for the same hold
    assert not buffers.admits(20)  # frames 0 and 1 still held both buffers at 20
    assert not buffers.admits(99)
    assert buffers.admits(100)  # both were handed over by then
    with pytest.raises(ValueError, match="count"):
        FrameBuffers(0)


class HeldClock:
    """A host clock that follows the frames the camera asks the twin for, and jumps ahead by
    `hold_ns` while frame `held` is drawn: the producer thread held up that long."""

    def __init__(self, held: int, hold_ns: int) -> None:
        self.now = time.monotonic_ns()
        self.held, self.hold_ns = held, hold_ns
        self.asked = 0

    def __call__(self) -> int:
        return self.now

    def eta_at(self, t_ns: int) -> float:
        self.now = max(self.now, t_ns + (self.hold_ns if self.asked == self.held else 0))
        self.asked += 1
        return wave(t_ns)


def held_camera(held: int, hold_s: float) -> tuple[SyntheticCamera, HeldClock]:
    clock = HeldClock(held, round(hold_s * 1e9))
    config = CameraConfig(roi=SMALL_ROI, buffer_count=16,
                          synthetic=SyntheticConfig(realtime=True, noise=False))
    return SyntheticCamera(config, clock.eta_at, tank_length_m=TANK_LENGTH, clock=clock), clock


async def test_a_late_producer_delivers_what_its_buffers_hold() -> None:
    # Held 50 ms (9 periods) at frame 10: the driver's 16 buffers hold every exposure meanwhile,
    # so they all arrive, late, where a producer skipping late exposures lost 8.
    camera_, _ = held_camera(held=10, hold_s=0.050)
    frames = await take(camera_, 60)
    assert [f.frame_id for f in frames] == list(range(60))
    assert frames[-1].drops.underruns_total == 0


async def test_a_hold_longer_than_the_buffers_loses_the_exposures_after_them() -> None:
    # Held 197 ms (35.5 periods) at frame 10: frames 11–25 take the 15 buffers frame 10 left
    # free, 26–45 find all 16 waiting and are lost, frame 46 is exposed after the hold.
    camera_, _ = held_camera(held=10, hold_s=0.197)
    frames = await take(camera_, 60)
    ids = [f.frame_id for f in frames]
    assert ids == [*range(26), *range(46, 80)]
    by_id = {f.frame_id: f for f in frames}
    assert by_id[46].drops.missing == 20 and by_id[46].drops.underruns_total == 20
    for frame in frames:  # late, but each frame shows the twin at its own exposure
        assert frame.truth is not None and frame.truth.eta_m == wave(frame.truth.time_ns)
