"""Surface extraction: accuracy against the renderer's ground truth, signs, and refusals."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from drivers.twin import (
    BrightBand,
    Droplets,
    LightProfile,
    Meniscus,
    RenderSpec,
    SensorNoise,
    render_frame,
)
from labd.vision import CameraCalibration, SurfaceExtractor, VisionConfig
from labd.vision.subpixel import _gaussian_peak_offset, band_edges
from plans.models import EXAMPLE_TANK, MSDModel, Tank

L = EXAMPLE_TANK.length
FULL = RenderSpec()  # 1920×400, the flask spanning the ROI
SCENARIOS = {
    "clean": FULL,
    "falloff": dataclasses.replace(FULL, light=LightProfile(falloff=0.4, centre=(0.3, 0.4))),
    "droplets": dataclasses.replace(FULL, droplets=Droplets(count=25)),
    "low contrast": dataclasses.replace(FULL, bright_dn=110.0, dark_dn=70.0),
    "everything": dataclasses.replace(
        FULL, light=LightProfile(falloff=0.4, centre=(0.3, 0.4)), droplets=Droplets(),
        meniscus=Meniscus(), bright_band=BrightBand()),
}


def frame(spec: RenderSpec, eta_m: float, seed: int = 0) -> tuple[np.ndarray, float]:
    image, truth = render_frame(spec, eta_m, np.random.default_rng(seed))
    return image, truth.slope


@pytest.mark.parametrize("name", SCENARIOS)
def test_subpixel_slope_is_within_the_target(name: str) -> None:
    extractor = SurfaceExtractor(VisionConfig(), tank_length=L)
    for seed, eta in enumerate((-0.0025, 0.0, 0.0012)):
        image, slope = frame(SCENARIOS[name], eta, seed)
        fit = extractor.extract(image)
        assert fit.ok, fit.reason
        assert abs(fit.slope - slope) < 2e-5
        assert fit.eta_m == pytest.approx(fit.slope * L / 2)
        assert fit.theta_rad == pytest.approx(np.arctan(fit.slope))


def test_log_parabola_finds_a_sampled_gaussian_peak_exactly() -> None:
    true_offsets = np.linspace(-0.5, 0.5, 11)
    samples = [np.exp(-0.5 * ((k - true_offsets) / 1.3) ** 2) for k in (-1, 0, 1)]
    np.testing.assert_allclose(_gaussian_peak_offset(*samples), true_offsets, atol=1e-12)


def test_noise_free_edge_rows_are_unbiased_at_every_sub_pixel_phase() -> None:
    """A line climbing 1/8 px per sample sweeps every phase; each point must sit on it."""
    spec = dataclasses.replace(FULL, noise=None)
    image, truth = render_frame(spec, -0.0025, np.random.default_rng(0))
    tuning = VisionConfig().subpixel
    points = band_edges(image, (truth.image_slope, truth.intercept_px), tuning, margin=0)
    assert points.x.size == points.columns_sampled
    # Summing 4 columns of a tilted edge averages their rows (the truth at the bin centre);
    # the blend of 4 phases leaves a periodic error of ~0.003 px, 10× below the parabola's.
    np.testing.assert_allclose(points.y, truth.rows(points.x), atol=4e-3)


def test_classic_is_biased_by_uneven_light_where_subpixel_is_not() -> None:
    image, slope = frame(SCENARIOS["falloff"], 0.001)
    classic = SurfaceExtractor(VisionConfig(method="classic")).extract(image)
    subpixel = SurfaceExtractor(VisionConfig()).extract(image)
    assert classic.ok and subpixel.ok
    assert abs(classic.slope - slope) > 1e-4
    assert abs(classic.slope - slope) > 20 * abs(subpixel.slope - slope)


def test_classic_matches_on_a_clean_frame() -> None:
    image, slope = frame(FULL, -0.002)
    fit = SurfaceExtractor(VisionConfig(method="classic")).extract(image)
    assert fit.ok and fit.method == "classic"
    assert fit.slope == pytest.approx(slope, abs=5e-5)


def test_positive_acceleration_gives_negative_eta_end_to_end() -> None:
    """Model → renderer → extractor: a steady forward acceleration tilts the surface down at the
    leading wall, η = −a·L/(2g), and the extractor reports that sign and size."""
    a = 1.5
    model = MSDModel(tank=Tank(length=L, width=0.1, fill_height=0.0166))
    eta_model = float(model.simulate(np.full(20000, a), 0.004)[-1])
    assert eta_model == pytest.approx(-a * L / (2 * 9.81), rel=2e-3)
    for axis_sign in (1, -1):
        spec = dataclasses.replace(FULL, axis_sign=axis_sign)
        image, _ = frame(spec, eta_model)
        fit = SurfaceExtractor(VisionConfig(axis_sign=axis_sign), tank_length=L).extract(image)
        assert fit.ok
        assert fit.eta_m < 0
        assert fit.eta_m == pytest.approx(eta_model, abs=1e-6)
        # The leading wall is on the side s grows toward; the surface is lower (larger row) there.
        right_minus_left = fit.image_slope * (image.shape[1] - 1)
        assert np.sign(right_minus_left) == axis_sign


def test_tracking_gives_the_same_answer_as_a_fresh_search() -> None:
    spec = SCENARIOS["everything"]
    tracked = SurfaceExtractor(VisionConfig())
    fresh = SurfaceExtractor(VisionConfig(subpixel={"track": False}))
    for i in range(6):
        image, slope = frame(spec, 0.002 * np.sin(2 * np.pi * 3 * i / 180), seed=i)
        a, b = tracked.extract(image), fresh.extract(image)
        assert a.ok and b.ok
        # The band may sit a row apart, which can swap a few droplet-hit columns in or out.
        assert a.slope == pytest.approx(b.slope, abs=1e-5)
        assert a.slope == pytest.approx(slope, abs=2e-5)


def test_roi_is_measured_in_its_own_coordinates() -> None:
    image, _ = frame(FULL, 0.001)
    big = np.full((600, 2100), 30, dtype=np.uint8)
    big[150:550, 100:2020] = image
    config = VisionConfig(roi={"x": 100, "y": 150, "width": 1920, "height": 400})
    whole = SurfaceExtractor(VisionConfig()).extract(image)
    cut = SurfaceExtractor(config).extract(big)
    assert cut.ok
    assert cut.slope == pytest.approx(whole.slope, abs=1e-12)
    assert cut.intercept_px == pytest.approx(whole.intercept_px, abs=1e-9)


def test_level_is_reported_with_a_pixel_size() -> None:
    image, _ = frame(FULL, 0.0)
    fit = SurfaceExtractor(VisionConfig(pixel_size_m=FULL.pixel_size_m)).extract(image)
    expected = (400 - 0.5 - FULL.rest_row_px) * FULL.pixel_size_m
    assert fit.level_m == pytest.approx(expected, abs=0.05 * FULL.pixel_size_m)


def test_flat_field_levels_the_backlight() -> None:
    spec = SCENARIOS["falloff"]
    flat = 200.0 * spec.light.gain(spec.width_px, spec.height_px)
    image, slope = frame(spec, -0.001)
    fit = SurfaceExtractor(VisionConfig(), flat_field=flat).extract(image)
    assert fit.ok and abs(fit.slope - slope) < 2e-5


def distort(image: np.ndarray, calibration: CameraCalibration) -> np.ndarray:
    """What a lens with the calibration's distortion makes of an ideal (pinhole) image."""
    h, w = image.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    ideal_u, ideal_v = calibration.undistort_points(u.ravel(), v.ravel())
    return cv2.remap(image, ideal_u.reshape(h, w).astype(np.float32),
                     ideal_v.reshape(h, w).astype(np.float32), cv2.INTER_LINEAR)


