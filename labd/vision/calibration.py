"""Camera calibration by Zhang's planar checkerboard method, and the file the extractor loads.

`calibrate_camera` finds the inner corners of a checkerboard in every view with OpenCV's
sector-based detector (`findChessboardCornersSB`, sub-pixel accurate by itself), then solves for
the intrinsics and the distortion k1, k2, p1, p2 with k3 held at zero (`calibrateCamera`,
`CALIB_FIX_K3`): with the few views a lab takes, k3 only fits noise. The reference view (the
board held in the flask's mid-plane, where the surface is seen) gives the object-plane pixel size.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator

SCHEMA = "labd.camera-calibration/1"
DEFAULT_MIN_VIEWS = 5


class CalibrationError(ValueError):
    """The views cannot support a calibration (too few usable, or inconsistent)."""


class CameraCalibration(BaseModel):
    """Intrinsics and distortion of one camera, plus the scale of the surface plane.

    `image_size` is (width, height) px; `camera_matrix` the 3×3 K (px); `dist_coeffs` OpenCV's
    (k1, k2, p1, p2, k3); `rms_px` the reprojection rms; `pixel_size_m` the object-plane size of
    one pixel in the reference view (m/px); `square_m` the board's square (m).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)

    schema_: Literal["labd.camera-calibration/1"] = Field(default=SCHEMA, alias="schema")
    image_size: tuple[int, int]
    camera_matrix: tuple[tuple[float, float, float], ...]
    dist_coeffs: tuple[float, ...]
    rms_px: float = Field(ge=0)
    board: tuple[int, int]
    square_m: float = Field(gt=0)
    pixel_size_m: float = Field(gt=0)
    views_used: int = Field(ge=1)
    views_total: int = Field(ge=1)
    reference_view: int = Field(ge=0)

    @field_validator("camera_matrix")
    @classmethod
    def _is_3x3_intrinsic(cls, k: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
        arr = np.asarray(k, dtype=float)
        if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
            raise ValueError("camera_matrix must be a finite 3×3 matrix")
        if arr[0, 0] <= 0 or arr[1, 1] <= 0 or arr[2, 2] != 1:
            raise ValueError("camera_matrix needs fx > 0, fy > 0 and K[2][2] = 1")
        return k

    @field_validator("dist_coeffs")
    @classmethod
    def _five_coefficients(cls, d: tuple[float, ...]) -> tuple[float, ...]:
        if len(d) != 5 or not all(np.isfinite(d)):
            raise ValueError("dist_coeffs must be five finite numbers (k1, k2, p1, p2, k3)")
        return d

    @property
    def matrix(self) -> NDArray[np.float64]:
        return np.asarray(self.camera_matrix, dtype=np.float64)

    @property
    def distortion(self) -> NDArray[np.float64]:
        return np.asarray(self.dist_coeffs, dtype=np.float64)

    @property
    def aspect(self) -> float:
        """fx/fy: converts a row/column slope of undistorted pixels into a metric slope."""
        k = self.matrix
        return float(k[0, 0] / k[1, 1])

    def undistort_points(self, x: NDArray[np.float64],
                         y: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Map distorted sensor pixel coordinates to where an ideal pinhole camera with the
        same K would have imaged them (px)."""
        points = np.column_stack([x, y]).reshape(-1, 1, 2).astype(np.float64)
        ideal = cv2.undistortPoints(points, self.matrix, self.distortion, P=self.matrix)
        return ideal[:, 0, 0].astype(np.float64), ideal[:, 0, 1].astype(np.float64)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.model_dump_json(by_alias=True, indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> CameraCalibration:
        return cls.model_validate(json.loads(Path(path).read_text()))


def board_points(board: tuple[int, int], square_m: float) -> NDArray[np.float32]:
    """The board's inner corners in its own plane (m), in OpenCV's row-major corner order."""
    cols, rows = board
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return np.column_stack([grid, np.zeros(len(grid))]).astype(np.float32)


def find_corners(image: NDArray[np.uint8], board: tuple[int, int]) -> NDArray[np.float32] | None:
    """The board's inner corners (N×1×2, px), or None when the whole board is not found."""
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    found, corners = cv2.findChessboardCornersSB(image, board, flags=flags)
    return corners.astype(np.float32) if found else None


def _validate_views(images: Sequence[NDArray[np.uint8]]) -> tuple[int, int]:
    if not images:
        raise CalibrationError("no images given")
    shapes = {img.shape for img in images}
    for i, img in enumerate(images):
        if img.dtype != np.uint8 or img.ndim != 2:
            raise CalibrationError(f"view {i}: expected Mono8 (2-D uint8), got {img.dtype} "
                                   f"with shape {img.shape}")
    if len(shapes) != 1:
        raise CalibrationError(f"all views must have the same size, got {sorted(shapes)}")
    height, width = images[0].shape
    return width, height


def _mean_square_px(corners: NDArray[np.float32], board: tuple[int, int]) -> float:
    """Mean distance between neighbouring corners (px) along the board's rows and columns."""
    grid = corners.reshape(board[1], board[0], 2).astype(np.float64)
    along = np.linalg.norm(np.diff(grid, axis=1), axis=2)
    across = np.linalg.norm(np.diff(grid, axis=0), axis=2)
    return float(np.mean(np.concatenate([along.ravel(), across.ravel()])))


def calibrate_camera(images: Sequence[NDArray[np.uint8]], board: tuple[int, int],
                     square_m: float, min_views: int = DEFAULT_MIN_VIEWS,
                     reference_view: int = 0) -> CameraCalibration:
    """Calibrate from checkerboard views (Mono8). `board` is the count of inner corners
    (columns, rows), `square_m` the square size (m). Refuses fewer than `min_views` views in
    which the whole board was found, and a reference view without the board."""
    if board[0] < 2 or board[1] < 2:
        raise CalibrationError(f"board must have ≥ 2 inner corners each way, got {board}")
    if square_m <= 0:
        raise CalibrationError(f"square size must be > 0, got {square_m} m")
    if min_views < 3:
        raise CalibrationError(f"min_views must be ≥ 3 (Zhang's method), got {min_views}")
    width, height = _validate_views(images)
    if not 0 <= reference_view < len(images):
        raise CalibrationError(f"reference_view {reference_view} is not one of the "
                               f"{len(images)} views")
    detections = [find_corners(img, board) for img in images]
    usable = [c for c in detections if c is not None]
    if len(usable) < min_views:
        raise CalibrationError(f"only {len(usable)} of {len(images)} views show the whole "
                               f"{board[0]}x{board[1]} board; need min_views = {min_views}")
    reference = detections[reference_view]
    if reference is None:
        raise CalibrationError(f"the reference view {reference_view} does not show the board")

    objects = [board_points(board, square_m)] * len(usable)
    flags = cv2.CALIB_FIX_K3
    rms, matrix, dist, _, _ = cv2.calibrateCamera(objects, usable, (width, height), None, None,
                                                  flags=flags)
    dist = np.asarray(dist, dtype=float).ravel()[:5]
    ideal = cv2.undistortPoints(reference.astype(np.float64), matrix, dist, P=matrix)
    pixel_size = square_m / _mean_square_px(ideal.astype(np.float32), board)
    return CameraCalibration(
        image_size=(width, height),
        camera_matrix=tuple(tuple(float(v) for v in row) for row in matrix),
        dist_coeffs=tuple(float(v) for v in dist),
        rms_px=float(rms), board=board, square_m=square_m, pixel_size_m=pixel_size,
        views_used=len(usable), views_total=len(images), reference_view=reference_view,
    )
