"""Recording modes: which part of each camera frame goes into the trial's file.

Camera noise does not compress (lz4 saves about a fifth of a 1920×400 frame), so the only way to
a smaller file is to store less. η is measured on every frame and written at the full rate in
every mode; what changes is the image kept beside it:

- `full`: every frame, whole (the default);
- `band`: the band of rows the vision tracks, following the fitted surface line, `2·h + 1` rows
  of every column (h = `band_half_height_px`), straightened into a rectangle; every
  `full_frame_every`-th frame, and any frame whose fit failed, is kept whole. A `/camera/band`
  message tells where the band came from, so its pixels can be put back;
- `decimate`: one frame in `keep_every`, whole.

Rows and columns are frame pixels; the line is `row = image_slope · column + intercept_px`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field


class ImageRecording(BaseModel):
    """The `recorder.images` table."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    mode: Literal["full", "band", "decimate"] = "full"
    band_half_height_px: int = Field(default=24, ge=1, le=2048,
                                     description="band mode: rows kept each side of the surface")
    full_frame_every: int = Field(default=30, ge=1, le=1_000_000,
                                  description="band mode: keep every n-th frame whole")
    keep_every: int = Field(default=4, ge=1, le=10_000,
                            description="decimate mode: keep one frame in n")

    def stored_fraction(self, frame_height: int) -> float:
        """The share of the camera's bytes this mode stores (an upper bound for `band`, whose
        failed fits are kept whole)."""
        if self.mode == "decimate":
            return 1.0 / self.keep_every
        if self.mode == "band":
            rows = min(2 * self.band_half_height_px + 1, frame_height)
            every = 1.0 / self.full_frame_every
            return every + (1.0 - every) * rows / frame_height
        return 1.0


@dataclass(frozen=True)
class Band:
    """A band cut along the surface line: `pixels[k, x] = frame[first_row[x] + k, x]`, with
    `first_row[x] = clip(round(image_slope · x + intercept_px) − half_height_px)`."""

    pixels: NDArray[np.uint8]
    image_slope: float
    intercept_px: float
    half_height_px: int


def cut_band(frame: NDArray[np.uint8], image_slope: float, intercept_px: float,
             half_height_px: int) -> Band:
    """The band of `2·half_height_px + 1` rows around the line in every column of `frame`
    (kept inside the frame: near an edge the band stops at it rather than shrinking)."""
    height, width = frame.shape
    rows = min(2 * half_height_px + 1, height)
    columns = np.arange(width)
    centre = np.rint(image_slope * columns + intercept_px)
    first = np.clip(centre - half_height_px, 0, height - rows).astype(np.intp)
    pixels = frame[first[None, :] + np.arange(rows)[:, None], columns[None, :]]
    return Band(np.ascontiguousarray(pixels), image_slope, intercept_px, half_height_px)


def band_rows(band: Band, frame_height: int) -> NDArray[np.intp]:
    """The frame row of each band pixel (`rows[k, x]`), to put a band back into a frame."""
    rows, width = band.pixels.shape
    columns = np.arange(width)
    centre = np.rint(band.image_slope * columns + band.intercept_px)
    first = np.clip(centre - band.half_height_px, 0, frame_height - rows).astype(np.intp)
    return first[None, :] + np.arange(rows)[:, None]


class FrameSelector:
    """Decides, frame by frame, what of the image a trial stores (see the module docstring).
    `roi_offset` is the vision ROI's (column, row) in the frame, to which the fit's line is
    relative."""

    def __init__(self, config: ImageRecording, roi_offset: tuple[int, int] = (0, 0)) -> None:
        self.config = config
        self._x0, self._y0 = roi_offset
        self._count = 0

    def select(self, frame: NDArray[np.uint8], fit_ok: bool, image_slope: float,
               intercept_px: float) -> NDArray[np.uint8] | Band | None:
        """The whole frame, a band of it, or None (not stored). The line is in vision-ROI
        pixels, as `SurfaceFit` gives it."""
        index, self._count = self._count, self._count + 1
        config = self.config
        if config.mode == "decimate":
            return frame if index % config.keep_every == 0 else None
        if config.mode == "band" and fit_ok and index % config.full_frame_every != 0 \
                and np.isfinite(image_slope) and np.isfinite(intercept_px):
            # Frame rows: the ROI's line shifted by the ROI's offset.
            intercept = self._y0 + intercept_px - image_slope * self._x0
            return cut_band(frame, image_slope, intercept, config.band_half_height_px)
        return frame
