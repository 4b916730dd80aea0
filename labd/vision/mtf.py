"""Slanted-edge MTF in the style of ISO 12233: how sharply the optics image an edge.

A straight edge tilted a few degrees from the pixel grid is seen by every row at a slightly
different sub-pixel phase. Projecting all pixels onto the edge normal and binning them at a
quarter pixel gives a 4× supersampled edge spread function (ESF); its derivative is the line
spread function (LSF) and the modulus of the LSF's Fourier transform, normalised at zero, is the
MTF. Frequencies are in cycles per pixel along the edge normal. The derivative filter's and the
quarter-pixel bins' own responses are divided out, so a Gaussian blur of σ px gives back
MTF(f) = exp(−2π²σ²f²), with MTF50 = √(ln 2 / 2)/(π σ).

Reported resolution: MTF50 in cycles/px, in line pairs per mm on the sensor (with the pixel
pitch), in the object plane (times the magnification M = image size / object size), and the
object-plane resolution as the width of one line pair there, 1/(lp/mm in the object plane). With
the seed's 4.8 µm pixels, its "60.0 lp/mm at 50 %" and "0.06 mm" match this reading for M ≈ 0.28.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

MIN_EDGE_SIZE = 20  # px each way
MIN_ESF_HALF_WIDTH_PX = 4.0


@dataclass(frozen=True)
class MtfResult:
    """The measured MTF and its 50 % point (see the module docstring for the units)."""

    edge_angle_deg: float
    frequencies_cy_px: FloatArray
    mtf: FloatArray
    mtf50_cy_px: float
    mtf50_lp_mm: float | None = None
    object_lp_mm: float | None = None
    object_resolution_mm: float | None = None

    def summary(self) -> dict[str, float | None]:
        """The scalar figures, JSON-ready."""
        return {
            "edge_angle_deg": self.edge_angle_deg,
            "mtf50_cy_px": self.mtf50_cy_px,
            "mtf50_lp_mm": self.mtf50_lp_mm,
            "object_lp_mm": self.object_lp_mm,
            "object_resolution_mm": self.object_resolution_mm,
        }


def _row_edge_positions(image: FloatArray, window: FloatArray | None) -> FloatArray:
    """The edge column in each row: the centroid of the (windowed) row derivative. The
    derivative keeps its sign (turned so the edge is positive) so that noise averages out."""
    derivative = np.diff(image, axis=1)
    if derivative.sum() < 0:
        derivative = -derivative
    if window is not None:
        derivative = derivative * window
    columns = np.arange(derivative.shape[1]) + 0.5
    weight = derivative.sum(axis=1)
    if np.any(weight <= 0):
        raise ValueError("no edge: some rows are flat")
    return (derivative @ columns) / weight


def _edge_line(image: FloatArray) -> tuple[float, float]:
    """Edge column = slope·row + offset, from row centroids refined inside a Hamming window."""
    rows = np.arange(image.shape[0], dtype=float)
    slope, offset = np.polyfit(rows, _row_edge_positions(image, None), 1)
    width = image.shape[1] - 1
    columns = np.arange(width) + 0.5
    half = max(width / 4, 8.0)
    centre = slope * rows[:, None] + offset
    distance = np.clip((columns[None, :] - centre) / half, -1, 1)
    hamming = 0.54 + 0.46 * np.cos(np.pi * distance)
    slope, offset = np.polyfit(rows, _row_edge_positions(image, hamming), 1)
    return float(slope), float(offset)


def _oriented(image: NDArray[np.generic]) -> FloatArray:
    """The image as float with the edge running down the rows (transposed if horizontal)."""
    data = np.asarray(image, dtype=np.float64)
    across = np.abs(np.diff(data, axis=1)).sum()
    down = np.abs(np.diff(data, axis=0)).sum()
    return data if across >= down else data.T


def slanted_edge_mtf(image: NDArray[np.generic], pixel_pitch_m: float | None = None,
                     magnification: float | None = None, oversampling: int = 4) -> MtfResult:
    """The MTF of one slanted edge (a 2-D image holding a single straight edge, 2–40° off the
    pixel grid). `pixel_pitch_m` (m) gives lp/mm on the sensor; with `magnification` too, the
    object-plane figures."""
    data = np.asarray(image)
    if data.ndim != 2 or not np.issubdtype(data.dtype, np.number):
        raise ValueError(f"the edge image must be a 2-D numeric array, got {data.dtype} "
                         f"with shape {data.shape}")
    if min(data.shape) < MIN_EDGE_SIZE:
        raise ValueError(f"the edge image must be at least {MIN_EDGE_SIZE} px each way, "
                         f"got {data.shape[1]}×{data.shape[0]}")
    for name, value in (("pixel_pitch_m", pixel_pitch_m), ("magnification", magnification)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be positive, got {value}")
    if oversampling < 2:
        raise ValueError(f"oversampling must be ≥ 2, got {oversampling}")

    data = _oriented(data)
    height, width = data.shape
    slope, offset = _edge_line(data)
    angle = math.degrees(math.atan(slope))
    if not 2.0 <= abs(angle) <= 40.0:
        raise ValueError(f"edge angle {angle:.2f}° is outside 2…40°: tilt the edge so each row "
                         f"sees it at a different sub-pixel phase")
    cos = math.cos(math.atan(slope))
    rows = np.arange(height, dtype=float)[:, None]
    columns = np.arange(width, dtype=float)[None, :]
    distance = (columns - (slope * rows + offset)) * cos
    # Only the span that every row covers, so each bin mixes all phases alike.
    edge_columns = slope * np.arange(height) + offset
    reach = min(edge_columns.min(), width - 1 - edge_columns.max()) * cos
    if reach < MIN_ESF_HALF_WIDTH_PX:
        raise ValueError("the edge is too close to the image border: keep at least "
                         f"{MIN_ESF_HALF_WIDTH_PX:.0f} px of both sides in every row")
    step = 1.0 / oversampling
    n_bins = 2 * int(reach / step)
    index = np.floor((distance + n_bins * step / 2) / step).astype(np.int64)
    inside = (index >= 0) & (index < n_bins)
    counts = np.bincount(index[inside], minlength=n_bins)
    sums = np.bincount(index[inside], weights=data[inside], minlength=n_bins)
    filled = counts > 0
    centres = np.arange(n_bins)
    esf = np.interp(centres, centres[filled], sums[filled] / counts[filled])

    lsf = np.gradient(esf)
    lsf *= np.hamming(n_bins)
    spectrum = np.abs(np.fft.rfft(lsf))
    if spectrum[0] <= 0:
        raise ValueError("no edge: the edge spread function has no net step")
    frequencies = np.fft.rfftfreq(n_bins, d=step)
    mtf = spectrum / spectrum[0]
    # Undo the central difference's and the bins' own low-pass responses (both → 1 at f = 0).
    derivative_response = np.sinc(2 * frequencies * step)
    bin_response = np.sinc(frequencies * step)
    usable = frequencies <= 1.0
    frequencies = frequencies[usable]
    mtf = mtf[usable] / (derivative_response[usable] * bin_response[usable])

    mtf50 = _crossing(frequencies, mtf, 0.5)
    lp_mm = object_lp = resolution = None
    if pixel_pitch_m is not None:
        lp_mm = mtf50 / (pixel_pitch_m * 1e3)
        if magnification is not None:
            object_lp = lp_mm * magnification
            resolution = 1.0 / object_lp
    return MtfResult(edge_angle_deg=angle, frequencies_cy_px=frequencies, mtf=mtf,
                     mtf50_cy_px=mtf50, mtf50_lp_mm=lp_mm, object_lp_mm=object_lp,
                     object_resolution_mm=resolution)


def _crossing(frequencies: FloatArray, mtf: FloatArray, level: float) -> float:
    """The first frequency where the MTF falls to `level`, linearly interpolated."""
    below = np.nonzero(mtf < level)[0]
    if below.size == 0 or below[0] == 0:
        raise ValueError(f"the MTF does not cross {level:.0%} below 1 cycle/px")
    k = below[0]
    f0, f1, m0, m1 = frequencies[k - 1], frequencies[k], mtf[k - 1], mtf[k]
    return float(f0 + (m0 - level) * (f1 - f0) / (m0 - m1))
