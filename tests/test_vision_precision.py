"""Smoothing each column's gradient before its peak is refined: a blurred, noisy edge is
located more precisely, and a clean one no worse, without moving the line (no bias)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from drivers.twin import RenderSpec, SensorNoise, render_frame
from labd.vision import SubpixelTuning, SurfaceExtractor, VisionConfig

L = 0.060
BLURRED = RenderSpec(width_px=960, height_px=200, pixel_size_m=L / 960, tank_length_m=L,
                     rest_row_px=100.0, blur_px=2.0,
                     noise=SensorNoise(electrons_per_dn=8.0, read_noise_dn=2.0))


def slope_errors(spec: RenderSpec, passes: int, frames: int = 16) -> np.ndarray:
    rng = np.random.default_rng(3)
    extractor = SurfaceExtractor(VisionConfig(subpixel=SubpixelTuning(gradient_smoothing=passes)),
                                 tank_length=L)
    errors = []
    for i in range(frames):
        eta = 0.002 * math.sin(2 * math.pi * 3.02 * i / 180)
        image, truth = render_frame(spec, eta, rng)
        fit = extractor.extract(image)  # judged or not, the fit reports its slope
        errors.append(fit.slope - truth.slope)
    return np.array(errors)


def rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values**2)))


def test_smoothing_locates_a_blurred_noisy_edge_better() -> None:
    plain, smoothed = slope_errors(BLURRED, 0), slope_errors(BLURRED, 2)
    assert rms(smoothed) < 0.5 * rms(plain)  # measured: 0.30
    # No bias: the mean error stays within the scatter of a mean over these frames.
    assert abs(smoothed.mean()) < 3 * smoothed.std() / math.sqrt(smoothed.size)


def test_smoothing_costs_nothing_on_a_sharp_clean_edge() -> None:
    sharp = dataclasses.replace(BLURRED, blur_px=1.0, noise=None)
    assert rms(slope_errors(sharp, 2, frames=10)) <= rms(slope_errors(sharp, 0, frames=10)) + 2e-6


def test_the_default_smooths_twice() -> None:
    assert SubpixelTuning().gradient_smoothing == 2
    with pytest.raises(ValueError, match="gradient_smoothing"):
        SubpixelTuning(gradient_smoothing=9)
