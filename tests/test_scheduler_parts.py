"""Scheduler pieces on their own: placement along the axis, settle detection, prediction."""

from __future__ import annotations

import asyncio
import dataclasses

import numpy as np
import pytest

from drivers.ids.config import Roi
from drivers.ids.source import CameraError, DropReport, EndOfStreamError, Frame
from labd.scheduler import frames
from labd.scheduler.capture import CameraFigures
from labd.scheduler.frames import FramePump
from labd.scheduler.placement import (
    PlacementError,
    RepositionConfig,
    Workspace,
    place,
    reposition_recipe,
)
from labd.scheduler.prediction import predict, trial_metrics
from labd.scheduler.settle import SettleMonitor, wait_until_settled
from labd.vision.fit import SurfaceFit
from plans.campaign import SettleRule
from plans.models import EXAMPLE_TANK, MSDModel
from plans.profiles.cams import cycloidal
from plans.recipe import Limits

MODEL = MSDModel(tank=EXAMPLE_TANK)
WORKSPACE = Workspace(lower=-0.05, upper=0.65)


def test_a_recipe_that_fits_runs_as_given() -> None:
    recipe = cycloidal(0.6, 1.2)
    placement = place(recipe, 0.0, WORKSPACE, alternate=True)
    assert placement.recipe is recipe and not placement.mirrored
    assert placement.reposition_to is None


def test_back_to_back_trials_alternate_direction() -> None:
    recipe = cycloidal(0.6, 1.2)
    placement = place(recipe, 0.6, WORKSPACE, alternate=True)
    assert placement.mirrored and placement.reposition_to is None
    assert placement.recipe.distance == pytest.approx(-0.6)


@pytest.mark.parametrize("reading_error_m", [-3e-6, 3e-6, 1.5e-4])
def test_an_arm_at_the_edge_reading_microns_beyond_it_still_alternates(
        reading_error_m: float) -> None:
    # The demo's workspace: a 0.6 m trial from −0.29 m ends at the upper edge, +0.31 m.
    edge = Workspace(lower=-0.31, upper=0.31)
    placement = place(cycloidal(0.6, 1.2), 0.31 + reading_error_m, edge, alternate=True)
    assert placement.mirrored and placement.reposition_to is None


def test_an_arm_truly_beyond_the_edge_repositions() -> None:
    edge = Workspace(lower=-0.31, upper=0.31)
    placement = place(cycloidal(0.6, 1.2), 0.312, edge, alternate=True)
    assert placement.reposition_to == pytest.approx(-0.29)


def test_without_alternation_the_arm_repositions_to_the_nearest_start() -> None:
    recipe = cycloidal(0.6, 1.2)
    placement = place(recipe, 0.6, WORKSPACE, alternate=False)
    assert not placement.mirrored
    assert placement.reposition_to == pytest.approx(0.05)  # the highest start that still fits


def test_a_recipe_longer_than_the_workspace_is_refused() -> None:
    with pytest.raises(PlacementError, match="workspace"):
        place(cycloidal(0.6, 1.2), 0.0, Workspace(lower=-0.1, upper=0.3), alternate=True)


def test_the_reposition_move_is_valid_and_gentle() -> None:
    limits = Limits()
    recipe = reposition_recipe(-0.55, MODEL, RepositionConfig(), limits)
    assert recipe.distance == pytest.approx(-0.55, abs=1e-9)
    _, v, a = recipe.arrays
    assert np.abs(a).max() <= 0.3 + 1e-9 and np.abs(v).max() <= 0.15 + 1e-9
    eta = MODEL.simulate(np.concatenate([a, np.zeros(500)]), recipe.dt)
    static = 0.3 * EXAMPLE_TANK.length / (2 * 9.81)
    assert np.abs(eta).max() < 1.2 * static  # barely more than the quasi-static tilt
    assert np.abs(eta[-250:]).max() < 1e-4  # and nothing left once it stops


def _frame(frame_id: int, t_ns: int) -> Frame:
    return Frame(frame_id=frame_id, device_time_ns=t_ns, host_time_ns=t_ns,
                 image=np.zeros((2, 2), np.uint8), roi=Roi(x=0, y=0, width=2, height=2))


def _fit(eta: float) -> SurfaceFit:
    return SurfaceFit(ok=True, reason=None, method="test", eta_m=eta)


