"""Shared helpers of the Kawasaki tests: short rest-to-rest recipes and hand-made stream plans."""

from __future__ import annotations

import numpy as np

from drivers.kawasaki.kinematics import Arm
from drivers.kawasaki.planning import StreamPlan
from drivers.kawasaki.pose import Pose
from plans.recipe import Recipe

DT = 0.004


def cycloid(distance: float, duration: float, name: str = "cycloid") -> Recipe:
    """s = D·(τ − sin(2πτ)/2π), τ = t/T: rest to rest, a and v continuous."""
    t = np.arange(round(duration / DT) + 1) * DT
    w = 2 * np.pi / duration
    s = distance * (t / duration - np.sin(w * t) / (2 * np.pi))
    v = distance / duration * (1 - np.cos(w * t))
    a = distance / duration * w * np.sin(w * t)
    s[0] = v[0] = a[0] = v[-1] = a[-1] = 0.0
    return Recipe.from_arrays(name, s, v, a, dt=DT)


def joint_plan(base: np.ndarray, comps: np.ndarray, arm: Arm | None = None) -> StreamPlan:
    """A plan straight from joint offsets (to test the streamer without the IK)."""
    arm = arm or Arm()
    joints = base + comps
    poses = [arm.forward(j) for j in joints]
    positions = np.array([p.position for p in poses])
    start = arm.forward(base)
    s = np.linalg.norm(positions - start.position, axis=1)
    return StreamPlan(dt=DT, start_pose=start, axis=np.array([0.0, 1.0, 0.0]), s=s,
                      positions=positions, base_joints=base, joints=joints, comps=comps)


def start_pose_of(arm: Arm, joints: np.ndarray) -> Pose:
    return arm.forward(joints)
