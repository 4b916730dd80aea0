"""Where a trial's stream runs: behind one small protocol, so `Robot` never asks which.

    Streaming.plan(...)         the IK of a recipe next to the KRNX connection (plan_stream)
    Streaming.new_stream()      forget a stop asked for an earlier stream (a trial starts)
    Streaming.stream(plan, …)   run a `Streamer` over it, blocking; feedback through a callback
    Streaming.stop_stream()     ask the stream to stop at its next cycle (at its first, if it
                                has not started yet: an abort is never lost)

Two implementations: `InThreadStreaming` over any `KrnxApi`, in the calling thread, and
`rt_process.ProcessKrnx`, which is a `KrnxApi` and a `Streaming` at once and runs both in its
child process. `streaming_for(krnx)` picks the one that fits.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Any, Protocol, runtime_checkable

from drivers.kawasaki.krnx import KrnxApi
from drivers.kawasaki.planning import StreamPlan, plan_stream
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.streamer import Feedback, Streamer, StreamResult
from plans.recipe import Recipe


@runtime_checkable
class Streaming(Protocol):
    def plan(self, recipe: Recipe, start_pose: Pose, axis: Sequence[float],
             base_joints: Sequence[float], robot: int = 0) -> StreamPlan: ...

    def stream(self, plan: StreamPlan, on_feedback: Callable[[Feedback], None] | None = None,
               **streamer_options: Any) -> StreamResult: ...

    def new_stream(self) -> None: ...

    def stop_stream(self) -> None: ...


class InThreadStreaming:
    """The stream in the caller's thread (a dedicated one: `stream` blocks for the trial)."""

    def __init__(self, krnx: KrnxApi) -> None:
        self.krnx = krnx
        self._stop = threading.Event()

    def plan(self, recipe: Recipe, start_pose: Pose, axis: Sequence[float],
             base_joints: Sequence[float], robot: int = 0) -> StreamPlan:
        return plan_stream(self.krnx, recipe, start_pose, axis, base_joints, robot=robot)

    def stream(self, plan: StreamPlan, on_feedback: Callable[[Feedback], None] | None = None,
               **streamer_options: Any) -> StreamResult:
        return Streamer(self.krnx, plan, on_feedback=on_feedback, stop_event=self._stop,
                        **streamer_options).run()

    def new_stream(self) -> None:
        self._stop.clear()

    def stop_stream(self) -> None:
        self._stop.set()


def streaming_for(krnx: KrnxApi) -> Streaming:
    """`krnx` itself if it streams on its own (ProcessKrnx), else a stream in the caller's
    thread over it."""
    return krnx if isinstance(krnx, Streaming) else InThreadStreaming(krnx)