def test_settle_monitor_measures_the_quiet_time() -> None:
    monitor = SettleMonitor()
    t0 = 10**12
    for k in range(100):  # 1 s of decaying slosh at 100 Hz, below 0.5 mm from k = 60 on
        monitor(_frame(k, t0 + k * 10**7), _fit(0.002 * (1 - k / 80)))
    quiet, last = monitor.settled_for(0.0005, t0 + 99 * 10**7)
    assert quiet == pytest.approx(0.4, abs=0.011)
    assert last == pytest.approx(abs(0.002 * (1 - 99 / 80)))


def test_settle_monitor_knows_nothing_without_recent_frames() -> None:
    monitor = SettleMonitor()
    monitor(_frame(0, 0), _fit(0.0))
    assert monitor.settled_for(0.0005, 2 * 10**9)[0] == 0.0


async def test_model_settle_waits_the_decay_time() -> None:
    rule = SettleRule(mode="model", model_cycles=0.02)  # 0.02/(ζω₁) ≈ 33 ms
    outcome = await wait_until_settled(rule, monitor=None, model=MODEL,
                                       last_motion_end_ns=None)
    assert outcome.mode == "model" and outcome.waited_s == 0.0


async def test_camera_settle_times_out_on_a_sloshing_surface() -> None:
    monitor = SettleMonitor()
    rule = SettleRule(mode="camera", timeout_s=0.2, hold_s=0.5)
    feed = asyncio.get_running_loop().time

    async def slosh() -> None:
        import time
        k = 0
        while True:
            monitor(_frame(k, time.monotonic_ns()), _fit(0.003 * (-1) ** k))
            k += 1
            await asyncio.sleep(0.01)

    task = asyncio.create_task(slosh())
    outcome = await wait_until_settled(rule, monitor=monitor, model=MODEL,
                                       last_motion_end_ns=None)
    task.cancel()
    assert outcome.timed_out and outcome.mode == "camera"
    assert feed() > 0


def test_prediction_matches_the_model_and_scores_itself_perfectly() -> None:
    recipe = cycloidal(0.6, 1.2)
    _, _, a = recipe.arrays
    prediction = predict(MODEL, a, recipe.dt, 5 * 10**9, tail_s=1.0)
    assert prediction.times_ns.size == a.size + 250
    expected = MODEL.simulate(np.concatenate([a, np.zeros(250)]), recipe.dt)
    assert np.allclose(prediction.eta_m, expected)
    frames = prediction.times_ns[::3] + 1000  # camera frames between setpoints
    metrics = trial_metrics(prediction, frames, prediction.at(frames))
    assert metrics is not None
    assert metrics["mae"] == pytest.approx(0.0, abs=1e-15)
    assert metrics["p2p_ratio"] == pytest.approx(0.0, abs=1e-9)


def test_metrics_need_enough_frames() -> None:
    recipe = cycloidal(0.6, 1.2)
    prediction = predict(MODEL, recipe.arrays[2], recipe.dt, 0, tail_s=0.5)
    assert trial_metrics(prediction, np.array([1, 2], np.int64), np.array([1e-3, 2e-3])) is None


class FlakyCamera:
    """A frame source whose acquisition fails once, then delivers `frames` frames."""

    def __init__(self, frames: int) -> None:
        self.calls: list[str] = []
        self._failed = False
        self._left = frames

    async def start(self) -> None:
        self.calls.append("start")

    async def stop(self) -> None:
        self.calls.append("stop")

    async def next_frame(self) -> Frame:
        if not self._failed:
            self._failed = True
            raise CameraError("acquisition failed: USB transfer error")
        if self._left == 0:
            raise EndOfStreamError("done")
        self._left -= 1
        return _frame(3 - self._left, 0)


class ConstantExtractor:
    def extract(self, image: np.ndarray) -> SurfaceFit:
        return _fit(0.001)


