"""The seed's classic pipeline as a working baseline on the simulation's camera frames, whose
view shows the flask's dark walls at both sides (the seed measured inside them)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.ids.synthetic import SyntheticCamera
from labd.config import SIM_CAMERA, SIM_VISION
from labd.vision.classic import WALL_INSET_PX, interior_columns
from labd.vision.extractor import SurfaceExtractor
from plans.models import EXAMPLE_TANK

L = EXAMPLE_TANK.length


def wave(t_ns: int) -> float:
    """±8 mm at 3 Hz, the size of the demo's sloshing."""
    return 0.008 * math.sin(2 * math.pi * 3.0 * t_ns * 1e-9)


async def sim_frames(n: int) -> list[tuple[np.ndarray, float]]:
    config = SIM_CAMERA.model_copy(update={"synthetic": SIM_CAMERA.synthetic.model_copy(
        update={"realtime": False})})
    camera = SyntheticCamera(config, wave, tank_length_m=L)
    async with camera:
        await camera.start()
        frames = [await camera.next_frame() for _ in range(n)]
        await camera.stop()
    return [(f.image, f.truth.eta_m) for f in frames if f.truth is not None]


async def test_classic_measures_the_sim_frames_between_the_walls() -> None:
    frames = await sim_frames(60)
    classic = SurfaceExtractor(SIM_VISION.model_copy(update={"method": "classic"}), L)
    subpixel = SurfaceExtractor(SIM_VISION, L)
    errors = []
    for image, truth in frames:
        fit = classic.extract(image)
        assert fit.ok, fit.reason
        errors.append(fit.eta_m - truth)
        assert subpixel.extract(image).ok
    # Whole-pixel edges on 0.1 mm pixels: η within a few hundredths of a millimetre.
    assert np.sqrt(np.mean(np.square(errors))) < 0.03e-3


async def test_the_interior_lies_inside_both_walls() -> None:
    image, _ = (await sim_frames(1))[0]
    lit_level = (int(image.min()) + int(image.max())) / 2
    inside = interior_columns(image, lit_level)
    # The flask spans 600 of the 640 columns, centred (SIM_CAMERA): walls 20 px wide each side.
    assert inside.start == pytest.approx(20 + WALL_INSET_PX, abs=2)
    assert inside.stop == pytest.approx(620 - WALL_INSET_PX, abs=2)
    assert image[:, inside].min(axis=0).max() < lit_level < image[:, inside].max(axis=0).min()


def test_a_frame_without_lit_air_has_no_interior() -> None:
    dark = np.full((100, 200), 20, dtype=np.uint8)
    assert interior_columns(dark, 100.0) == slice(0, 0)
