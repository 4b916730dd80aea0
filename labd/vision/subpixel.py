"""Sub-pixel edge points of the free surface, column by column.

The surface is the place in each column where the light steps down from the lit air to the dark
liquid, so its row is the peak of the downward intensity gradient. Two passes keep the work small
enough for 1,000+ frames/s without touching every pixel of a 1920×400 frame:

- a coarse pass (without a usable previous line, or to look for a competing edge when the
  fit leaves many columns unexplained) finds the strongest step in every `coarse_step`-th
  column over the full height, whole rows only, and fits a rough line;
- the fine pass sums `column_bin` adjacent columns inside a band of ±`band_half_height` rows
  around the predicted line, smooths each column's gradient with `gradient_smoothing` passes of
  [1, 2, 1] (a blurred edge's peak is broad, and three raw samples of it are noise-limited: two
  passes halve the slope error at σ = 2 px blur), and refines each peak with a 3-point
  Gaussian (log-parabola) interpolation: exact for a Gaussian peak, and within 0.003 px on the
  gradient of a blurred edge (σ = 1.2 px, 4 columns binned), where the plain parabola pulls
  each point up to 0.025 px toward the nearest row, a bias that does not average out along a
  gentle tilt.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from labd.vision.config import SubpixelTuning
from labd.vision.fit import robust_line

FloatArray = NDArray[np.float64]

_CONTRAST_REACH = 4  # rows either side of the peak where the plateau levels are read


@dataclass(frozen=True)
class EdgePoints:
    """Edge positions in ROI pixels and how many columns were examined to find them."""

    x: FloatArray
    y: FloatArray
    columns_sampled: int


def _flat_pixels(roi: NDArray[np.uint8]) -> tuple[NDArray[np.uint8], int]:
    """A 1-D view of the ROI's pixels and its row stride, so pixel (r, c) is [r·stride + c].
    An ROI cut from a wider frame is viewed in place rather than copied."""
    height, width = roi.shape
    if roi.flags.c_contiguous:
        return roi.reshape(-1), width
    if roi.strides[1] != 1:
        return np.ascontiguousarray(roi).reshape(-1), width
    row_stride = roi.strides[0]
    span = (height - 1) * row_stride + width
    return np.lib.stride_tricks.as_strided(roi, shape=(span,), strides=(1,)), row_stride


def _gaussian_peak_offset(left: FloatArray, centre: FloatArray, right: FloatArray) -> FloatArray:
    """Sub-sample offset (−0.5…0.5) of a peak from three samples: the log-parabola where all are
    positive, the parabola elsewhere."""
    with np.errstate(divide="ignore", invalid="ignore"):
        positive = (left > 0) & (centre > 0) & (right > 0)
        ll, lc, lr = (np.log(np.where(positive, v, 1.0)) for v in (left, centre, right))
        log_den = ll - 2 * lc + lr
        lin_den = left - 2 * centre + right
        offset = np.where(positive & (log_den < 0), 0.5 * (ll - lr) / log_den,
                          np.where(lin_den < 0, 0.5 * (left - right) / lin_den, 0.0))
    return np.clip(offset, -0.5, 0.5)


def _binomial_smooth(gradient: FloatArray) -> FloatArray:
    """[1, 2, 1]/4 along each row's band, ends kept: a symmetric kernel that leaves a symmetric
    peak where it was and averages the noise of a broad (blurred) one over more rows."""
    out = gradient.copy()
    out[:, 1:-1] = 0.25 * gradient[:, :-2] + 0.5 * gradient[:, 1:-1] + 0.25 * gradient[:, 2:]
    return out


def coarse_points(roi: NDArray[np.uint8], tuning: SubpixelTuning, margin: int) -> EdgePoints:
    """The strongest downward step (whole rows) in every `coarse_step`-th column over the full
    height, where it shows at least the minimum contrast."""
    height, width = roi.shape
    columns = np.arange(margin, width - margin, tuning.coarse_step)
    if columns.size == 0 or height < 2 * _CONTRAST_REACH + 4:
        return EdgePoints(np.empty(0), np.empty(0), columns_sampled=max(columns.size, 1))
    profile = roi[:, columns].astype(np.float32)
    smooth = profile[:-2] + profile[1:-1] + profile[2:]  # rows 1…H-2, three-row box
    gradient = smooth[:-2] - smooth[2:]                  # rows 2…H-3
    peak = np.argmax(gradient, axis=0)
    above = np.clip(peak + 1 - _CONTRAST_REACH, 0, smooth.shape[0] - 1)
    below = np.clip(peak + 1 + _CONTRAST_REACH, 0, smooth.shape[0] - 1)
    index = np.arange(columns.size)
    contrast = (smooth[above, index] - smooth[below, index]) / 3.0
    good = contrast >= tuning.min_edge_contrast_dn
    return EdgePoints(columns[good].astype(float), (peak[good] + 2).astype(float),
                      columns_sampled=int(columns.size))


def coarse_line(points: EdgePoints, tuning: SubpixelTuning) -> tuple[float, float] | None:
    """A rough line (image slope, intercept) through coarse points, or None when too few."""
    if points.x.size < 3:
        return None
    fit = robust_line(points.x, points.y, tuning.clip_sigmas)
    return fit.slope, fit.intercept


def band_edges(roi: NDArray[np.uint8], line: tuple[float, float], tuning: SubpixelTuning,
               margin: int, flat_gain: NDArray[np.float32] | None = None) -> EdgePoints:
    """Sub-pixel edge points within a band around `line` (image slope, intercept in ROI px).

    `flat_gain`, if given, is the per-pixel flat-field correction (ROI-sized) applied to the
    band's pixels only.
    """
    height, width = roi.shape
    slope, intercept = line
    starts = np.arange(margin, width - margin - tuning.column_bin + 1, tuning.column_step)
    centres = starts + (tuning.column_bin - 1) / 2.0
    reach = tuning.band_half_height + 1  # one more row each side for the central difference
    predicted = np.rint(intercept + slope * centres).astype(np.int64)
    inside = (predicted - reach >= 0) & (predicted + reach <= height - 1)
    starts, centres, predicted = starts[inside], centres[inside], predicted[inside]
    if starts.size == 0:
        return EdgePoints(np.empty(0), np.empty(0), columns_sampled=int(inside.size))

    offsets = np.arange(-reach, reach + 1)
    # One row of `profile` per edge sample (its band is then contiguous for the row-wise steps
    # below), gathered once per column of the bin from a flat view of the pixels: far cheaper
    # than a 3-D fancy index.
    pixels, row_stride = _flat_pixels(roi)
    index = (predicted * row_stride + starts)[:, None] + (offsets * row_stride)[None, :]
    if flat_gain is None:
        total = pixels[index].astype(np.uint16)  # a bin of up to 64 × 255 fits in 16 bits
        for k in range(1, tuning.column_bin):
            total += pixels[k:][index]
        profile = total.astype(np.float32)
    else:
        gains = flat_gain.reshape(-1)
        gain_index = (predicted * width + starts)[:, None] + (offsets * width)[None, :]
        profile = np.zeros(index.shape, dtype=np.float32)
        for k in range(tuning.column_bin):
            profile += pixels[k:][index] * gains[k:][gain_index]
    profile *= 1.0 / tuning.column_bin

    gradient = profile[:, :-2] - profile[:, 2:]  # gradient[:, j] sits on band row j + 1
    for _ in range(tuning.gradient_smoothing):
        gradient = _binomial_smooth(gradient)
    n_grad = gradient.shape[1]
    peak = np.argmax(gradient[:, 1:-1], axis=1) + 1
    row_in_band = peak + 1
    samples = np.arange(starts.size)
    above = np.maximum(row_in_band - _CONTRAST_REACH, 0)
    below = np.minimum(row_in_band + _CONTRAST_REACH, offsets.size - 1)
    contrast = profile[samples, above] - profile[samples, below]
    good = ((contrast >= tuning.min_edge_contrast_dn) & (peak > 1) & (peak < n_grad - 2))
    flat_peak = samples[good] * n_grad + peak[good]
    grad = gradient.reshape(-1)
    offset = _gaussian_peak_offset(grad[flat_peak - 1], grad[flat_peak], grad[flat_peak + 1])
    y = predicted[good] + offsets[row_in_band[good]] + offset
    return EdgePoints(centres[good].astype(float), y.astype(float),
                      columns_sampled=int(inside.size))
