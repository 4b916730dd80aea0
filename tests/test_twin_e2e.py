"""The whole simulated lab: a recipe streamed to the controller emulator over loopback, its servo
moving the twin's liquid, the synthetic camera filming it in real time, and the vision pipeline
measuring η from the frames. The measured η must be the twin's η at the frames' host times."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from drivers.ids.config import CameraConfig, Roi, SyntheticConfig
from drivers.ids.source import Frame
from drivers.ids.synthetic import SyntheticCamera
from drivers.kawasaki.emulator import Emulator
from drivers.kawasaki.faults import LinkLostError
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.robot import Robot, RobotConfig, RunResult
from drivers.twin.liquid import LiquidTruth, LiquidTwin
from drivers.twin.world import TwinWorld
from labd.vision.config import SubpixelTuning, VisionConfig
from labd.vision.extractor import SurfaceExtractor
from plans.models import EXAMPLE_TANK, MSDModel
from plans.profiles.cams import cycloidal

pytestmark = pytest.mark.slow

TANK = EXAMPLE_TANK
PIXEL = TANK.length / 960  # the flask spans a 960 px wide ROI
ROI = Roi(x=0, y=400, width=960, height=400)
SYNTHETIC = SyntheticConfig(realtime=True, pixel_size_m=PIXEL, surface_row_px=600.0,
                            centre_column_px=479.5, clock_drift_ppm=80.0,
                            clock_offset_s=4321.0, latch_jitter_s=50e-6)


class MotionLog:
    """The world's motion listener, keeping every sample it passed on (s on the tick schedule),
    to rebuild the twin afterwards."""

    def __init__(self, world: TwinWorld) -> None:
        self.world = world
        self.samples: list[tuple[int, float]] = []

    def __call__(self, t_ns: int, pose: Pose) -> None:
        self.world.on_motion(t_ns, pose)
        assert self.world.last_t_ns is not None
        self.samples.append((self.world.last_t_ns, self.world.last_s_m))


async def record_trial(robot: Robot, camera: SyntheticCamera,
                       settle_s: float) -> tuple[list[Frame], RunResult]:
    """Stream a cycloidal move while the camera records, then keep recording `settle_s`."""
    frames: list[Frame] = []
    done = asyncio.Event()

    async def collect() -> None:
        while not done.is_set():
            frames.append(await camera.next_frame())

    recipe = cycloidal(0.12, 0.9)
    await camera.start()
    collector = asyncio.create_task(collect())
    async with robot.run(recipe, start_pose=await robot.pose()) as trial:
        async for _ in trial:
            pass
    result = await trial.wait()
    await asyncio.sleep(settle_s)
    done.set()
    await collector
    await camera.stop()
    return frames, result


async def test_vision_recovers_the_twin_eta_on_the_host_time_base() -> None:
    model = MSDModel(tank=TANK)
    truth = LiquidTruth(model)
    config = RobotConfig(buffer_depth=8)
    world = TwinWorld(truth, axis=config.axis)
    log = MotionLog(world)
    camera = SyntheticCamera(CameraConfig(roi=ROI, synthetic=SYNTHETIC), world.eta_at,
                             tank_length_m=TANK.length)
    async with Emulator() as emulator:
        emulator.add_motion_listener(log)
        async with Robot.for_emulator(emulator, config, rt_process=True) as robot, camera:
            frames, result = await record_trial(robot, camera, settle_s=0.6)

    # On a heavily loaded machine the driver may abort the stream when the emulator's cyclic
    # data stalls (its own fault handling, tested with the driver); the camera side is checked
    # on whatever motion there was, as long as the flask really moved.
    assert result.completed or isinstance(result.fault, LinkLostError), result.reason
    assert max(abs(s) for _, s in log.samples) > 0.03

    # The frames' host times (device clock → latch fit) are the true exposure times within 1 ms.
    assert len(frames) > 150
    for frame in frames:
        assert frame.truth is not None
        assert abs(frame.host_time_ns - frame.truth.time_ns) < 1_000_000

    # The twin rebuilt from the whole servo log: the liquid as it physically moved, asked at the
    # host times the frames claim. The live twin answered the same wherever the servo's ticks
    # had arrived in time; where the emulator ran late it had to predict (see LiquidTwin).
    def replayed_twin() -> LiquidTwin:
        twin = LiquidTwin(truth)
        for t_ns, s in log.samples:
            twin.add_motion(t_ns, s)
        return twin

    at_host, at_exposure = replayed_twin(), replayed_twin()
    twin_eta = np.array([at_host.eta_at(frame.host_time_ns) for frame in frames])
    twin_at_exposure = np.array([at_exposure.eta_at(frame.truth.time_ns) for frame in frames
                                 if frame.truth is not None])
    truth_eta = np.array([frame.truth.eta_m for frame in frames if frame.truth is not None])
    assert np.max(np.abs(twin_eta)) > 1.5e-3  # the move really sloshed the liquid

    # Frames whose whole surface line lies inside the ROI must all be measured. Each frame is
    # searched afresh: at 5 mm a frame the wall end of the line moves farther than the
    # extractor's tracking band between frames.
    vision = VisionConfig(pixel_size_m=PIXEL, subpixel=SubpixelTuning(track=False))
    extractor = SurfaceExtractor(vision, TANK.length)
    fits = [extractor.extract(frame.image) for frame in frames]
    inside = np.array([_line_inside(frame) for frame in frames])
    assert inside.mean() > 0.8
    measured = np.array([fit.eta_m for fit in fits])
    ok = np.array([fit.ok for fit in fits])
    assert ok[inside].all(), next(f.reason for f, i in zip(fits, inside, strict=True)
                                  if i and not f.ok)

    # Vision against the exact truth of each frame: the vision's own accuracy.
    vision_error = (measured - truth_eta)[ok]
    assert np.sqrt(np.mean(vision_error**2)) < 10e-6
    # Vision against the twin at the frame's host time checks the time base as well: 1 ms of
    # clock error is up to 0.05 mm here. Where the live twin had its data in time, they agree.
    live = np.abs(truth_eta - twin_at_exposure) < 1e-9
    assert live.mean() > 0.5
    error = (measured - twin_eta)[ok & live]
    assert np.max(np.abs(error)) < 0.1e-3
    print(f"{result.status.value}: frames {len(frames)} ({live.mean():.0%} live), peak η "
          f"{1e3 * np.max(np.abs(twin_eta)):.2f} mm, vision rms "
          f"{1e6 * np.sqrt(np.mean(vision_error**2)):.2f} µm, vision vs twin at host time: max "
          f"{1e6 * np.max(np.abs(error)):.1f} µm")


def _line_inside(frame: Frame, margin_px: float = 16.0) -> bool:
    assert frame.truth is not None
    ends = frame.truth.render.rows(np.array([0.0, ROI.width - 1.0]))
    return bool(np.all((ends > margin_px) & (ends < ROI.height - margin_px)))