def test_undistortion_of_edge_points_recovers_the_straight_surface() -> None:
    calibration = CameraCalibration(
        image_size=(1920, 400), camera_matrix=((1500.0, 0, 960.0), (0, 1500.0, 200.0), (0, 0, 1)),
        dist_coeffs=(-0.25, 0.1, 0.0, 0.0, 0.0), rms_px=0.1, board=(9, 6), square_m=0.005,
        pixel_size_m=FULL.pixel_size_m, views_used=10, views_total=10, reference_view=0)
    ideal, slope = frame(dataclasses.replace(FULL, rest_row_px=120.0, noise=None), 0.0015)
    lens_image = distort(ideal, calibration)
    naive = SurfaceExtractor(VisionConfig()).extract(lens_image)
    corrected = SurfaceExtractor(VisionConfig(), calibration=calibration).extract(lens_image)
    assert corrected.ok, corrected.reason
    assert corrected.slope == pytest.approx(slope, abs=2e-5)
    assert corrected.residual_px < 0.1
    assert abs(naive.slope - slope) > 5 * abs(corrected.slope - slope)
    assert corrected.level_m is not None


# -- frames without a trustworthy surface ------------------------------------------------------

def rejected(image: np.ndarray, method: str = "subpixel") -> str:
    fit = SurfaceExtractor(VisionConfig(method=method)).extract(image)
    assert not fit.ok
    assert fit.reason
    return fit.reason


