"""What the scheduler needs of the arm: a small protocol, so that a fake can stand in for it.

`drivers.kawasaki.robot.Robot` (over the emulator or a real F60) is the implementation the daemon
uses; the run engine's unit tests use a fake that needs no controller. Positions and poses are in
the robot base frame (SI units inside `Pose`).
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Protocol, Self

from drivers.kawasaki.planning import StreamPlan
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.robot import RunResult
from drivers.kawasaki.streamer import Feedback
from plans.recipe import Recipe


class MotionRun(Protocol):
    """One streamed motion: iterate for each cycle's feedback (or `wait()` for the end);
    `abort()` stops it at the next cycle; `result` is set once it ended."""

    result: RunResult | None

    def __aiter__(self) -> AsyncIterator[Feedback]: ...

    async def __aenter__(self) -> Self: ...

    async def __aexit__(self, *exc: object) -> None: ...

    def abort(self) -> None: ...

    async def wait(self) -> RunResult: ...


class StationRobot(Protocol):
    """The arm as the scheduler drives it. Failures raise `KawasakiError` (or a subclass)."""

    async def connect(self) -> None: ...

    async def close(self) -> None: ...

    async def reset(self) -> None:
        """Clear the controller's error state (after a fault, before resuming)."""
        ...

    async def pose(self) -> Pose:
        """The arm's current pose."""
        ...

    async def plan(self, recipe: Recipe, start_pose: Pose) -> StreamPlan:
        """Turn `recipe`, run from `start_pose`, into joint targets (the controller's IK)."""
        ...

    def run(self, recipe: Recipe, start_pose: Pose,
            plan: StreamPlan | None = None) -> MotionRun:
        """Stream `recipe` from `start_pose` (planning it first if `plan` is None)."""
        ...
