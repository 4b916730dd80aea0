"""The RT streamer: exactly one compensation sample per controller cycle, to absolute deadlines.

It runs in its own thread (`start()`), or in the caller's (`run()`), so neither the event loop nor
the camera can delay it. Each cycle:

 1. sleep until shortly before the deadline, then spin to it (time.monotonic_ns);
 2. read the error code, the RTC switch, the FIFO length and the motion data; a dropped switch,
    an error code or a failed call (link loss) ends the stream in this cycle;
 3. send the next sample, one and only one, as Kawasaki's ROS driver does: the controller takes
    one per cycle, so sending more could double the rate or overflow its FIFO;
 4. before the sample is primed, check its joint and Cartesian step against the per-cycle
    limits: a violation ends the stream and that sample is never sent;
 5. record the send time, and hand `on_feedback` what was sent (index, seq, target pose) with
    what the controller reported.

`krnx_GetRtcBufferLength` is not a count: libkrnx copies it from the last cyclic packet, and a
controller that does not report it returns 0. So, as in Kawasaki's ROS driver, the length is
"unknown" until it has once read above 0; after that a length only nudges the next deadline by a
fraction of a cycle (later when the FIFO holds more than the configured depth, earlier when it
runs low), which absorbs the drift between the two clocks and refills the FIFO after a stall. A
late cycle skips the slots it missed (counted as misses) and never makes up for them by bursting.

Sequence numbers are 16-bit and wrap (65535 → 0). After the last sample the streamer waits for the
FIFO to drain (at least `depth` cycles, and until a known length reads 0), then reports
`completed`. On any fault it stops sending at once: the controller holds the last compensation it
received, and the caller holds the program.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol

import numpy as np
import structlog
from numpy.typing import NDArray

from drivers.kawasaki.faults import (
    ControllerFaultError,
    KrnxError,
    LinkLostError,
    RtcSwitchOffError,
    StepLimitError,
    StreamFault,
    StreamStoppedError,
)
from drivers.kawasaki.krnx import CompDataRejectedError, KrnxApi, MotionData
from drivers.kawasaki.krnx_codes import is_link_error
from drivers.kawasaki.planning import StreamPlan
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.timing import TimingStats

SEQ_MASK = 0xFFFF
NUDGE_FRACTION = 8  # a known FIFO length off target moves the next deadline by period / 8


class _StopFlag(Protocol):
    """threading.Event or multiprocessing.Event."""

    def is_set(self) -> bool: ...

    def set(self) -> None: ...

log = structlog.get_logger(__name__)


@dataclass(frozen=True)
class StepLimits:
    """Largest change between consecutive setpoints, per cycle."""

    joint: float = 0.02  # rad on any joint (5 rad/s at 4 ms)
    cartesian: float = 0.010  # m of tool position (2.5 m/s at 4 ms)

    def __post_init__(self) -> None:
        if not (self.joint > 0 and self.cartesian > 0):
            raise ValueError("StepLimits.joint and .cartesian must be > 0")


@dataclass(frozen=True, slots=True)
class Feedback:
    """One cycle as the streamer saw it: what it sent in this cycle and what the controller said.

    `index`, `seq` and `target` describe the one sample sent in this cycle (None when none was:
    while the FIFO drains after the last one)."""

    t_ns: int  # monotonic time the cycle started
    sent: int  # samples sent so far (index of the next one)
    seq: int  # seq of the last sample sent (-1 before the first)
    buffer_length: int  # as the controller last reported it; 0 = unknown
    rtc_switch: bool
    error_code: int
    actual_pose: Pose
    actual_joints: tuple[float, ...]
    index: int | None = None  # plan index of the sample sent in this cycle
    target: Pose | None = None  # its planned tool pose


class StreamStatus(StrEnum):
    COMPLETED = "completed"
    ABORTED = "aborted"


@dataclass
class StreamResult:
    status: StreamStatus
    fault: StreamFault | None
    samples_sent: int
    send_times_ns: NDArray[np.int64]  # monotonic time of each krnx_SendRtcCompData
    seqs: NDArray[np.int64]  # seq of each sent sample
    timing: TimingStats
    max_buffer_length: int = 0  # largest FIFO length the controller reported (0 = never known)

    @property
    def reason(self) -> str | None:
        return None if self.fault is None else str(self.fault)


@dataclass
class _Record:
    starts: list[int] = field(default_factory=list)
    deadlines: list[int] = field(default_factory=list)
    send_times: list[int] = field(default_factory=list)
    seqs: list[int] = field(default_factory=list)
    missed: int = 0
    max_length: int = 0


class Streamer:
    def __init__(self, krnx: KrnxApi, plan: StreamPlan, *, depth: int = 1,
                 step_limits: StepLimits = StepLimits(), robot: int = 0, first_seq: int = 0,
                 drain_cycles: int = 250, spin: float = 0.0003,
                 switch_interval: float | None = 0.0002, realtime_priority: int | None = 50,
                 on_feedback: Callable[[Feedback], None] | None = None,
                 stop_event: _StopFlag | None = None) -> None:
        if not 1 <= depth <= 100:
            raise ValueError(f"depth = {depth} must be in 1…100")
        if not 0 <= first_seq <= SEQ_MASK:
            raise ValueError(f"first_seq = {first_seq} must be a 16-bit number")
        self.krnx, self.plan, self.depth, self.limits = krnx, plan, depth, step_limits
        if drain_cycles < depth:
            raise ValueError(f"drain_cycles = {drain_cycles} must be at least depth = {depth}")
        self.robot, self.drain_cycles = robot, drain_cycles
        self.period_ns = round(plan.dt * 1e9)
        self.spin_ns = round(spin * 1e9)
        self.switch_interval = switch_interval
        if realtime_priority is not None and not 1 <= realtime_priority <= 99:
            raise ValueError(f"realtime_priority = {realtime_priority} must be in 1…99")
        self.realtime_priority = realtime_priority
        self.realtime = False  # whether SCHED_FIFO was granted to the streaming thread
        self.on_feedback = on_feedback
        self._seq = first_seq
        self._stop: _StopFlag = stop_event or threading.Event()
        self._thread: threading.Thread | None = None
        self._result: StreamResult | None = None
        self._record = _Record()
        self._length_known = False  # the controller has reported a FIFO length above 0

    # --- control -----------------------------------------------------------------------

    def start(self) -> None:
        """Stream in a dedicated thread; `join()` returns the result."""
        self._thread = threading.Thread(target=self._run_to_result, name="kawasaki-rt",
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Ask for a controlled stop at the next cycle (nothing more is sent)."""
        self._stop.set()

    def join(self, timeout: float | None = None) -> StreamResult | None:
        if self._thread is not None:
            self._thread.join(timeout)
        return self._result

    @property
    def send_times_ns(self) -> NDArray[np.int64]:
        """Send times so far (safe to read while streaming; a snapshot)."""
        return np.array(self._record.send_times[:], dtype=np.int64)

    def run(self) -> StreamResult:
        """Stream in the calling thread until done or faulted."""
        self._run_to_result()
        assert self._result is not None
        return self._result

    # --- the loop ----------------------------------------------------------------------

    def _run_to_result(self) -> None:
        previous_interval = sys.getswitchinterval()
        if self.switch_interval is not None:
            # A woken streamer waits for the GIL up to one switch interval (5 ms by default):
            # longer than a cycle. Shorten it for the duration of the stream.
            sys.setswitchinterval(self.switch_interval)
        fault: StreamFault | None = None
        previous_policy = self._enter_realtime()
        try:
            self._loop()
        except StreamFault as exc:
            fault = exc
        finally:
            sys.setswitchinterval(previous_interval)
            self._leave_realtime(previous_policy)
        r = self._record
        self._result = StreamResult(
            status=StreamStatus.COMPLETED if fault is None else StreamStatus.ABORTED,
            fault=fault, samples_sent=len(r.send_times),
            send_times_ns=np.array(r.send_times, dtype=np.int64),
            seqs=np.array(r.seqs, dtype=np.int64),
            timing=TimingStats.from_cycles(np.array(r.starts), np.array(r.deadlines), r.missed),
            max_buffer_length=r.max_length)

    def _enter_realtime(self) -> tuple[int, os.sched_param] | None:
        """SCHED_FIFO for this thread (Linux, CAP_SYS_NICE): the kernel then runs it the moment
        its sleep ends, ahead of every normal thread. Without the capability, carry on."""
        if self.realtime_priority is None or not hasattr(os, "sched_setscheduler"):
            return None
        previous = (os.sched_getscheduler(0), os.sched_getparam(0))
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.realtime_priority))
        except OSError as exc:
            log.warning("kawasaki.stream.no_realtime", error=str(exc),
                        hint="grant CAP_SYS_NICE (systemd: AmbientCapabilities=CAP_SYS_NICE)")
            return None
        self.realtime = True
        return previous

    @staticmethod
    def _leave_realtime(previous: tuple[int, os.sched_param] | None) -> None:
        if previous is not None:
            os.sched_setscheduler(0, *previous)

    def _loop(self) -> None:
        plan, r = self.plan, self._record
        n_samples = plan.n_samples
        next_index, idle_cycles = 0, 0
        deadline = time.monotonic_ns()
        while True:
            self._sleep_until(deadline)
            start = time.monotonic_ns()
            r.starts.append(start)
            r.deadlines.append(deadline)
            if self._stop.is_set():
                raise StreamStoppedError(f"stream stopped on request after {next_index} samples")
            length, motion = self._poll_controller(next_index)
            r.max_length = max(r.max_length, length)
            self._length_known = self._length_known or length > 0
            sent_now: int | None = None
            if next_index < n_samples:
                self._send(next_index)
                sent_now, next_index = next_index, next_index + 1
            else:
                idle_cycles += 1
                if idle_cycles >= self.depth and length == 0:
                    self._feedback(start, next_index, length, motion, None)
                    return
                if idle_cycles > self.drain_cycles:
                    raise ControllerFaultError(0, f"the controller kept {length} samples in its"
                                                  f" FIFO for {idle_cycles} cycles after the last"
                                                  " one was sent (stalled?)")
            self._feedback(start, next_index, length, motion, sent_now)
            deadline += self.period_ns + self.nudge_ns(length)
            behind = time.monotonic_ns() - deadline
            if behind > self.period_ns:  # whole slots passed: skip them, do not burst
                skipped = behind // self.period_ns
                r.missed += skipped
                deadline += skipped * self.period_ns

    def nudge_ns(self, length: int) -> int:
        """ns to move the next deadline by, for a FIFO length just read: later when the FIFO is
        fuller than the depth, earlier when it runs low; nothing while the length is unknown (no
        reading above 0 yet) or on target. The length is read after the controller's tick and
        before this cycle's sample lands, so on target it reads depth − 1 or depth."""
        if not self._length_known:
            return 0
        if length > self.depth:
            return self.period_ns // NUDGE_FRACTION
        if length < self.depth - 1:
            return -(self.period_ns // NUDGE_FRACTION)
        return 0

    def _sleep_until(self, deadline: int) -> None:
        remaining = deadline - time.monotonic_ns()
        if remaining > self.spin_ns:
            time.sleep((remaining - self.spin_ns) / 1e9)
        while time.monotonic_ns() < deadline:
            pass

    def _poll_controller(self, sent: int) -> tuple[int, MotionData]:
        robot, krnx = self.robot, self.krnx
        try:
            # Each getter reads the latest cyclic data, which may change between two calls. An
            # error drops the switch in the same cycle, so read the error first: a switch seen on
            # is then never newer than the error code read with it, and a switch seen off with no
            # error is read again for the error that dropped it.
            error = krnx.get_cur_error_info(robot)
            switch = krnx.get_rtc_switch(robot)
            if not switch and not error:
                error = krnx.get_cur_error_info(robot)
            length = krnx.get_rtc_buffer_length(robot)
            motion = krnx.get_cur_motion_data_ex(robot)
        except KrnxError as exc:
            raise self._link_fault(exc, sent) from None
        if not switch:
            why = f" with controller error {error}" if error else " (hold, E-stop or error)"
            raise RtcSwitchOffError(f"the RTC switch dropped{why} after {sent} samples; the"
                                    " stream stopped", error)
        if error:
            raise ControllerFaultError(error, f"controller error {error} after {sent} samples;"
                                              " the stream stopped (clear it with ERESET)")
        return length, motion

    def _send(self, index: int) -> None:
        self._check_step(index)
        comp = self.plan.comps[index]
        try:
            self.krnx.prime_rtc_comp_data(self.robot, comp)
        except CompDataRejectedError as exc:
            raise StepLimitError(index, f"sample {index} refused by the controller: {exc}") \
                from None
        except KrnxError as exc:
            raise self._link_fault(exc, index) from None
        try:
            self.krnx.send_rtc_comp_data(self._seq)
        except KrnxError as exc:
            raise self._link_fault(exc, index) from None
        r = self._record
        r.send_times.append(time.monotonic_ns())
        r.seqs.append(self._seq)
        self._seq = (self._seq + 1) & SEQ_MASK

    def _check_step(self, index: int) -> None:
        plan = self.plan
        joints_before = plan.comps[index - 1] if index else np.zeros(plan.comps.shape[1])
        position_before = plan.positions[index - 1] if index else plan.start_pose.position
        joint_step = np.abs(plan.comps[index] - joints_before)
        worst = int(np.argmax(joint_step))
        if joint_step[worst] > self.limits.joint:
            raise StepLimitError(index, f"sample {index} moves JT{worst + 1} by"
                                        f" {joint_step[worst]:.4f} rad in one cycle, over the"
                                        f" limit {self.limits.joint} rad; it was not sent")
        cartesian_step = float(np.linalg.norm(plan.positions[index] - position_before))
        if cartesian_step > self.limits.cartesian:
            raise StepLimitError(index, f"sample {index} moves the tool {cartesian_step * 1e3:.2f}"
                                        f" mm in one cycle, over the limit"
                                        f" {self.limits.cartesian * 1e3:g} mm; it was not sent")

    @staticmethod
    def _link_fault(exc: KrnxError, sent: int) -> StreamFault:
        if is_link_error(exc.code):
            return LinkLostError(f"RTC link lost after {sent} samples: {exc}; nothing more was"
                                 " sent (check the controller and the cable, then reconnect)")
        return ControllerFaultError(exc.code, f"KRNX call failed after {sent} samples: {exc};"
                                              " the stream stopped")

    def _feedback(self, start: int, sent: int, length: int, motion: MotionData,
                  index: int | None) -> None:
        if self.on_feedback is None:
            return
        seq = self._record.seqs[-1] if self._record.seqs else -1
        target = None if index is None else self.plan.target_pose(index)
        self.on_feedback(Feedback(t_ns=start, sent=sent, seq=seq, buffer_length=length,
                                  rtc_switch=True, error_code=0,
                                  actual_pose=Pose.from_krnx(motion.xyzoat),
                                  actual_joints=motion.ang, index=index, target=target))
