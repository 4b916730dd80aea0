"""The digital twin: the simulated world that stands in for the lab (frames rendered here)."""

from drivers.twin.render import (
    BrightBand,
    Droplets,
    GroundTruth,
    LightProfile,
    Meniscus,
    RenderSpec,
    SensorNoise,
    ground_truth,
    render_frame,
    render_mean,
)

__all__ = [
    "BrightBand",
    "Droplets",
    "GroundTruth",
    "LightProfile",
    "Meniscus",
    "RenderSpec",
    "SensorNoise",
    "ground_truth",
    "render_frame",
    "render_mean",
]
