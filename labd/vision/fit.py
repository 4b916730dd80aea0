"""Line fits through edge points and what a frame's fit reports.

Image convention: x is the column, y the row (growing downward); a line is y = image_slope·x +
intercept in pixels. The physical surface slope is dz/ds with z up and s along the flask axis,
so dz/ds = −axis_sign·aspect·image_slope, where `aspect` = fx/fy corrects non-square pixels.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_MAD_TO_SIGMA = 1.4826
_MIN_SCALE_PX = 0.05  # below this the clip would reject good points of a noise-free image


@dataclass(frozen=True)
class LineFit:
    """A fitted line y = slope·x + intercept (px), its inlier mask, their rms residual and the
    slope's standard error (from the residual scatter, as if the points were independent)."""

    slope: float
    intercept: float
    inliers: NDArray[np.bool_]
    residual_px: float
    slope_stderr: float

    @property
    def n_inliers(self) -> int:
        return int(np.count_nonzero(self.inliers))


def fitted_line(x: FloatArray, y: FloatArray, slope: float, intercept: float,
                inliers: NDArray[np.bool_]) -> LineFit:
    """The LineFit of a line through the `inliers` of (x, y), with its residual statistics."""
    xi = x[inliers]
    residual = y[inliers] - (slope * xi + intercept)
    rms = float(np.sqrt(np.mean(residual**2)))
    dof = max(xi.size - 2, 1)
    spread = float(np.sum((xi - xi.mean()) ** 2))
    stderr = math.sqrt(float(residual @ residual) / dof / spread) if spread > 0 else math.inf
    return LineFit(slope, intercept, inliers, rms, stderr)


def least_squares_line(x: FloatArray, y: FloatArray) -> tuple[float, float]:
    """Ordinary least squares y = m·x + b; needs at least two distinct x."""
    xm, ym = float(x.sum()) / x.size, float(y.sum()) / y.size
    dx = x - xm
    sxx = float(dx @ dx)
    if sxx == 0.0:
        raise ValueError("a line fit needs points in at least two columns")
    slope = float(dx @ y) / sxx  # Σdx = 0, so Σdx·(y − ȳ) = Σdx·y
    return slope, ym - slope * xm


def _median(values: FloatArray) -> float:
    """The (upper) median, by partition: a fraction of np.median's cost on short arrays."""
    k = values.size // 2
    return float(np.partition(values, k)[k])


_CONSENSUS_TOLERANCE_PX = 2.0
_MAX_CANDIDATES = 24
_MAX_PROBES = 128  # points each candidate is checked against: a count needs no more


def _consensus_line(x: FloatArray, y: FloatArray) -> tuple[float, float]:
    """A starting line that any majority of the points pulls to, wherever the rest lie: of the
    lines through points half the width apart, the one with the most points within 2 px."""
    order = np.argsort(x, kind="stable")
    xs, ys = x[order], y[order]
    half = xs.size // 2
    count = min(_MAX_CANDIDATES, half)
    first = np.arange(count) * (half - 1) // max(count - 1, 1)  # distinct, as count ≤ half
    second = first + half
    run = xs[second] - xs[first]
    usable = run > 0
    if not np.any(usable):
        return least_squares_line(x, y)
    first, second, run = first[usable], second[usable], run[usable]
    slopes = (ys[second] - ys[first]) / run
    intercepts = ys[first] - slopes * xs[first]
    stride = max(xs.size // _MAX_PROBES, 1)
    px, py = xs[::stride], ys[::stride]
    residual = np.abs(py[None, :] - (slopes[:, None] * px[None, :] + intercepts[:, None]))
    best = int(np.argmax(np.count_nonzero(residual <= _CONSENSUS_TOLERANCE_PX, axis=1)))
    return float(slopes[best]), float(intercepts[best])


def robust_line(x: FloatArray, y: FloatArray, clip_sigmas: float = 3.0,
                max_iterations: int = 8) -> LineFit:
    """Iteratively clipped least squares: start from the consensus line, then refit on the
    points within `clip_sigmas` robust standard deviations of the line until the inlier set
    settles. The robust σ is 1.4826 × the median absolute residual (about the line itself,
    which the previous fit has already centred)."""
    if x.size < 3:
        raise ValueError(f"a robust line fit needs at least 3 points, got {x.size}")
    slope, intercept = _consensus_line(x, y)
    inliers = np.ones(x.size, dtype=bool)
    for _ in range(max_iterations):
        distance = np.abs(y - (slope * x + intercept))
        scale = max(_MAD_TO_SIGMA * _median(distance), _MIN_SCALE_PX)
        updated = distance <= clip_sigmas * scale
        if np.count_nonzero(updated) < 3:
            break
        slope, intercept = least_squares_line(x[updated], y[updated])
        if np.array_equal(updated, inliers):
            break
        inliers = updated
    return fitted_line(x, y, slope, intercept, inliers)


@dataclass(frozen=True)
class SurfaceFit:
    """One frame's free surface.

    `slope` is dz/ds, `theta_rad` = atan(slope), `eta_m` = slope·L/2 (m) at s = +L/2 with the
    sign of docs/architecture.md. `image_slope` (rows per column) and `intercept_px` (row at ROI
    column 0) give the fitted line in ROI pixels; `level_m`, when the pixel size is known, is
    the surface height at the ROI's centre column above the ROI's bottom edge (m).
    `residual_px` is the inliers' rms distance from the line, `eta_stderr_m` the standard error
    of η that this scatter implies (m), `points_used` the inliers,
    `points_found` the edge candidates, `coverage` the share of sampled columns with an edge.
    `ok` is False whenever the fit is not to be trusted, and `reason` says why.
    """

    ok: bool
    reason: str | None
    method: str
    eta_m: float = math.nan
    slope: float = math.nan
    theta_rad: float = math.nan
    image_slope: float = math.nan
    intercept_px: float = math.nan
    level_m: float | None = None
    residual_px: float = math.nan
    eta_stderr_m: float = math.nan
    points_used: int = 0
    points_found: int = 0
    coverage: float = 0.0

    def as_dict(self) -> dict[str, object]:
        """JSON-ready fields (NaN, which JSON lacks, becomes None)."""
        return {k: (None if isinstance(v, float) and math.isnan(v) else v)
                for k, v in asdict(self).items()}


def rejected(method: str, reason: str, **measured: Any) -> SurfaceFit:
    """A fit that must not be used, with the reason and whatever was measured on the way."""
    return SurfaceFit(ok=False, reason=reason, method=method, **measured)
