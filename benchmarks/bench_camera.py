"""Benchmark: the synthetic camera draws 1920×400 Mono8 frames faster than 3× the real camera.

Figures, on one core (the process is pinned to one CPU, BLAS to one thread):
- the twin's exact renderer (`render_frame`), the baseline the compositor stands in for;
- the compositor alone, on a clean flask and with artefacts (40 % backlight fall-off, droplets,
  a bright band);
- the whole `SyntheticCamera` as the daemon uses it: producer thread, channel, asyncio consumer,
  clock mapping and drop accounting, on a simulated clock ("as fast as possible");
each as frames/s, as a multiple of the camera's real time (180 fps), and against the renderer.
The target is ≥ 3× real time for the synthetic camera.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import asyncio  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from drivers.ids.config import CameraConfig, Roi, SyntheticConfig  # noqa: E402
from drivers.ids.synthetic import SyntheticCamera  # noqa: E402
from drivers.twin.compositor import SurfaceCompositor  # noqa: E402
from drivers.twin.render import (  # noqa: E402
    BrightBand,
    Droplets,
    LightProfile,
    RenderSpec,
    render_frame,
)

CAMERA_FPS = 180.0
TANK_LENGTH = 0.060
ROI = Roi(x=0, y=400, width=1920, height=400)
CLEAN = RenderSpec(width_px=ROI.width, height_px=ROI.height)
ARTEFACTS = RenderSpec(width_px=ROI.width, height_px=ROI.height,
                       light=LightProfile(falloff=0.4, centre=(0.3, 0.4)),
                       droplets=Droplets(), bright_band=BrightBand())


def wave(t_ns: int) -> float:
    """A 3 Hz, 3 mm slosh (m) at host time t (ns)."""
    return 0.003 * math.sin(2 * math.pi * 3.0 * t_ns * 1e-9)


def frames_per_second(draw: Callable[[int], object], seconds: float) -> float:
    draw(0)
    n, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        draw(n)
        n += 1
    return n / elapsed


async def camera_fps(frames: int) -> float:
    config = CameraConfig(roi=ROI, synthetic=SyntheticConfig(realtime=False))
    camera = SyntheticCamera(config, wave, tank_length_m=TANK_LENGTH)
    async with camera:
        await camera.start()
        await camera.next_frame()
        start = time.perf_counter()
        for _ in range(frames):
            await camera.next_frame()
        elapsed = time.perf_counter() - start
        await camera.stop()
    return frames / elapsed


def main() -> int:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    period_s = 1.0 / CAMERA_FPS

    def at(n: int) -> float:
        return wave(round(n * period_s * 1e9))

    renderer = frames_per_second(lambda n: render_frame(CLEAN, at(n), rng), 3.0)
    clean = SurfaceCompositor(CLEAN)
    fast_clean = frames_per_second(lambda n: clean.frame(at(n), rng), 3.0)
    artefacts = SurfaceCompositor(ARTEFACTS)
    fast_artefacts = frames_per_second(lambda n: artefacts.frame(at(n), rng), 3.0)
    camera = asyncio.run(camera_fps(1500))

    print(f"synthetic camera, {ROI.width}×{ROI.height} Mono8, one core; real time = "
          f"{CAMERA_FPS:g} fps; baseline = the exact renderer")
    rows = [("exact renderer (baseline)", renderer),
            ("compositor, clean flask", fast_clean),
            ("compositor, fall-off + droplets + band", fast_artefacts),
            ("SyntheticCamera end to end (asyncio)", camera)]
    for name, fps in rows:
        print(f"  {name:40s} {fps:8.0f} fps  {fps / CAMERA_FPS:6.2f}× real time  "
              f"{fps / renderer:6.1f}× renderer")
    target = 3.0 * CAMERA_FPS
    verdict = "meets" if camera >= target else "MISSES"
    print(f"  target ≥ 3× real time ({target:g} fps) for the synthetic camera: {verdict}")
    return 0 if camera >= target else 1


if __name__ == "__main__":
    raise SystemExit(main())
