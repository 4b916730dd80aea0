"""Benchmark: what each recording mode stores, against `full` (every frame whole) in the same run.

A trial's worth of messages goes through the real recorder into a real MCAP file, once per mode:
180 fps frames rendered by the twin (backlit flask, sensor noise, light fall-off, meniscus) with
a sloshing surface, each frame's η from the real vision (so the band follows a real fitted
line), 250 Hz setpoints, feedback and model η. Two cameras: the lab's 1920×400 ROI and the
simulation's 640×400. Printed per mode: the file's MB per recorded second, per trial (1.2 s of
motion + 1 s of tail) and per hour of recording, and the saving against `full`.

    python benchmarks/bench_recording_modes.py [--seconds S]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.twin.render import LightProfile, Meniscus, RenderSpec, render_frame
from labd.recorder import Recorder
from labd.recorder.modes import Band, FrameSelector, ImageRecording
from labd.scheduler.capture import surface_message
from labd.vision.config import SubpixelTuning, VisionConfig
from labd.vision.extractor import SurfaceExtractor
from labd.vision.fit import SurfaceFit

FPS = 180.0
TICK_HZ = 250.0
DISTINCT_FRAMES = 36  # one slosh period (~3 Hz) at 180 fps is 60 frames; 36 distinct, cycled
TRIAL_S = 2.2  # the demo's 1.2 s motion plus a 1 s tail
POSE = {"x_mm": 400.0, "y_mm": 0.0, "z_mm": 300.0, "o_deg": 0.0, "a_deg": 180.0, "t_deg": 0.0}
MODES = {
    "full": ImageRecording(),
    "band (h = 24 px, full every 30)": ImageRecording(mode="band", band_half_height_px=24,
                                                      full_frame_every=30),
    "decimate (1 in 4)": ImageRecording(mode="decimate", keep_every=4),
}


@dataclass(frozen=True)
class Camera:
    name: str
    spec: RenderSpec
    vision: VisionConfig


CAMERAS = (
    Camera("lab 1920×400", RenderSpec(light=LightProfile(falloff=0.3), meniscus=Meniscus()),
           VisionConfig(pixel_size_m=0.060 / 1920)),
    Camera("sim 640×400", RenderSpec(width_px=640, height_px=400, pixel_size_m=1e-4,
                                     rest_row_px=200.0, light=LightProfile(falloff=0.3)),
           VisionConfig(pixel_size_m=1e-4, subpixel=SubpixelTuning(band_half_height=48))),
)


def measured_frames(camera: Camera) -> list[tuple[np.ndarray, SurfaceFit]]:
    """Rendered frames of a sloshing surface (η ±4 mm) and the vision's fit of each."""
    rng = np.random.default_rng(12)
    extractor = SurfaceExtractor(camera.vision, camera.spec.tank_length_m)
    etas = 0.004 * np.sin(np.linspace(0, 2 * np.pi, DISTINCT_FRAMES, endpoint=False))
    out = []
    for eta in etas:
        image = render_frame(camera.spec, float(eta), rng)[0]
        out.append((image, extractor.extract(image)))
    return out


def record(folder: Path, frames: list[tuple[np.ndarray, SurfaceFit]], config: ImageRecording,
           seconds: float) -> tuple[int, float, int]:
    """One trial of `seconds` in `config`'s mode: (file bytes, wall s, frames stored whole)."""
    # Fed faster than real time: the budget only counts bytes (the 36 frames are shared), so
    # let the whole trial queue rather than drop.
    recorder = Recorder(folder, queue_bytes=2**36)
    recording = recorder.open_trial("bench", 1, "modes", recipe_json='{"name": "m"}', config={},
                                    calibration=None)
    selector = FrameSelector(config)
    t0 = recording.clock.mono0_ns
    whole = 0
    started = time.perf_counter()
    n_frames, n_ticks = int(seconds * FPS), int(seconds * TICK_HZ)
    for k in range(n_frames):
        image, fit = frames[k % len(frames)]
        t = t0 + int(k * 1e9 / FPS)
        kept = selector.select(image, fit.ok, fit.image_slope, fit.intercept_px)
        if isinstance(kept, Band):
            recording.band(t, k, kept, image.shape)
        elif kept is not None:
            recording.image(t, k, kept)
            whole += 1
        recording.eta(t, surface_message(k, fit))
    for k in range(n_ticks):
        t = t0 + int(k * 1e9 / TICK_HZ)
        recording.setpoint(t, {"seq": k, "s": 1e-4 * k, "v": 0.05, "a": 0.4, "pose": POSE})
        recording.feedback(t, {"pose": POSE, "buffer_length": 5, "rtc_switch": True,
                               "error_code": 0, "seq": k})
        recording.model_eta(t, {"analytic": -1e-5 * k})
    path = recording.finish({}, "done").result(120)
    stats = recording.stats()
    assert stats.messages_dropped == 0, stats
    return path.stat().st_size, time.perf_counter() - started, whole


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="recorded time per mode (s)")
    args = parser.parse_args()
    print(f"{args.seconds:g} s recorded per mode at {FPS:g} fps (η every frame); the machine "
          "is shared, so the write times are indicative only")
    figures: dict[str, dict[str, float]] = {}
    for camera in CAMERAS:
        frames = measured_frames(camera)
        ok = sum(fit.ok for _, fit in frames)
        print(f"\n[{camera.name}] vision fits ok on {ok}/{len(frames)} distinct frames")
        print(f"  {'mode':<34}{'MB/s':>8}{'MB/trial':>10}{'GB/h':>8}{'saving':>9}"
              f"{'whole frames':>14}{'write s':>9}")
        baseline = None
        for name, config in MODES.items():
            with tempfile.TemporaryDirectory() as scratch:
                size, wall, whole = record(Path(scratch), frames, config, args.seconds)
            per_s = size / args.seconds / 1e6
            baseline = baseline or per_s
            print(f"  {name:<34}{per_s:8.2f}{per_s * TRIAL_S:10.1f}{per_s * 3.6:8.1f}"
                  f"{baseline / per_s:8.1f}×{whole:>14}{wall:9.2f}")
            figures[f"{camera.name}: {name}"] = {"mb_per_s": per_s, "saving": baseline / per_s}
    print("\n" + json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
