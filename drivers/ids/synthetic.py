"""The synthetic camera: the digital twin's liquid, drawn by the twin's renderer, as a frame source.

Frame k is exposed at host time t₀ + k/frame_rate. In real time that instant is on the monotonic
clock and the producer sleeps until it; otherwise it is a simulated clock that runs as fast as the
frames can be drawn (and the consumer read them). For each frame the camera asks `eta_at(t_ns)`
for the true wall height at that instant, renders it with the compositor (or the exact renderer),
and stamps it with a device clock that starts at `clock_offset_s` and runs `clock_drift_ppm` fast.
The host time then comes from the same latch-and-fit as the real camera (`ClockMap`), so what the
daemon sees has the real camera's error. Ground truth, with the true exposure time, rides along.

Frames listed in `drop_frames` (or lost at random) are never delivered, which the next frame's
`DropReport` shows; frames in `incomplete_frames` arrive with their lower half missing.

A real-time producer that falls behind its exposures delivers them late, as a real camera's
driver holds them in its `buffer_count` buffers until the host fetches them. An exposure that
finds all of those buffers still waiting is lost, as the sensor loses a frame it has no free
buffer for, and counts as an underrun (`FrameBuffers`). Before, a producer one frame period
late skipped the exposure: through the daemon on the loaded 2-core VM, where the twin, the
renderer, the emulator's ticks and the vision share the CPU and any of them can hold this thread
up for 10–40 ms, that lost 2 % of the frames in holes of up to 33 ms, enough for the learning
loop's hole guard to refuse a trial that measured in the band.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from drivers.ids.clock import ClockMap, Latch
from drivers.ids.config import CameraConfig, SyntheticConfig
from drivers.ids.source import CameraSettings, Emit, Frame, FrameSource, FrameTruth
from drivers.twin.compositor import SurfaceCompositor
from drivers.twin.render import (
    BrightBand,
    Droplets,
    GroundTruth,
    LightProfile,
    Meniscus,
    RenderSpec,
    SensorNoise,
    render_frame,
)

EtaAt = Callable[[int], float]
"""The twin's wall height η (m) at a host monotonic time (ns)."""


def render_spec(config: CameraConfig, tank_length_m: float) -> RenderSpec:
    """The renderer's spec for the camera's ROI and the synthetic options."""
    syn, roi = config.synthetic, config.roi
    return RenderSpec(
        width_px=roi.width,
        height_px=roi.height,
        pixel_size_m=syn.pixel_size_m,
        tank_length_m=tank_length_m,
        rest_row_px=syn.surface_row_px - roi.y,
        tank_centre_px=syn.centre_column_px - roi.x,
        axis_sign=syn.axis_sign,
        light=LightProfile(falloff=syn.light_falloff),
        noise=SensorNoise(syn.electrons_per_dn, syn.read_noise_dn) if syn.noise else None,
        meniscus=Meniscus() if syn.meniscus else None,
        droplets=Droplets(count=syn.droplets, seed=syn.seed) if syn.droplets else None,
        bright_band=BrightBand() if syn.bright_band else None,
    )


class DeviceClock:
    """A camera clock (ns) that read `offset_s` at host time `origin_ns` and runs `drift_ppm`
    fast."""

    def __init__(self, origin_ns: int, offset_s: float, drift_ppm: float) -> None:
        self.origin_ns = origin_ns
        self.offset_ns = round(offset_s * 1e9)
        self.rate = 1.0 + drift_ppm * 1e-6

    def at(self, host_ns: int) -> int:
        return self.offset_ns + round((host_ns - self.origin_ns) * self.rate)


class FrameBuffers:
    """The camera driver's `count` frame buffers, for a producer that may run late.

    A frame exposed at `exposure_ns` takes a buffer, which frees when the frame is handed over
    (`hand_over`, at the host time it was). `admits` tells whether a buffer was free at the
    exposure: fewer than `count` frames exposed earlier were still waiting then. Frames are
    admitted and handed over in order, so their hand-over times are too.
    """

    def __init__(self, count: int) -> None:
        if count < 1:
            raise ValueError(f"count must be at least 1 buffer, got {count}")
        self.count = count
        self._handed_over: deque[int] = deque()

    def admits(self, exposure_ns: int) -> bool:
        """Whether the frame exposed at `exposure_ns` (ns) found a free buffer."""
        waiting = self._handed_over
        while waiting and waiting[0] <= exposure_ns:
            waiting.popleft()  # handed over before this exposure: its buffer was free again
        return len(waiting) < self.count

    def hand_over(self, at_ns: int) -> None:
        """The frame `admits` let in last left its buffer at host time `at_ns` (ns)."""
        self._handed_over.append(at_ns)


