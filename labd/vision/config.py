"""The camera/vision configuration: where the surface is in the frame and how it is measured.

`VisionConfig` is a plain pydantic model so the daemon's `Settings` can embed it (as `vision`)
and the CLI can build one from its flags. Every field is validated here, at the boundary.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

_Frozen = ConfigDict(frozen=True, extra="forbid")


class MeasuredRegion(BaseModel):
    """The part of a frame the vision measures, in the frame's pixels: top-left corner (`x`,
    `y`) and size. (The camera's own region of interest, the window read off the sensor, is
    `drivers.ids.config.Roi`; a frame is that window.)"""

    model_config = _Frozen

    x: int = Field(ge=0, description="first column (px)")
    y: int = Field(ge=0, description="first row (px)")
    width: int = Field(gt=0, description="columns (px)")
    height: int = Field(gt=0, description="rows (px)")

    @classmethod
    def parse(cls, text: str) -> MeasuredRegion:
        """An ROI from `"X,Y,W,H"` (as the CLI takes it)."""
        parts = text.split(",")
        if len(parts) != 4:
            raise ValueError(f"roi must be X,Y,W,H (four integers), got {text!r}")
        try:
            x, y, width, height = (int(p) for p in parts)
        except ValueError:
            raise ValueError(f"roi must be X,Y,W,H (four integers), got {text!r}") from None
        return cls(x=x, y=y, width=width, height=height)


class SubpixelTuning(BaseModel):
    """Knobs of the `subpixel` method (pixels and DN; the defaults suit 1920×400 ROIs)."""

    model_config = _Frozen

    column_bin: int = Field(default=4, ge=1, le=64,
                            description="adjacent columns summed into one edge sample")
    column_step: int = Field(default=4, ge=1, le=256,
                             description="columns between edge samples: the fit uses "
                                         "column_bin/column_step of the width (equal: all)")
    coarse_step: int = Field(default=16, ge=1, le=256,
                             description="column spacing of the full-height search")
    band_half_height: int = Field(default=12, ge=4, le=200,
                                  description="rows searched each side of the tracked line")
    min_edge_contrast_dn: float = Field(default=12.0, gt=0, le=255,
                                        description="air-minus-liquid step an edge must show")
    clip_sigmas: float = Field(default=3.0, ge=1.5, le=10,
                               description="outlier clip of the robust fit, in robust σ")
    track: bool = Field(default=True, description="search near the previous frame's line")
    gradient_smoothing: int = Field(default=2, ge=0, le=8,
                                    description="[1, 2, 1] passes over each column's gradient "
                                                "before its peak is refined (for blurred edges)")

    @model_validator(mode="after")
    def _bin_fits_step(self) -> SubpixelTuning:
        if self.column_bin > self.column_step:
            raise ValueError(f"column_bin ({self.column_bin}) must not exceed column_step "
                             f"({self.column_step}): samples would overlap")
        return self


class QualityLimits(BaseModel):
    """When a frame's fit is not trusted (`ok = False`)."""

    model_config = _Frozen

    min_bright_dn: float = Field(default=40.0, ge=0, le=255,
                                 description="the lit air must reach this level (else 'dark')")
    max_saturated_fraction: float = Field(default=0.01, ge=0, le=1,
                                          description="share of pixels at 255 (else 'saturated')")
    min_points: int = Field(default=20, ge=3, description="edge samples the fit needs")
    min_coverage: float = Field(default=0.6, gt=0, le=1,
                                description="share of sampled columns with a good edge "
                                            "(else 'blocked')")
    min_span: float = Field(default=0.6, gt=0, le=1,
                            description="share of the ROI width the inliers must span")
    max_rival_coverage: float = Field(default=0.2, gt=0, le=1,
                                      description="share of columns that may agree on a second "
                                                  "straight edge (else 'ambiguous')")
    max_residual_px: float = Field(default=0.8, gt=0,
                                   description="rms distance of inliers from the line (px)")
    max_slope_stderr: float = Field(default=5e-5, gt=0,
                                    description="largest standard error of the fitted slope "
                                                "(5e-5: η ± 1.5 µm for L = 60 mm)")
    max_abs_slope: float = Field(default=0.5, gt=0, description="largest credible |dz/ds|")


class VisionConfig(BaseModel):
    """Everything the extractor needs to know about the camera and the method.

    `axis_sign` maps the image's x direction onto the flask axis: +1 when s grows with the
    column. `pixel_size_m` is the object-plane pixel size (m/px) used to report the surface
    level; a `calibration_file` (from `labd calibrate camera`) supplies it instead and also
    undistorts the edge points. `sensor_offset` is the camera-side ROI's top-left corner on the
    sensor, so edge points can be mapped into the calibration's full-sensor coordinates.
    """

    model_config = _Frozen

    method: Literal["classic", "subpixel"] = "subpixel"
    roi: MeasuredRegion | None = Field(default=None,
                                       description="measured region; None = whole frame")
    axis_sign: Literal[1, -1] = 1
    pixel_size_m: float | None = Field(default=None, gt=0, allow_inf_nan=False)
    calibration_file: Path | None = None
    sensor_offset: tuple[int, int] = Field(default=(0, 0), description="(x, y) px on the sensor")
    column_margin_px: int = Field(default=0, ge=0,
                                  description="columns skipped at each ROI side (wall menisci)")
    subpixel: SubpixelTuning = SubpixelTuning()
    quality: QualityLimits = QualityLimits()
