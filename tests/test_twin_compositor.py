"""The compositor draws the renderer's picture: same mean image, same noise level, same truth."""

from __future__ import annotations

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
@pytest.mark.parametrize("eta", [0.0, 0.0004, -0.0009])
def test_mean_matches_the_renderer(name: str, eta: float) -> None:
    spec = SPECS[name]
    compositor = SurfaceCompositor(spec, bank_size=1)
    reference, _ = render_mean(spec, eta)
    # The only differences: the tilt's edge widening and 1/64 px rounding of the edge position.
    assert np.max(np.abs(compositor.mean(eta) - reference)) < 1.0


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
