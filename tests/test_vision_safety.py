"""A wrong η must never come back with ok = True, whatever the frame throws at the extractor.

This holds for the `subpixel` method. The `classic` baseline (the seed's pipeline as written)
refuses dark, saturated, empty and scattered frames too, but a global threshold under uneven
light moves its edge without raising the residual: that bias is what it is kept to show.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.twin import Droplets, LightProfile, RenderSpec, SensorNoise, render_frame
from labd.vision import SurfaceExtractor, VisionConfig

L = 0.060
BASE = RenderSpec(width_px=640, height_px=160, pixel_size_m=L / 640, tank_length_m=L,
                  rest_row_px=80.0)
WRONG_ETA_M = 1e-5  # 0.01 mm: a sixth of the seed's 0.06 mm resolution


@st.composite
def troubled_frames(draw: st.DrawFn) -> tuple[np.ndarray, float]:
    bright = draw(st.floats(20.0, 240.0))
    spec = dataclasses.replace(
        BASE,
        bright_dn=bright,
        dark_dn=bright * draw(st.floats(0.05, 0.95)),
        blur_px=draw(st.floats(0.5, 3.0)),
        light=LightProfile(falloff=draw(st.floats(0.0, 0.7)),
                           centre=(draw(st.floats(0, 1)), draw(st.floats(0, 1)))),
        noise=SensorNoise(electrons_per_dn=draw(st.floats(1.0, 60.0)),
                          read_noise_dn=draw(st.floats(0.0, 4.0))),
        droplets=Droplets(count=draw(st.integers(0, 40)), opacity=draw(st.floats(0.2, 1.0)),
                          clearance_px=draw(st.floats(0.0, 30.0)), seed=draw(st.integers(0, 99))),
    )
    eta = draw(st.floats(-0.004, 0.004))
    image, truth = render_frame(spec, eta, np.random.default_rng(draw(st.integers(0, 2**16))))
    if draw(st.booleans()):  # an opaque object somewhere in the view, with its own edge
        # Up to half the width. An occluder whose straight edge hides most of the surface can
        # look like a flat surface in a single frame; the extractor's rival-edge check refuses
        # such frames when the rest of the surface shows clearly (test_vision.py), but noise
        # can hide that rest, so no guarantee is claimed there.
        top = draw(st.integers(0, 159))
        left = draw(st.integers(0, 639))
        width = draw(st.integers(1, 320))
        image[top:, left:left + width] = draw(st.integers(0, 40))
    return image, truth.eta_m


@settings(max_examples=150, deadline=None)
@given(troubled_frames())
def test_ok_means_right(case: tuple[np.ndarray, float]) -> None:
    image, eta = case
    fit = SurfaceExtractor(VisionConfig(), tank_length=L).extract(image)
    if fit.ok:
        assert abs(fit.eta_m - eta) < WRONG_ETA_M, fit
    else:
        assert fit.reason