@pytest.mark.parametrize("method", ["classic", "subpixel"])
def test_dark_frame(method: str) -> None:
    spec = dataclasses.replace(FULL, bright_dn=8.0, dark_dn=2.0)
    assert rejected(frame(spec, 0.0)[0], method).startswith("dark")


@pytest.mark.parametrize("method", ["classic", "subpixel"])
def test_saturated_frame(method: str) -> None:
    image, _ = frame(FULL, 0.0)
    over = np.clip(image.astype(int) * 2, 0, 255).astype(np.uint8)
    assert rejected(over, method).startswith("saturated")


def test_empty_flask_has_no_surface() -> None:
    spec = dataclasses.replace(FULL, rest_row_px=1000.0)  # liquid below the ROI
    image = frame(spec, 0.0)[0]
    assert rejected(image).startswith("too few points")
    rejected(image, "classic")  # Otsu splits the noise; the scattered edges fail the residual


def test_half_blocked_view_is_refused() -> None:
    image, _ = frame(FULL, 0.002)
    image[:, :960] = 15  # something opaque in front of half the flask
    assert rejected(image).startswith("blocked")


@pytest.mark.parametrize("covered", [0.53, 0.7])
def test_object_with_its_own_edge_is_refused(covered: float) -> None:
    image, _ = frame(FULL, -0.002)
    image[60:, round(1920 * (1 - covered)):] = 15  # from row 60 down: a competing, flat edge
    fit = SurfaceExtractor(VisionConfig()).extract(image)
    assert not fit.ok
    assert fit.reason.startswith(("blocked", "ambiguous"))


def test_noise_only_frame_is_refused() -> None:
    noise = np.random.default_rng(5).integers(60, 200, size=(400, 1920), dtype=np.uint8)
    assert not SurfaceExtractor(VisionConfig()).extract(noise).ok


def test_a_lost_track_recovers_with_a_fresh_search() -> None:
    extractor = SurfaceExtractor(VisionConfig())
    first, _ = frame(FULL, 0.002)
    jumped, slope = frame(dataclasses.replace(FULL, rest_row_px=300.0), -0.002, seed=1)
    assert extractor.extract(first).ok
    fit = extractor.extract(jumped)
    assert fit.ok and fit.slope == pytest.approx(slope, abs=2e-5)


def test_low_signal_frame_is_refused_or_right() -> None:
    spec = dataclasses.replace(FULL, bright_dn=60.0, dark_dn=48.0,
                               noise=SensorNoise(electrons_per_dn=4.0, read_noise_dn=3.0))
    image, slope = frame(spec, 0.001)
    fit = SurfaceExtractor(VisionConfig()).extract(image)
    assert not fit.ok or abs(fit.slope - slope) < 1e-4
