"""Slanted-edge MTF against the closed form of a Gaussian blur, MTF(f) = exp(−2π²σ²f²)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.special import ndtr

from labd.cli import main
from labd.vision.mtf import slanted_edge_mtf


def gaussian_mtf50(sigma_px: float) -> float:
    """Where exp(−2π²σ²f²) = 1/2, in cycles/px."""
    return math.sqrt(math.log(2) / 2) / (math.pi * sigma_px)


def slanted_edge(sigma_px: float, angle_deg: float = 5.0, size: tuple[int, int] = (120, 100),
                 levels: tuple[float, float] = (30.0, 200.0), noise_dn: float = 0.0,
                 seed: int = 0) -> np.ndarray:
    """A Mono8 edge tilted `angle_deg` from the columns, blurred by a Gaussian of σ px along
    its normal and point-sampled at the pixel centres."""
    width, height = size
    slope = math.tan(math.radians(angle_deg))
    y, x = np.mgrid[0:height, 0:width].astype(float)
    normal = (x - (width / 2 - slope * height / 2) - slope * y) * math.cos(math.radians(angle_deg))
    low, high = levels
    image = low + (high - low) * ndtr(normal / sigma_px)
    if noise_dn:
        image += np.random.default_rng(seed).normal(0, noise_dn, image.shape)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("sigma", [0.65, 1.0, 1.5, 2.5])
@pytest.mark.parametrize("angle", [3.0, 5.0, -8.0, 12.0])
def test_mtf50_of_a_gaussian_edge(sigma: float, angle: float) -> None:
    result = slanted_edge_mtf(slanted_edge(sigma, angle))
    assert result.edge_angle_deg == pytest.approx(angle, abs=0.02)
    assert result.mtf50_cy_px == pytest.approx(gaussian_mtf50(sigma), rel=0.01)


def test_whole_curve_follows_the_closed_form() -> None:
    sigma = 1.2
    result = slanted_edge_mtf(slanted_edge(sigma))
    low = result.frequencies_cy_px <= 0.35
    expected = np.exp(-2 * np.pi**2 * sigma**2 * result.frequencies_cy_px[low] ** 2)
    np.testing.assert_allclose(result.mtf[low], expected, atol=0.01)
    assert result.mtf[0] == pytest.approx(1.0)


def test_noisy_horizontal_falling_edge() -> None:
    edge = slanted_edge(1.5, levels=(200.0, 30.0), noise_dn=2.0).T.copy()
    result = slanted_edge_mtf(edge)
    assert result.mtf50_cy_px == pytest.approx(gaussian_mtf50(1.5), rel=0.03)


def test_seed_figures_come_back_in_lp_per_mm_and_mm() -> None:
    # 60 lp/mm on a 4.8 µm sensor is 0.288 cycles/px: a Gaussian of σ = 0.65 px.
    pitch, magnification = 4.8e-6, 0.2778
    result = slanted_edge_mtf(slanted_edge(gaussian_mtf50(1.0) / 0.288), pitch, magnification)
    assert result.mtf50_lp_mm == pytest.approx(result.mtf50_cy_px / (pitch * 1e3))
    assert result.mtf50_lp_mm == pytest.approx(60.0, rel=0.01)
    assert result.object_lp_mm == pytest.approx(result.mtf50_lp_mm * magnification)
    assert result.object_resolution_mm == pytest.approx(0.06, rel=0.01)


@pytest.mark.parametrize(("image", "message"), [
    (np.zeros((10, 50), dtype=np.uint8), "at least"),
    (np.zeros((40, 40, 3), dtype=np.uint8), "2-D"),
    (slanted_edge(1.0, angle_deg=0.5), "outside 2…40°"),
])
def test_unusable_edge_images_are_refused(image: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        slanted_edge_mtf(image)


def test_bad_optics_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="pixel_pitch_m"):
        slanted_edge_mtf(slanted_edge(1.0), pixel_pitch_m=-1.0)


def test_cli_reports_the_mtf(tmp_path: Path, capsys) -> None:
    image = np.full((200, 300), 30, dtype=np.uint8)
    image[50:150, 100:220] = slanted_edge(1.5)
    path = tmp_path / "edge.png"
    cv2.imwrite(str(path), image)
    curve = tmp_path / "mtf.csv"
    code = main(["calibrate", "mtf", str(path), "--roi", "100,50,120,100",
                 "--magnification", "0.5", "--csv", str(curve)])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["mtf50_cy_px"] == pytest.approx(gaussian_mtf50(1.5), rel=0.01)
    assert summary["mtf50_lp_mm"] == pytest.approx(summary["mtf50_cy_px"] / 4.8e-3)
    table = np.loadtxt(curve, delimiter=",", skiprows=1)
    assert table[0, 1] == pytest.approx(1.0)
