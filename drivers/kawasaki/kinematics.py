"""A simple 6-axis arm for the emulator: closed-form forward and inverse kinematics.

The model is an anthropomorphic arm with a spherical wrist, sized like the MC004N (reach about
0.5 m). It is not the MC004N's real geometry; what matters is that IK and FK are exact inverses,
so a Cartesian recipe turned into joints and back lands where it started (to rounding, and to
1e-6 rad of orientation where O, A, T degenerate at A = 0° or 180°, see `pose.matrix_to_zyz`).

    J1 rotates about the base z axis; J2 (shoulder) and J3 (elbow) tilt the arm in its vertical
    plane, measured from the vertical; J4, J5, J6 are a Z-Y-Z wrist.
    wrist centre  = Rz(j1)·[a2·sin j2 + a3·sin(j2+j3), 0, d1 + a2·cos j2 + a3·cos(j2+j3)]
    orientation   = Rz(j1)·Ry(j2+j3)·Rz(j4)·Ry(j5)·Rz(j6)
    tool point    = wrist centre + d6·(orientation · ẑ)

Lengths in m, angles in rad.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drivers.kawasaki.faults import KinematicsError
from drivers.kawasaki.pose import Pose, matrix_to_zyz, rot_y, rot_z, wrap_angle, zyz_to_matrix

Joints = tuple[float, float, float, float, float, float]

# J1 0°, shoulder 20°, elbow 90°, J5 70°: tool pointing straight down, away from singularities
HOME_JOINTS: Joints = (0.0, math.radians(20), math.radians(90), 0.0, math.radians(70), 0.0)


@dataclass(frozen=True)
class ArmGeometry:
    d1: float = 0.20  # base to shoulder height (m)
    a2: float = 0.26  # upper arm (m)
    a3: float = 0.26  # forearm to wrist centre (m)
    d6: float = 0.08  # wrist centre to tool point (m)
    singular_margin: float = 1e-3  # refuse |sin j5| or |sin j3| below this


class Arm:
    """Forward and inverse kinematics of `ArmGeometry`."""

    def __init__(self, geometry: ArmGeometry = ArmGeometry()) -> None:
        self.g = geometry

    def forward(self, joints: Sequence[float]) -> Pose:
        j1, j2, j3, j4, j5, j6 = _six(joints)
        g = self.g
        radial = g.a2 * math.sin(j2) + g.a3 * math.sin(j2 + j3)
        height = g.d1 + g.a2 * math.cos(j2) + g.a3 * math.cos(j2 + j3)
        wrist = np.array([radial * math.cos(j1), radial * math.sin(j1), height])
        rotation = rot_z(j1) @ rot_y(j2 + j3) @ zyz_to_matrix(j4, j5, j6)
        tool = wrist + g.d6 * rotation[:, 2]
        o, a, t = matrix_to_zyz(rotation)
        return Pose(float(tool[0]), float(tool[1]), float(tool[2]), o, a, t)

    def inverse(self, pose: Pose, near: Sequence[float] = HOME_JOINTS) -> Joints:
        """Joint angles reaching `pose`, choosing the branch closest to `near` (rad)."""
        g = self.g
        previous = _six(near)
        rotation = pose.rotation()
        wrist = pose.position - g.d6 * rotation[:, 2]
        radial = math.hypot(wrist[0], wrist[1])
        height = wrist[2] - g.d1
        if radial < g.singular_margin:
            raise KinematicsError(f"pose {pose} puts the wrist on the J1 axis (singular)")
        j1 = _closest(math.atan2(wrist[1], wrist[0]), previous[0])
        cos_elbow = (radial**2 + height**2 - g.a2**2 - g.a3**2) / (2 * g.a2 * g.a3)
        if abs(cos_elbow) > 1 - g.singular_margin:
            raise KinematicsError(
                f"pose {pose} is out of reach: wrist at {math.hypot(radial, height):.3f} m from"
                f" the shoulder, the arm reaches {g.a2 + g.a3:.3f} m")
        elbow = math.acos(cos_elbow)
        j3 = elbow if abs(elbow - previous[2]) <= abs(-elbow - previous[2]) else -elbow
        j2 = math.atan2(radial, height) - math.atan2(g.a3 * math.sin(j3),
                                                     g.a2 + g.a3 * math.cos(j3))
        wrist_rotation = (rot_z(j1) @ rot_y(j2 + j3)).T @ rotation
        j4, j5, j6 = matrix_to_zyz(wrist_rotation, first_hint=previous[3])
        if abs(math.sin(j5)) < g.singular_margin:
            raise KinematicsError(f"pose {pose} is at the wrist singularity (J5 = 0)")
        # the flipped wrist (j4 + π, −j5, j6 + π) is the same orientation: take the nearer one
        flipped = (wrap_angle(j4 + math.pi), -j5, wrap_angle(j6 + math.pi))
        candidates = [(j4, j5, j6), flipped]
        best = min(candidates, key=lambda w: sum(
            abs(_closest(w[i], previous[3 + i]) - previous[3 + i]) for i in range(3)))
        j4, j5, j6 = (_closest(best[i], previous[3 + i]) for i in range(3))
        return (j1, _closest(j2, previous[1]), j3, j4, j5, j6)


def _six(values: Sequence[float]) -> Joints:
    if len(values) < 6:
        raise ValueError(f"need 6 joint angles, got {len(values)}")
    j = tuple(float(v) for v in values[:6])
    return j  # type: ignore[return-value]


def _closest(angle: float, reference: float) -> float:
    """angle + 2πk nearest to `reference` (keeps joints continuous across ±π)."""
    return reference + wrap_angle(angle - reference)