async def test_a_failed_acquisition_is_counted_and_restarted_not_fatal(
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(frames, "RESTART_BACKOFF_S", 0.0)
    camera = FlakyCamera(frames=3)
    pump = FramePump(camera, ConstantExtractor())  # type: ignore[arg-type]
    seen: list[int] = []
    pump.attach(lambda frame, fit: seen.append(frame.frame_id))
    await pump.run()  # returns at the end of the stream
    pump.close()
    assert camera.calls == ["start", "stop", "start", "stop"]  # restarted once, stopped at end
    assert pump.faults == 1 and pump.last_fault == "camera: acquisition failed: USB transfer error"
    assert seen == [1, 2, 3]


def _reported(frame_id: int, t_ns: int, missing: int, underruns: int, overflows: int) -> Frame:
    report = DropReport(missing=missing, underruns_total=underruns, overflow_total=overflows)
    return dataclasses.replace(_frame(frame_id, t_ns), drops=report)


def test_camera_figures_count_the_trial_s_losses_by_cause() -> None:
    period = 5_555_556
    figures = CameraFigures()
    # Before the trial the camera had lost 4 frames to underruns and 2 to overflows.
    for frame_id, missing, underruns, overflows in [(10, 0, 4, 2), (11, 0, 4, 2),
                                                    (15, 3, 6, 3), (16, 0, 6, 3),
                                                    (30, 13, 19, 3)]:
        frame = _reported(frame_id, frame_id * period, missing, underruns, overflows)
        figures.add(frame, frame.host_time_ns + 2_000_000, None)
    summary = figures.summary()
    assert summary["lost"] == 16
    assert summary["underruns"] == 15 and summary["overflows"] == 1  # the rest: none
    assert summary["longest_hole_frames"] == 13
    assert summary["longest_gap_s"] == pytest.approx(14 * period / 1e9, abs=1e-6)
    assert summary["latency_ms"] == {"p50": 2.0, "p99": 2.0, "max": 2.0}
    assert summary["vision_ms"] is None  # no pump measured these frames


class FedCamera:
    """A frame source the test feeds, one frame at a time."""

    def __init__(self) -> None:
        self.queue: asyncio.Queue[Frame] = asyncio.Queue()

    async def start(self) -> None: ...

    async def stop(self) -> None: ...

    async def next_frame(self) -> Frame:
        return await self.queue.get()


async def test_the_pump_tells_when_the_frames_up_to_a_time_are_measured() -> None:
    camera = FedCamera()
    pump = FramePump(camera, ConstantExtractor())  # type: ignore[arg-type]
    seen: list[int] = []
    pump.attach(lambda frame, fit: seen.append(frame.frame_id))
    running = asyncio.create_task(pump.run())
    try:
        waiting = asyncio.create_task(pump.caught_up(2_000, timeout_s=60.0))
        await camera.queue.put(_frame(1, 1_000))
        await camera.queue.put(_frame(2, 2_500))  # the first frame exposed after 2 µs
        assert await waiting is True
        assert seen == [1, 2]  # both were fanned out before the wait ended
        assert pump.last_vision_s > 0  # the worker timed the extraction
        assert await pump.caught_up(2_500, timeout_s=60.0) is True  # already there
        assert await pump.caught_up(10_000, timeout_s=0.01) is False  # no such frame comes
    finally:
        running.cancel()
        await asyncio.gather(running, return_exceptions=True)
        pump.close()


class PixelExtractor:
    """η (m) is the frame's first pixel in mm: which frame a fit came from."""

    def extract(self, image: np.ndarray) -> SurfaceFit:
        return _fit(float(image[0, 0]) * 1e-3)


async def test_frames_measured_ahead_of_the_fan_out_keep_their_fits_and_order() -> None:
    camera = FedCamera()
    pump = FramePump(camera, PixelExtractor())  # type: ignore[arg-type]
    seen: list[tuple[int, float]] = []
    pump.attach(lambda frame, fit: seen.append((frame.frame_id, fit.eta_m)))
    running = asyncio.create_task(pump.run())
    try:
        for frame_id in range(1, 3 * frames.IN_FLIGHT):  # more than the worker may hold
            frame = _frame(frame_id, frame_id * 1_000)
            frame.image[0, 0] = frame_id
            camera.queue.put_nowait(frame)
        assert await pump.caught_up((3 * frames.IN_FLIGHT - 1) * 1_000, timeout_s=60.0)
        assert seen == [(i, pytest.approx(i * 1e-3)) for i in range(1, 3 * frames.IN_FLIGHT)]
    finally:
        running.cancel()
        await asyncio.gather(running, return_exceptions=True)
        pump.close()
