"""The compositor draws the renderer's picture: same mean image, same noise level, same truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drivers.twin.compositor import SurfaceCompositor
from drivers.twin.render import (
    BrightBand,
    Droplets,
    LightProfile,
    Meniscus,
    RenderSpec,
    ground_truth,
    render_frame,
    render_mean,
)

SPECS = {
    "clean": RenderSpec(width_px=480, height_px=160, rest_row_px=80.0),
    "artefacts": RenderSpec(width_px=480, height_px=160, rest_row_px=90.0, axis_sign=-1,
                            light=LightProfile(falloff=0.4, centre=(0.3, 0.4)),
                            droplets=Droplets(count=6, clearance_px=20.0),
                            bright_band=BrightBand()),
}


@pytest.mark.parametrize("name", SPECS)
@pytest.mark.parametrize(("eta", "tolerance_dn"), [
    (0.0, 1.0), (0.0004, 1.0), (-0.0009, 1.0),
    (0.012, 4.0),  # the line leaves the ROI at both ends; its steep edge is a little wider
])
def test_noise_free_frames_match_the_renderer(name: str, eta: float, tolerance_dn: float) -> None:
    spec = dataclasses.replace(SPECS[name], noise=None)
    compositor = SurfaceCompositor(spec, bank_size=1)
    image, truth = compositor.frame(eta, np.random.default_rng(0))
    reference, expected_truth = render_mean(spec, eta)
    assert truth == expected_truth
    # The only differences: the tilt's edge widening and 1/64 px rounding of the edge position.
    difference = np.abs(image - reference)
    assert np.max(difference) <= tolerance_dn + 0.5
    assert np.mean(difference) < 0.35  # rounding to whole DN alone costs 0.25 on average


@pytest.mark.parametrize("name", SPECS)
def test_frames_have_the_renderer_truth_and_noise(name: str) -> None:
    spec = SPECS[name]
    compositor = SurfaceCompositor(spec, bank_size=4, seed=1)
    rng = np.random.default_rng(2)
    image, truth = compositor.frame(0.0007, rng)
    assert truth == ground_truth(spec, 0.0007)
    assert image.dtype == np.uint8 and image.shape == (spec.height_px, spec.width_px)
    mean, _ = render_mean(spec, 0.0007)
    ours = image.astype(float) - mean
    theirs = render_frame(spec, 0.0007, rng)[0].astype(float) - mean
    assert abs(ours.mean()) < 0.1
    assert ours.std() == pytest.approx(theirs.std(), rel=0.1)


def test_successive_frames_get_fresh_noise() -> None:
    compositor = SurfaceCompositor(SPECS["clean"], bank_size=4)
    rng = np.random.default_rng(0)
    frames = [compositor.frame(0.0, rng)[0] for _ in range(8)]
    assert len({f.tobytes() for f in frames}) > 1


def test_meniscus_and_bad_sizes_are_refused() -> None:
    with pytest.raises(ValueError, match="meniscus"):
        SurfaceCompositor(RenderSpec(width_px=64, height_px=32, meniscus=Meniscus()))
    with pytest.raises(ValueError, match="phases"):
        SurfaceCompositor(SPECS["clean"], phases=1)
