"""Cartesian poses and Kawasaki XYZOAT conversion.

Inside Python a `Pose` is SI: x, y, z in m and o, a, t in rad. O, A, T are Kawasaki's Euler
angles, a Z-Y-Z rotation: R = Rz(o)·Ry(a)·Rz(t). XYZOAT in mm and degrees exists only at the
driver boundary (the AS command channel); KRNX itself takes mm and rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

MM_PER_M = 1000.0


@dataclass(frozen=True, slots=True)
class Pose:
    """Tool pose in the robot base frame: position (m) and Z-Y-Z Euler angles O, A, T (rad)."""

    x: float
    y: float
    z: float
    o: float = 0.0
    a: float = 0.0
    t: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x", "y", "z", "o", "a", "t"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"Pose.{name} must be finite, got {getattr(self, name)!r}")

    @property
    def position(self) -> FloatArray:
        """(x, y, z) in m."""
        return np.array([self.x, self.y, self.z])

    @property
    def angles(self) -> FloatArray:
        """(o, a, t) in rad."""
        return np.array([self.o, self.a, self.t])

    def translated(self, offset: ArrayLike) -> Pose:
        """The same orientation, moved by `offset` (m, base frame)."""
        dx, dy, dz = (float(v) for v in np.asarray(offset, dtype=float).reshape(3))
        return Pose(self.x + dx, self.y + dy, self.z + dz, self.o, self.a, self.t)

    def distance_to(self, other: Pose) -> float:
        """Euclidean distance between the two positions (m)."""
        return float(np.linalg.norm(self.position - other.position))

    def rotation(self) -> FloatArray:
        """The 3×3 rotation matrix of O, A, T."""
        return zyz_to_matrix(self.o, self.a, self.t)

    def orientation_error(self, other: Pose) -> float:
        """Angle of the rotation between the two orientations (rad)."""
        relative = self.rotation().T @ other.rotation()
        cos = np.clip((np.trace(relative) - 1.0) / 2.0, -1.0, 1.0)
        return float(math.acos(cos))

    # --- the driver boundary -------------------------------------------------------------

    def to_xyzoat_mm_deg(self) -> tuple[float, float, float, float, float, float]:
        """XYZOAT as AS prints it: mm and degrees."""
        return (self.x * MM_PER_M, self.y * MM_PER_M, self.z * MM_PER_M,
                math.degrees(self.o), math.degrees(self.a), math.degrees(self.t))

    @classmethod
    def from_xyzoat_mm_deg(cls, values: ArrayLike) -> Pose:
        x, y, z, o, a, t = _six(values, "XYZOAT (mm, deg)")
        return cls(x / MM_PER_M, y / MM_PER_M, z / MM_PER_M,
                   math.radians(o), math.radians(a), math.radians(t))

    def to_krnx(self) -> tuple[float, float, float, float, float, float]:
        """XYZOAT as KRNX takes it: mm and rad."""
        return (self.x * MM_PER_M, self.y * MM_PER_M, self.z * MM_PER_M, self.o, self.a, self.t)

    @classmethod
    def from_krnx(cls, values: ArrayLike) -> Pose:
        x, y, z, o, a, t = _six(values, "KRNX XYZOAT (mm, rad)")
        return cls(x / MM_PER_M, y / MM_PER_M, z / MM_PER_M, o, a, t)

    @classmethod
    def from_matrix(cls, position: ArrayLike, rotation: ArrayLike) -> Pose:
        """From a position (m) and a 3×3 rotation matrix."""
        x, y, z = (float(v) for v in np.asarray(position, dtype=float).reshape(3))
        o, a, t = matrix_to_zyz(np.asarray(rotation, dtype=float))
        return cls(x, y, z, o, a, t)


def _six(values: ArrayLike, what: str) -> list[float]:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.size < 6:
        raise ValueError(f"{what} needs 6 values, got {arr.size}")
    return [float(v) for v in arr[:6]]


def rot_z(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def zyz_to_matrix(first: float, second: float, third: float) -> FloatArray:
    """Rz(first)·Ry(second)·Rz(third)."""
    return rot_z(first) @ rot_y(second) @ rot_z(third)


def matrix_to_zyz(rotation: FloatArray, first_hint: float = 0.0) -> tuple[float, float, float]:
    """Z-Y-Z angles (first, second ∈ [0, π], third) of a rotation matrix.

    At the singularity (second ≈ 0 or π) only first ± third is defined; `first_hint` is kept.
    """
    r = rotation
    sin_second = math.hypot(r[0, 2], r[1, 2])
    second = math.atan2(sin_second, r[2, 2])
    if sin_second < 1e-6:  # also catches a float32 π (KRNX data), where sin ≈ 9e-8
        first = first_hint
        if r[2, 2] > 0:  # R = Rz(first + third)
            third = math.atan2(r[1, 0], r[0, 0]) - first
        else:  # R = Rz(first)·Ry(π)·Rz(third): r10 = sin(third − first), r11 = cos(third − first)
            third = first + math.atan2(r[1, 0], r[1, 1])
        return first, second, wrap_angle(third)
    first = math.atan2(r[1, 2], r[0, 2])
    third = math.atan2(r[2, 1], -r[2, 0])
    return first, second, third


def wrap_angle(angle: float) -> float:
    """The angle in (−π, π]."""
    return math.atan2(math.sin(angle), math.cos(angle))
