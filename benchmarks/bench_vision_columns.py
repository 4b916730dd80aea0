"""Subpixel vision: slope precision against frames/s as more of the 1920 columns are used.

The fine pass takes one edge sample every `column_step` columns, each the sum of `column_bin`
adjacent columns, so it uses column_bin/column_step of the width. The baseline is the default
(4 binned, every 4th: all 1920 columns in 480 samples), measured in the same run. Frames are
drawn by the twin's renderer with exact truth: a clean scene and a harsh one (2 px blur, strong
shot noise and read noise, droplets, uneven light). Rates are frames per CPU-second on one core;
the camera needs 180.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, before numpy loads its BLAS

import dataclasses  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drivers.twin import Droplets, LightProfile, RenderSpec, SensorNoise, render_frame  # noqa: E402
from labd.vision import SubpixelTuning, SurfaceExtractor, VisionConfig  # noqa: E402
from plans.models import EXAMPLE_TANK  # noqa: E402

cv2.setNumThreads(1)

FRAMES = 90
REPEATS = 5
CAMERA_FPS = 180.0
L = EXAMPLE_TANK.length
WIDTH = 1920

BASE = RenderSpec(width_px=WIDTH, height_px=400, pixel_size_m=L / WIDTH, tank_length_m=L)
SCENES = {
    "clean": BASE,
    "harsh": dataclasses.replace(
        BASE, blur_px=2.0, noise=SensorNoise(electrons_per_dn=8.0, read_noise_dn=2.0),
        droplets=Droplets(count=25), light=LightProfile(falloff=0.4, centre=(0.3, 0.4))),
}
DEFAULT = SubpixelTuning()
LAYOUTS = [(1, 4), (2, 4), (DEFAULT.column_bin, DEFAULT.column_step), (8, 8), (2, 2), (1, 1)]
"""(column_bin, column_step): from one column in four up to every column its own sample."""


def frames_of(spec: RenderSpec, seed: int) -> tuple[list[np.ndarray], np.ndarray]:
    """A decaying 3 Hz slosh of 2 mm at 180 fps, and the true slopes."""
    rng = np.random.default_rng(seed)
    images, slopes = [], []
    for i in range(FRAMES):
        t = i / CAMERA_FPS
        eta = 0.002 * math.exp(-0.6 * t) * math.sin(2 * math.pi * 3.02 * t + 0.3)
        image, truth = render_frame(spec, eta, rng)
        images.append(image)
        slopes.append(truth.slope)
    return images, np.array(slopes)


def measure(tuning: SubpixelTuning, images: list[np.ndarray],
            slopes: np.ndarray) -> tuple[float, float, float]:
    """(frames per CPU-second, slope RMS error, share of frames trusted)."""
    extractor = SurfaceExtractor(VisionConfig(subpixel=tuning), tank_length=L)
    best = math.inf
    for _ in range(REPEATS):
        extractor.reset()
        start = time.process_time()
        for image in images:
            extractor.extract(image)
        best = min(best, time.process_time() - start)
    extractor.reset()
    fits = [extractor.extract(image) for image in images]
    error = np.array([f.slope for f in fits]) - slopes
    return FRAMES / best, float(np.sqrt(np.mean(error**2))), float(np.mean([f.ok for f in fits]))


def main() -> int:
    print(__doc__.splitlines()[0])
    print(f"{FRAMES} frames per scene, best of {REPEATS} passes; baseline = the default "
          f"(bin {DEFAULT.column_bin}, step {DEFAULT.column_step})\n")
    header = (f"{'scene':<6} {'bin':>3} {'step':>4} {'columns':>8} {'samples':>7} "
              f"{'frames/s':>9} {'× camera':>8} {'× default':>9} {'slope RMS':>10} "
              f"{'÷ default':>9} {'η RMS µm':>9} {'ok':>5}")
    print(header)
    print("-" * len(header))
    for index, (scene, spec) in enumerate(SCENES.items()):
        images, slopes = frames_of(spec, seed=index)
        results = {layout: measure(DEFAULT.model_copy(
            update={"column_bin": layout[0], "column_step": layout[1]}), images, slopes)
            for layout in LAYOUTS}
        base_rate, base_rms, _ = results[(DEFAULT.column_bin, DEFAULT.column_step)]
        for (column_bin, step), (rate, rms, ok) in results.items():
            print(f"{scene:<6} {column_bin:>3} {step:>4} {WIDTH * column_bin // step:>8} "
                  f"{WIDTH // step:>7} {rate:9.0f} {rate / CAMERA_FPS:8.1f} "
                  f"{rate / base_rate:9.2f} {rms:10.2e} {rms / base_rms:9.2f} "
                  f"{rms * L / 2 * 1e6:9.3f} {ok:5.0%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
