"""Surface extraction on 1920×400 Mono8 frames, one core: speed and slope error per method.

Each scenario is a sequence of frames of a sloshing surface (η = 2 mm at f₁ = 3.02 Hz, 180 fps)
drawn by the twin's renderer with exact ground truth. Both methods run on the same frames; the
baseline is the seed's pipeline (`classic`), measured in the same run. The subpixel method tracks
the line from frame to frame as it does live; its cold (search every frame) rate is shown too.
Targets for `subpixel`: ≥ 1000 frames/s, ≥ 2× classic, slope RMS error ≤ 2e-5 in every scenario.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, before numpy loads its BLAS

import dataclasses  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drivers.twin import (  # noqa: E402
    BrightBand,
    Droplets,
    LightProfile,
    Meniscus,
    RenderSpec,
    render_frame,
)
from labd.vision import SurfaceExtractor, VisionConfig  # noqa: E402
from plans.models import EXAMPLE_TANK  # noqa: E402

cv2.setNumThreads(1)

FRAMES = 90
REPEATS = 7
CLASSIC_REPEATS = 3  # it is ten times slower; fewer passes keep the run short
FPS = 180.0
F1_HZ = 3.02
ETA_AMPLITUDE_M = 0.002
L = EXAMPLE_TANK.length
SEED_RESOLUTION_MM = 0.06
TARGET_FPS, TARGET_SPEEDUP, TARGET_SLOPE_RMS = 1000.0, 2.0, 2e-5

BASE = RenderSpec(width_px=1920, height_px=400, pixel_size_m=L / 1920, tank_length_m=L)
FALLOFF = LightProfile(falloff=0.4, centre=(0.3, 0.4))
SCENARIOS = {
    "clean": BASE,
    "40 % fall-off": dataclasses.replace(BASE, light=FALLOFF),
    "droplets": dataclasses.replace(BASE, droplets=Droplets(count=25)),
    "low contrast": dataclasses.replace(BASE, bright_dn=110.0, dark_dn=70.0),
}
# Beyond the targets: every artefact at once, with the wall menisci (60 px capillary decay)
# skipped by a 180 px column margin, as a lab would configure it.
EXTRA = ("all + meniscus", dataclasses.replace(
    BASE, light=FALLOFF, droplets=Droplets(), meniscus=Meniscus(), bright_band=BrightBand()))
EXTRA_MARGIN_PX = 180


def sequence(spec: RenderSpec, seed: int) -> tuple[list[np.ndarray], np.ndarray]:
    """Frames of a decaying slosh and their true slopes dz/ds."""
    rng = np.random.default_rng(seed)
    frames, slopes = [], []
    for i in range(FRAMES):
        t = i / FPS
        eta = ETA_AMPLITUDE_M * math.exp(-0.6 * t) * math.sin(2 * math.pi * F1_HZ * t + 0.3)
        image, truth = render_frame(spec, eta, rng)
        frames.append(image)
        slopes.append(truth.slope)
    return frames, np.array(slopes)


def best_rate(run: Callable[[], None], repeats: int) -> float:
    """Frames per CPU-second, the best of REPEATS passes over the sequence. CPU time of this
    single-threaded process is what one core delivers, however busy the rest of the machine."""
    best = math.inf
    for _ in range(repeats):
        start = time.process_time()
        run()
        best = min(best, time.process_time() - start)
    return FRAMES / best


def measure(config: VisionConfig, frames: list[np.ndarray],
            slopes: np.ndarray) -> tuple[float, float, float]:
    """(frames/s, slope RMS error over all frames, share of frames with ok = True)."""
    extractor = SurfaceExtractor(config, tank_length=L)

    def run() -> None:
        extractor.reset()
        for image in frames:
            extractor.extract(image)

    rate = best_rate(run, CLASSIC_REPEATS if config.method == "classic" else REPEATS)
    extractor.reset()
    fits = [extractor.extract(image) for image in frames]
    measured = np.array([f.slope for f in fits])
    error = np.where(np.isfinite(measured), measured - slopes, np.nan)
    rms = float(np.sqrt(np.nanmean(error**2))) if np.any(np.isfinite(error)) else math.nan
    return rate, rms, float(np.mean([f.ok for f in fits]))


def main() -> int:
    print(__doc__.splitlines()[0])
    print(f"{FRAMES} frames per scenario, frames per CPU-second on one core, best of {REPEATS} "
          f"passes; L = {L * 1e3:.0f} mm, "
          f"η error = slope error · L/2, beside the seed's {SEED_RESOLUTION_MM} mm resolution\n")
    header = (f"{'scenario':<16} {'method':<9} {'frames/s':>9} {'× classic':>9} "
              f"{'slope RMS':>10} {'÷ classic':>9} {'η RMS (mm)':>11} {'÷ seed res':>10} "
              f"{'ok':>5}")
    print(header)
    print("-" * len(header))
    misses = []
    runs = [(name, spec, 0) for name, spec in SCENARIOS.items()] + [(*EXTRA, EXTRA_MARGIN_PX)]
    for index, (name, spec, margin) in enumerate(runs):
        frames, slopes = sequence(spec, seed=index)
        classic = measure(VisionConfig(method="classic", column_margin_px=margin),
                          frames, slopes)
        subpixel = measure(VisionConfig(column_margin_px=margin), frames, slopes)
        cold = measure(VisionConfig(column_margin_px=margin, subpixel={"track": False}),
                       frames, slopes)
        for label, (rate, rms, ok) in (("classic", classic), ("subpixel", subpixel),
                                       ("cold", cold)):
            eta_mm = rms * L / 2 * 1e3
            print(f"{name:<16} {label:<9} {rate:9.0f} {rate / classic[0]:9.2f} {rms:10.2e} "
                  f"{rms / classic[1]:9.1e} {eta_mm:11.6f} {eta_mm / SEED_RESOLUTION_MM:10.1e} "
                  f"{ok:5.0%}")
        rate, rms, ok = subpixel
        if name not in SCENARIOS:
            continue
        if rate < TARGET_FPS:
            misses.append(f"{name}: {rate:.0f} frames/s < {TARGET_FPS:.0f}")
        if rate < TARGET_SPEEDUP * classic[0]:
            misses.append(f"{name}: {rate / classic[0]:.2f}× classic < {TARGET_SPEEDUP}×")
        if not rms <= TARGET_SLOPE_RMS:
            misses.append(f"{name}: slope RMS {rms:.2e} > {TARGET_SLOPE_RMS:.0e}")
        if ok < 1.0:
            misses.append(f"{name}: {1 - ok:.0%} of frames refused")
    print()
    if misses:
        print("targets missed:\n  " + "\n  ".join(misses))
    else:
        print(f"subpixel meets every target: ≥ {TARGET_FPS:.0f} frames/s, ≥ {TARGET_SPEEDUP}× "
              f"classic, slope RMS ≤ {TARGET_SLOPE_RMS:.0e} in every scenario")
    return 0


if __name__ == "__main__":
    sys.exit(main())