class SyntheticCamera(FrameSource):
    """Renders `eta_at(t)` for the flask of length `tank_length_m` (m) at the configured ROI and
    rate. `clock` is the host monotonic clock (ns); tests may pass their own."""

    def __init__(self, config: CameraConfig, eta_at: EtaAt, *, tank_length_m: float,
                 clock: Callable[[], int] = time.monotonic_ns) -> None:
        super().__init__(config)
        self.eta_at = eta_at
        self.tank_length_m = tank_length_m
        self._clock = clock
        self._draw: Callable[[float, np.random.Generator],
                             tuple[NDArray[np.uint8], GroundTruth]] | None = None
        self.clock_map = ClockMap()
        self._outage_until_ns = 0

    def inject_outage(self, seconds: float) -> None:
        """Fault injection: deliver no frame exposed in the next `seconds` (a USB hiccup; the
        frame ids skip them, so they count as drops)."""
        self._outage_until_ns = self._clock() + round(seconds * 1e9)

    def _open(self) -> None:
        """Nothing to open: the renderer is set up when the ROI is applied."""

    def _apply(self, config: CameraConfig) -> CameraSettings:
        spec = render_spec(config, self.tank_length_m)
        syn = config.synthetic
        self.wait_when_full = not syn.realtime  # a simulated camera never loses frames by itself
        if syn.exact or spec.meniscus is not None:
            self._draw = lambda eta, rng: render_frame(spec, eta, rng)
        else:
            self._draw = SurfaceCompositor(spec, seed=syn.seed).frame
        return CameraSettings(roi=config.roi, exposure_s=config.exposure_s,
                              frame_rate=config.frame_rate, trigger=config.trigger)

    def _produce(self, emit: Emit, stopping: threading.Event) -> None:
        config, syn = self.config, self.config.synthetic
        assert self._draw is not None
        draw, rng = self._draw, np.random.default_rng(syn.seed + 1)
        period_ns = 1e9 / config.frame_rate
        latch_every = max(1, round(config.clock_latch_period_s * config.frame_rate))
        start_ns = self._clock() + round(period_ns)
        device = DeviceClock(start_ns, syn.clock_offset_s, syn.clock_drift_ppm)
        self.clock_map = ClockMap()
        dropped, incomplete = set(syn.drop_frames), set(syn.incomplete_frames)
        buffers = FrameBuffers(config.buffer_count)
        underruns = 0
        frame_id = next_latch = 0
        while not stopping.is_set():
            exposure_ns = start_ns + round(frame_id * period_ns)
            if syn.realtime:
                wait_s = (exposure_ns - self._clock()) * 1e-9
                if wait_s > 0 and stopping.wait(wait_s):
                    return
                if not buffers.admits(exposure_ns):  # every buffer still held: the frame is lost
                    underruns += 1
                    frame_id += 1
                    continue
            if frame_id >= next_latch:
                next_latch = frame_id + latch_every
                self.clock_map.add(self._latch(device, exposure_ns, rng, syn))
            lost = (frame_id in dropped or exposure_ns < self._outage_until_ns
                    or (syn.drop_probability > 0 and rng.random() < syn.drop_probability))
            if not lost:
                eta = float(self.eta_at(exposure_ns))
                image, truth = draw(eta, rng)
                is_incomplete = frame_id in incomplete
                if is_incomplete:
                    image[image.shape[0] // 2:] = 0
                device_ns = device.at(exposure_ns)
                frame = Frame(
                    frame_id=frame_id,
                    device_time_ns=device_ns,
                    host_time_ns=self.clock_map.to_host(device_ns),
                    image=image,
                    roi=config.roi,
                    received_ns=self._clock() if syn.realtime else exposure_ns,
                    incomplete=is_incomplete,
                    underruns=underruns,
                    truth=FrameTruth(eta_m=eta, time_ns=exposure_ns, render=truth),
                )
                if not emit(frame) and stopping.is_set():
                    return
                if syn.realtime:
                    buffers.hand_over(self._clock())
            frame_id += 1

    @staticmethod
    def _latch(device: DeviceClock, host_ns: int, rng: np.random.Generator,
               syn: SyntheticConfig) -> Latch:
        """A latch at `host_ns` whose host readings bracket it by a random jitter."""
        jitter_ns = syn.latch_jitter_s * 1e9
        before = host_ns - round(rng.uniform(0, jitter_ns))
        after = host_ns + round(rng.uniform(0, jitter_ns))
        return Latch(device_ns=device.at(host_ns), host_before_ns=before, host_after_ns=after)

    def _close(self) -> None:
        self._draw = None

