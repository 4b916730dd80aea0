"""The twin's frame renderer: the picture it draws agrees with the ground truth it returns."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drivers.twin import (
    BrightBand,
    Droplets,
    LightProfile,
    Meniscus,
    RenderSpec,
    SensorNoise,
    ground_truth,
    render_frame,
    render_mean,
)

SMALL = RenderSpec(width_px=640, height_px=160, pixel_size_m=0.060 / 640, rest_row_px=80.0,
                   noise=None)


def half_level_rows(mean: np.ndarray, spec: RenderSpec) -> np.ndarray:
    """Per column, the row where the noise-free image crosses halfway from air to liquid."""
    light = spec.bright_dn * spec.light.gain(spec.width_px, spec.height_px)
    level = mean / light  # transmission: 1 in air, dark/bright in liquid
    half = 0.5 * (1 + spec.dark_dn / spec.bright_dn)
    below = level < half
    first = np.argmax(below, axis=0)
    cols = np.arange(spec.width_px)
    above_value, below_value = level[first - 1, cols], level[first, cols]
    return first - 1 + (above_value - half) / (above_value - below_value)


def test_drawn_edge_is_the_true_line() -> None:
    spec = dataclasses.replace(SMALL, light=LightProfile(falloff=0.4, centre=(0.2, 0.3)))
    mean, truth = render_mean(spec, eta_m=-0.0015)
    rows = half_level_rows(mean, spec)
    # Linear interpolation between samples of the blurred step is good to about 0.01 px.
    np.testing.assert_allclose(rows, truth.rows(np.arange(spec.width_px)), atol=0.02)


def test_negative_eta_lowers_the_surface_at_positive_s() -> None:
    # axis_sign = +1: s grows with the column, so the wall at s = +L/2 is the right edge, and
    # a lower surface there is a larger row (rows grow downward).
    mean, truth = render_mean(SMALL, eta_m=-0.002)
    rows = half_level_rows(mean, SMALL)
    assert rows[-1] > rows[0] + 10
    assert truth.slope == pytest.approx(2 * -0.002 / SMALL.tank_length_m)
    assert truth.image_slope == pytest.approx(-truth.slope)
    assert truth.theta_rad == pytest.approx(np.arctan(truth.slope))


def test_axis_sign_mirrors_the_image() -> None:
    right_positive, _ = render_mean(SMALL, eta_m=0.001)
    left_positive, truth = render_mean(dataclasses.replace(SMALL, axis_sign=-1), eta_m=0.001)
    np.testing.assert_allclose(left_positive, right_positive[:, ::-1], atol=1e-9)
    assert truth.image_slope == pytest.approx(truth.slope)


def test_plane_pivots_about_the_tank_centre() -> None:
    truth = ground_truth(SMALL, eta_m=0.003)
    assert truth.rows(np.array([SMALL.centre_column]))[0] == pytest.approx(SMALL.rest_row_px)


def test_noise_has_the_shot_and_read_variance() -> None:
    noise = SensorNoise(electrons_per_dn=20.0, read_noise_dn=1.5)
    spec = dataclasses.replace(SMALL, noise=noise, rest_row_px=150.0)
    frame, _ = render_frame(spec, 0.0, np.random.default_rng(1))
    air = frame[10:120].astype(float)
    expected = spec.bright_dn / noise.electrons_per_dn + noise.read_noise_dn**2 + 1 / 12
    assert air.mean() == pytest.approx(spec.bright_dn, abs=0.2)
    assert air.var() == pytest.approx(expected, rel=0.05)


def test_falloff_darkens_the_far_corner_by_the_given_fraction() -> None:
    gain = LightProfile(falloff=0.4, centre=(0.25, 0.5)).gain(100, 50)
    assert gain.max() == pytest.approx(1.0, abs=1e-3)
    assert gain[0, -1] == pytest.approx(0.6)
    assert gain[0, -1] < gain[0, 0]


def test_droplets_stay_put_and_above_the_surface() -> None:
    spec = dataclasses.replace(SMALL, droplets=Droplets(count=10, clearance_px=20))
    first, _ = render_mean(spec, 0.0)
    again, _ = render_mean(spec, 0.0)
    plain, _ = render_mean(SMALL, 0.0)
    np.testing.assert_array_equal(first, again)
    changed = np.nonzero(np.any(np.abs(first - plain) > 1e-6, axis=1))[0]
    assert changed.size > 0
    assert changed.max() < SMALL.rest_row_px - 20 + 3


def test_meniscus_lifts_the_edge_at_the_walls_only() -> None:
    spec = dataclasses.replace(SMALL, meniscus=Meniscus(height_px=15, decay_px=20))
    rows = half_level_rows(render_mean(spec, 0.0)[0], spec)
    assert rows[0] < SMALL.rest_row_px - 10 and rows[-1] < SMALL.rest_row_px - 10
    assert rows[320] == pytest.approx(SMALL.rest_row_px, abs=0.01)


def test_bright_band_sits_below_the_surface() -> None:
    band = BrightBand(offset_px=15, width_px=2, gain=0.3)
    mean, _ = render_mean(dataclasses.replace(SMALL, bright_band=band), 0.0)
    column = mean[:, 320]
    assert np.argmax(column[90:]) + 90 == 95


def test_walls_outside_the_tank_are_dark() -> None:
    spec = dataclasses.replace(SMALL, tank_length_m=0.5 * SMALL.tank_length_m)
    mean, _ = render_mean(spec, 0.0)
    assert mean[:40, :100].max() == pytest.approx(spec.dark_dn)
    assert mean[:40, 320].min() == pytest.approx(spec.bright_dn, rel=1e-3)


def test_frame_is_mono8_of_the_spec_size() -> None:
    frame, _ = render_frame(RenderSpec(width_px=300, height_px=50, rest_row_px=25),
                            0.0, np.random.default_rng(0))
    assert frame.dtype == np.uint8 and frame.shape == (50, 300)


@pytest.mark.parametrize(("field", "value"), [
    ("axis_sign", 0), ("pixel_size_m", 0.0), ("width_px", 0), ("bright_dn", 300.0),
    ("blur_px", -1.0), ("tank_length_m", -0.1),
])
def test_bad_spec_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        RenderSpec(**{field: value})


def test_bad_parts_name_their_field() -> None:
    with pytest.raises(ValueError, match="falloff"):
        LightProfile(falloff=1.2)
    with pytest.raises(ValueError, match="radius_px"):
        Droplets(radius_px=(5.0, 2.0))
    with pytest.raises(ValueError, match="eta_m"):
        ground_truth(SMALL, float("nan"))
