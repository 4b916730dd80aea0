"""From a recipe and a start pose to joint compensations, before the trial starts.

The stream layer does not trust the recipe: `check_recipe` re-checks it against `Limits` with its
own code (not `plans.recipe`'s), so a bug in one check is caught by the other. Then every sample's
Cartesian target, start + s·axis with the start orientation, goes through the controller's IK
(`krnx_XyzoatToJoint`, the emulator's kinematics in simulation), each seeded with the previous
solution so the arm stays on one branch, and a sample of them is checked back through FK. The path
goes to the interface whole (`path_to_joints`), so an implementation that can solve it in a few
exchanges does; libkrnx's makes one call per sample.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from drivers.kawasaki.faults import KinematicsError, RecipeRejectedError
from drivers.kawasaki.krnx import KrnxApi, PathIkError
from drivers.kawasaki.pose import Pose
from plans.recipe import Limits, Recipe

FloatArray = NDArray[np.float64]
FK_CHECK_EVERY = 25  # samples between FK round-trip checks (0.1 s at 4 ms)
FK_TOLERANCE = 1e-4  # m between a target and FK(IK(target))


@dataclass(frozen=True)
class StreamPlan:
    """Everything the streamer sends, precomputed. Joints in rad, positions in m."""

    dt: float
    start_pose: Pose
    axis: FloatArray  # unit vector, base frame
    s: FloatArray  # (N,) m along the axis
    positions: FloatArray  # (N, 3) Cartesian targets
    base_joints: FloatArray  # (6,) joints at the RTC start
    joints: FloatArray  # (N, 6) absolute joint targets
    comps: FloatArray  # (N, 6) joint offsets from base_joints, what RTC takes

    @property
    def n_samples(self) -> int:
        return len(self.s)

    def target_pose(self, index: int) -> Pose:
        return self.start_pose.translated(self.positions[index] - self.start_pose.position)


def unit_axis(axis: Sequence[float]) -> FloatArray:
    """The motion axis as a unit vector; refuses a zero, non-finite or non-unit vector."""
    vector = np.asarray(axis, dtype=float).reshape(-1)
    if vector.shape != (3,) or not np.all(np.isfinite(vector)):
        raise ValueError(f"axis = {list(vector)} must be 3 finite numbers")
    norm = float(np.linalg.norm(vector))
    if abs(norm - 1.0) > 1e-6:
        raise ValueError(f"axis = {list(vector)} must be a unit vector (its norm is {norm:.6g})")
    return vector


def check_recipe(recipe: Recipe, limits: Limits) -> None:
    """The stream layer's own check of a recipe; raises RecipeRejectedError naming the limit."""
    s, v, a = (np.asarray(x, dtype=float) for x in (recipe.s, recipe.v, recipe.a))
    n, dt = len(s), recipe.dt

    def reject(what: str) -> RecipeRejectedError:
        return RecipeRejectedError(f"recipe {recipe.name!r} refused by the stream layer: {what}")

    if not (len(v) == n == len(a) and 2 <= n <= limits.max_samples):
        raise reject(f"needs 2…{limits.max_samples} samples of s, v, a of equal length")
    if abs(dt - limits.dt) > 1e-9 * limits.dt:
        raise reject(f"dt = {dt} s is not the controller cycle {limits.dt} s")
    for name, values in (("s", s), ("v", v), ("a", a)):
        if not np.all(np.isfinite(values)):
            raise reject(f"{name}[{int(np.flatnonzero(~np.isfinite(values))[0])}] is not finite")
    rest = max(limits.rest_tolerance, 1e-12)
    ends = {"s[0]": s[0], "v[0]": v[0], "a[0]": a[0], f"v[{n - 1}]": v[-1], f"a[{n - 1}]": a[-1]}
    for name, value in ends.items():
        if abs(value) > rest:
            raise reject(f"{name} = {value:.6g} is not at rest (|·| ≤ {rest:g})")
    jerk = np.diff(a) / dt
    position_error = s - np.concatenate([[0.0], np.cumsum(0.5 * dt * (v[1:] + v[:-1]))])
    velocity_error = v - np.concatenate([[0.0], np.cumsum(0.5 * dt * (a[1:] + a[:-1]))])
    bounds = (
        ("a", a, limits.a_max, "a_max", "m/s²", 0),
        ("v", v, limits.v_max, "v_max", "m/s", 0),
        ("jerk", jerk, limits.j_max, "j_max", "m/s³", 1),
        ("s", s, limits.workspace_length, "workspace_length", "m", 0),
        ("s − ∫v", position_error, limits.position_tolerance, "position_tolerance", "m", 0),
        ("v − ∫a", velocity_error, limits.velocity_tolerance, "velocity_tolerance", "m/s", 0),
    )
    for name, values, bound, limit_name, unit, offset in bounds:
        over = np.flatnonzero(np.abs(values) > bound * (1 + 1e-9))
        if over.size:
            i = int(over[0])
            raise reject(f"{name}[{i + offset}] = {values[i]:.6g} {unit} exceeds"
                         f" {limit_name} = {bound:g} {unit}")


def plan_stream(krnx: KrnxApi, recipe: Recipe, start_pose: Pose, axis: Sequence[float],
                base_joints: Sequence[float], *, robot: int = 0) -> StreamPlan:
    """Cartesian targets and their joint solutions through the controller's IK (blocking)."""
    direction = unit_axis(axis)
    s = np.asarray(recipe.s, dtype=float)
    positions = start_pose.position + s[:, None] * direction
    base = np.asarray(base_joints, dtype=float)
    targets = [Pose(*position, start_pose.o, start_pose.a, start_pose.t) for position in positions]
    try:
        joints = np.asarray(krnx.path_to_joints(robot, [t.to_krnx() for t in targets], base),
                            dtype=float).reshape(len(s), len(base))
    except PathIkError as exc:
        k = exc.index
        raise KinematicsError(f"sample {k} (s = {s[k]:.4f} m, target {targets[k]}) has no IK"
                              f" solution: {exc}") from None
    checked = sorted({*range(0, len(s), FK_CHECK_EVERY), len(s) - 1})
    reached = krnx.joints_to_xyzoat(robot, joints[checked].tolist())
    for k, xyzoat in zip(checked, reached, strict=True):
        miss = Pose.from_krnx(xyzoat).distance_to(targets[k])
        if miss > FK_TOLERANCE:
            raise KinematicsError(
                f"sample {k}: FK(IK(target)) is {miss * 1e3:.3f} mm from the target"
                f" (tolerance {FK_TOLERANCE * 1e3:g} mm)")
    return StreamPlan(dt=recipe.dt, start_pose=start_pose, axis=direction, s=s,
                      positions=positions, base_joints=base, joints=joints,
                      comps=joints - base)
