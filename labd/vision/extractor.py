"""`SurfaceExtractor`: one camera frame in, the free surface's slope and η at the wall out.

The extractor is the only place that decides whether a fit may be trusted. Every frame goes
through the same gate whatever the method: exposure (dark, saturated), enough edge points,
enough of the width on the line (blocked), no second straight edge competing with it
(ambiguous, subpixel only), a small residual, a small standard error and a credible slope.
Anything else comes back with `ok = False` and the reason, never with a number that looks valid.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial

import numpy as np
from numpy.typing import NDArray

from labd.vision.calibration import CameraCalibration
from labd.vision.classic import classic_edge_points
from labd.vision.config import VisionConfig
from labd.vision.fit import (
    LineFit,
    SurfaceFit,
    fitted_line,
    least_squares_line,
    rejected,
    robust_line,
)
from labd.vision.frames import FrameError, crop
from labd.vision.quality import exposure_problem
from labd.vision.subpixel import EdgePoints, band_edges, coarse_line, coarse_points
from plans.models import EXAMPLE_TANK

MIN_ROI_SIZE = 16  # px each way: below this there is no line to fit
RIVAL_OFFSET_PX = 3.0  # coarse (whole-row) edges farther than this from the fit are off it
RIVAL_TOLERANCE_PX = 2.0  # whole-row edges of one straight line scatter less than this


class SurfaceExtractor:
    """Measures the free surface in Mono8 frames with the configured method.

    `tank_length` is L (m), for η = slope·L/2. A `calibration` (or `config.calibration_file`)
    undistorts the edge points; `flat_field` is an image of the backlight alone (the ROI, or the
    whole frame when the config has an ROI) whose shading is divided out of the edge profiles.
    The `subpixel` method tracks the previous frame's line; call `reset()` between unrelated
    frames or trials if you want every frame searched from scratch.
    """

    def __init__(self, config: VisionConfig | None = None,
                 tank_length: float = EXAMPLE_TANK.length, *,
                 calibration: CameraCalibration | None = None,
                 flat_field: NDArray[np.uint8] | NDArray[np.floating] | None = None) -> None:
        if not (math.isfinite(tank_length) and tank_length > 0):
            raise ValueError(f"tank_length must be a positive length in metres, got {tank_length}")
        self.config = config or VisionConfig()
        self.tank_length = tank_length
        if calibration is None and self.config.calibration_file is not None:
            calibration = CameraCalibration.load(self.config.calibration_file)
        self.calibration = calibration
        self._flat_gain = None if flat_field is None else self._gain_from_flat(flat_field)
        self._track: tuple[float, float] | None = None

    def reset(self) -> None:
        """Forget the tracked line; the next frame is searched over its full height."""
        self._track = None

    # -- the measurement ------------------------------------------------------------------

    def extract(self, frame: NDArray[np.uint8]) -> SurfaceFit:
        """The surface in `frame` (2-D uint8). Raises FrameError for a frame it cannot take;
        returns `ok = False` with a reason for a frame without a trustworthy surface."""
        roi = crop(frame, self.config.roi)
        height, width = roi.shape
        margin = self.config.column_margin_px
        if height < MIN_ROI_SIZE or width - 2 * margin < MIN_ROI_SIZE:
            raise FrameError(f"roi of {width}×{height} px (column_margin_px = {margin}) is too "
                             f"small: need at least {MIN_ROI_SIZE} px each way")
        if self._flat_gain is not None and self._flat_gain.shape != roi.shape:
            raise FrameError(f"flat field is {self._flat_gain.shape[::-1]} px but the roi is "
                             f"{width}×{height}")
        method = self.config.method
        if problem := exposure_problem(roi, self.config.quality):
            self._track = None
            return rejected(method, problem)
        if method == "classic":
            x, y, columns = classic_edge_points(roi[:, margin:width - margin])
            x += margin
            covered = np.unique(x).size
            rival = None
        else:
            points, coarse = self._subpixel_points(roi, margin)
            x, y, columns = points.x, points.y, points.columns_sampled
            covered = x.size
            rival = partial(self._rival_coverage, roi, coarse)
        fit, raw_line = self._judge(x, y, columns, covered, roi.shape, rival)
        if method == "subpixel":
            self._track = raw_line if fit.ok else None
        return fit

    def _subpixel_points(self, roi: NDArray[np.uint8],
                         margin: int) -> tuple[EdgePoints, EdgePoints | None]:
        """Fine edge points, from the tracked line or a fresh coarse search, and the coarse
        points when the search was run."""
        tuning = self.config.subpixel
        if tuning.track and self._track is not None:
            tracked = band_edges(roi, self._track, tuning, margin, self._flat_gain)
            if tracked.x.size >= self.config.quality.min_coverage * tracked.columns_sampled:
                return tracked, None
        coarse = coarse_points(roi, tuning, margin)
        line = coarse_line(coarse, tuning)
        if line is None:
            sampled = max((roi.shape[1] - 2 * margin) // tuning.column_step, 1)
            return EdgePoints(np.empty(0), np.empty(0), columns_sampled=sampled), coarse
        return band_edges(roi, line, tuning, margin, self._flat_gain), coarse

    def _fit(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> LineFit:
        """The seed fits every point; the subpixel method clips outliers."""
        if self.config.method == "classic":
            slope, intercept = least_squares_line(x, y)
            return fitted_line(x, y, slope, intercept, np.ones(x.size, dtype=bool))
        return robust_line(x, y, self.config.subpixel.clip_sigmas)

    def _judge(self, x: NDArray[np.float64], y: NDArray[np.float64], columns: int,
               covered: int, shape: tuple[int, int],
               rival: Callable[[LineFit, float], float] | None
               ) -> tuple[SurfaceFit, tuple[float, float] | None]:
        """The fit and its verdict, plus the line in raw ROI pixels (what tracking follows).
        `rival(fit, coverage)`, if given, measures a competing straight edge."""
        method, limits = self.config.method, self.config.quality
        found = int(x.size)
        if found < limits.min_points or np.unique(x).size < 2:
            return rejected(method, f"too few points: {found} edge points, need "
                                    f"min_points = {limits.min_points}", points_found=found), None
        raw = self._fit(x, y)
        line = self._undistorted(raw, x, y) if self.calibration is not None else raw
        xi = x[raw.inliers]
        coverage = covered / max(columns, 1) if method == "classic" else raw.n_inliers / columns
        aspect = self.calibration.aspect if self.calibration is not None else 1.0
        slope = -self.config.axis_sign * aspect * line.slope
        slope_stderr = aspect * line.slope_stderr
        measured = dict(
            slope=slope, theta_rad=math.atan(slope), eta_m=slope * self.tank_length / 2,
            image_slope=line.slope, intercept_px=line.intercept, residual_px=line.residual_px,
            eta_stderr_m=slope_stderr * self.tank_length / 2,
            points_used=raw.n_inliers, points_found=found, coverage=coverage,
            level_m=self._level(line, shape),
        )
        span = (float(xi.max() - xi.min()) / shape[1]) if xi.size else 0.0
        if raw.n_inliers < limits.min_points:
            reason = (f"too few points: {raw.n_inliers} inliers, need "
                      f"min_points = {limits.min_points}")
        elif coverage < limits.min_coverage:
            reason = (f"blocked: a good edge in {coverage:.0%} of the columns, need "
                      f"min_coverage = {limits.min_coverage:.0%}")
        elif span < limits.min_span:
            reason = (f"blocked: the edge spans {span:.0%} of the width, need "
                      f"min_span = {limits.min_span:.0%}")
        elif rival is not None and (share := rival(raw, coverage)) > limits.max_rival_coverage:
            reason = (f"ambiguous: {share:.0%} of the columns agree on a second straight edge "
                      f"(an occluder?), limit max_rival_coverage = "
                      f"{limits.max_rival_coverage:.0%}")
        elif line.residual_px > limits.max_residual_px:
            reason = (f"residual too high: {line.residual_px:.2f} px rms, limit "
                      f"max_residual_px = {limits.max_residual_px}")
        elif slope_stderr > limits.max_slope_stderr:
            reason = (f"too uncertain: slope standard error {slope_stderr:.1e}, limit "
                      f"max_slope_stderr = {limits.max_slope_stderr:.1e}")
        elif abs(slope) > limits.max_abs_slope:
            reason = f"slope {slope:.3f} beyond max_abs_slope = {limits.max_abs_slope}"
        else:
            fit = SurfaceFit(ok=True, reason=None, method=method, **measured)
            return fit, (raw.slope, raw.intercept)
        return rejected(method, reason, **measured), None

    def _rival_coverage(self, roi: NDArray[np.uint8], coarse: EdgePoints | None, fit: LineFit,
                        coverage: float) -> float:
        """The share of columns whose strongest edge, searched over the full height, lies on
        one straight line away from the fit: an occluder's edge lines up, droplets and menisci
        scatter. Only looked for when the fit leaves room for such a rival; `coarse` is this
        frame's full-height search if one was already run."""
        if coverage >= 1.0 - self.config.quality.max_rival_coverage:
            return 0.0
        if coarse is None:
            coarse = coarse_points(roi, self.config.subpixel, self.config.column_margin_px)
        off = np.abs(coarse.y - (fit.slope * coarse.x + fit.intercept)) > RIVAL_OFFSET_PX
        if np.count_nonzero(off) < 3:
            return 0.0
        x, y = coarse.x[off], coarse.y[off]
        rival = robust_line(x, y, self.config.subpixel.clip_sigmas)
        on_rival = np.abs(y - (rival.slope * x + rival.intercept)) <= RIVAL_TOLERANCE_PX
        return np.count_nonzero(on_rival) / coarse.columns_sampled

    # -- geometry -------------------------------------------------------------------------

    def _undistorted(self, raw: LineFit, x: NDArray[np.float64],
                     y: NDArray[np.float64]) -> LineFit:
        """The line through the inliers after lens undistortion (ROI pixel coordinates)."""
        assert self.calibration is not None
        roi = self.config.roi
        dx = self.config.sensor_offset[0] + (roi.x if roi else 0)
        dy = self.config.sensor_offset[1] + (roi.y if roi else 0)
        ux, uy = self.calibration.undistort_points(x[raw.inliers] + dx, y[raw.inliers] + dy)
        ux, uy = ux - dx, uy - dy
        slope, intercept = least_squares_line(ux, uy)
        return fitted_line(ux, uy, slope, intercept, np.ones(ux.size, dtype=bool))

    def _level(self, line: LineFit, shape: tuple[int, int]) -> float | None:
        """Height of the surface at the ROI's centre column above the ROI's bottom edge (m)."""
        pixel = (self.calibration.pixel_size_m if self.calibration is not None
                 else self.config.pixel_size_m)
        if pixel is None:
            return None
        height, width = shape
        row = line.slope * (width - 1) / 2 + line.intercept
        return (height - 0.5 - row) * pixel

    def _gain_from_flat(self, flat: NDArray[np.uint8] | NDArray[np.floating]
                        ) -> NDArray[np.float32]:
        """Per-pixel gain that levels the backlight, mean(flat)/flat, over the measured region."""
        level = np.asarray(flat, dtype=np.float64)
        if level.ndim != 2:
            raise FrameError(f"flat field must be a 2-D image, got shape {level.shape}")
        roi = self.config.roi
        if roi is not None and level.shape != (roi.height, roi.width):
            if roi.y + roi.height > level.shape[0] or roi.x + roi.width > level.shape[1]:
                raise FrameError(f"the roi reaches outside the {level.shape[1]}×"
                                 f"{level.shape[0]} flat field")
            level = level[roi.y:roi.y + roi.height, roi.x:roi.x + roi.width]
        if not np.all(np.isfinite(level)) or np.any(level <= 0):
            raise FrameError("flat field must be positive and finite everywhere")
        return (level.mean() / level).astype(np.float32)
