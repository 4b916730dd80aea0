"""The controller emulator: the model, its 4 ms tick thread and its two loopback servers.

    with Emulator() as emu:                      # or `async with`, or start()/stop()
        host, port = emu.command_address         # AS command channel (PROTOCOL.md)
        host, port = emu.rtc_address             # RTC endpoint for EmulatorKrnx
        emu.add_motion_listener(twin.on_motion)  # called every tick from the tick thread

Ports default to 0 (the OS picks free ones); the bound addresses are the properties above.
Fault injection for tests: `drop_link()`, `press_estop()`, `inject_error()`, `stall()`,
`set_drift_ppm()`, `garble_replies()`, `refuse_connections()`, and `inject_host_stall()` (not a
fault: what a loaded host does to the tick thread, which the emulator must ride through).

The controller it plays has a clock that never stalls; the thread standing in for it does (a VM's
scheduler, the GIL). So the cycle runs on a schedule, tick n at t₀ + n·cycle, and each tick is
stamped with its scheduled time, the time it stands for. A thread that wakes late runs the ticks
it owes back to back, taking each sample off the wire first; the samples that arrived while it
was late count against the FIFO's capacity only beyond the ticks it owes, since the real
controller would have applied those already. What it must not do is find the FIFO empty because
it ran ticks faster than the streamer could send them: a tick that would starve waits until its
scheduled time + L (L: how late recent states went out), and the catch-up goes at the streamer's
rate. An empty FIFO after that is an underrun the real controller would have had too: the
streamer was late, and the ticks keep to the schedule, underrunning, until a sample comes.
Behind by more than `max_lag`, or after `stall()`, the clock starts over from now.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import structlog

from drivers.kawasaki.emulator.command_server import CommandServer
from drivers.kawasaki.emulator.config import EmulatorConfig
from drivers.kawasaki.emulator.controller import ControllerModel, CyclicState
from drivers.kawasaki.emulator.rtc_server import ReceivedSample, RtcServer
from drivers.kawasaki.pose import Pose

log = structlog.get_logger(__name__)

MotionListener = Callable[[int, Pose], None]
RETRY_NS = 1_000_000  # how soon a starving catch-up looks for the streamer's samples again
_Server = TypeVar("_Server", CommandServer, RtcServer)


@dataclass(frozen=True, slots=True)
class MotionSample:
    """The servo's actual motion at one tick."""

    t_ns: int  # host monotonic time the tick was scheduled at (the controller's clock)
    tick: int  # tick number since the emulator started
    last_seq: int  # seq of the last compensation sample applied
    underruns: int  # of the current RTC session
    pose: Pose  # actual tool pose (SI)
    joints: tuple[float, ...]  # actual joints (rad)
    rtc_switch: bool


class Emulator:
    def __init__(self, config: EmulatorConfig | None = None, *, host: str = "127.0.0.1",
                 command_port: int = 0, rtc_port: int = 0) -> None:
        self.config = config or EmulatorConfig()
        self.model = ControllerModel(self.config)
        self._host, self._ports = host, (command_port, rtc_port)
        self.command_server: CommandServer | None = None
        self.rtc_server: RtcServer | None = None
        self._listeners: list[MotionListener] = []
        self._latest: MotionSample | None = None
        self._latest_lock = threading.Lock()
        self._stop = threading.Event()
        self._stalled = threading.Event()
        self._host_stalls: deque[float] = deque()
        self.clock_restarts = 0  # times the cycle fell more than max_lag behind and started over
        # how late each recent tick's state went out (ns): the streamer refills against it
        self._lateness_ns: deque[int] = deque(maxlen=self.config.fifo_capacity)
        # in a run of real underruns: the streamer is late, so the ticks that follow keep to the
        # schedule until a sample comes (waiting on each would let the clock slip tick by tick)
        self._underrunning = False
        self._period_ns = self._drifted_period(self.config.drift_ppm)
        self._next_tick_ns: int | None = None  # scheduled time of the next tick, while running
        self.model.ticks_owed = self._ticks_owed
        self._thread: threading.Thread | None = None

    # --- lifecycle ---------------------------------------------------------------------

    def start(self) -> Emulator:
        if self._thread is not None:
            raise RuntimeError("the emulator is already running")
        self.command_server = CommandServer(self.model, self._host, self._ports[0])
        self.rtc_server = RtcServer(self.model, self._host, self._ports[1])
        self.command_server.start()
        self.rtc_server.start()
        self._stop.clear()
        self._thread = threading.Thread(target=self._tick_loop, name="emu-tick", daemon=True)
        self._thread.start()
        log.info("kawasaki.emulator.started", command=self.command_address, rtc=self.rtc_address)
        return self

    def stop(self) -> None:
        self._stop.set()
        self._stalled.clear()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        for server in (self.command_server, self.rtc_server):
            if server is not None:
                server.stop()

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    async def __aenter__(self) -> Emulator:
        return await asyncio.to_thread(self.start)

    async def __aexit__(self, *exc: object) -> None:
        await asyncio.to_thread(self.stop)

    @property
    def command_address(self) -> tuple[str, int]:
        return self._require(self.command_server).address

    @property
    def rtc_address(self) -> tuple[str, int]:
        return self._require(self.rtc_server).address

    @staticmethod
    def _require(server: _Server | None) -> _Server:
        if server is None:
            raise RuntimeError("the emulator is not started")
        return server

    # --- the twin's view ---------------------------------------------------------------

    def add_motion_listener(self, callback: MotionListener) -> None:
        """Call `callback(t_ns, actual_pose)` after every tick, from the tick thread; `t_ns` is the
        host monotonic time the tick was scheduled at (see the module docstring).

        Keep it short (well under a millisecond): it runs inside the controller's cycle.
        """
        self._listeners.append(callback)

    def remove_motion_listener(self, callback: MotionListener) -> None:
        self._listeners.remove(callback)

    def latest_motion(self) -> MotionSample | None:
        """The most recent tick's actual motion (thread-safe)."""
        with self._latest_lock:
            return self._latest

    def rtc_start_pose(self) -> Pose | None:
        """The pose the current (or last) RTC session's compensation is relative to."""
        with self.model.lock:
            return self.model.rtc_start_pose

    def received_samples(self) -> list[ReceivedSample]:
        """Every compensation sample that reached the controller, in order of arrival."""
        return list(self._require(self.rtc_server).received)

    # --- fault injection ---------------------------------------------------------------

    def drop_link(self) -> None:
        """Cut the RTC link (the KRNX connection) now."""
        self._require(self.rtc_server).drop_link()

    def drop_command_link(self) -> None:
        self._require(self.command_server).drop_connections()

    def refuse_connections(self, command: int = 0, rtc: int = 0) -> None:
        """Close the next `command` / `rtc` connections right after accepting them."""
        self._require(self.command_server).refuse(command)
        self._require(self.rtc_server).refuse(rtc)

    def garble_replies(self, count: int = 1) -> None:
        self._require(self.command_server).garble(count)

    def press_estop(self) -> None:
        self.model.set_estop(True)

    def release_estop(self) -> None:
        self.model.set_estop(False)

    def inject_error(self, code: int) -> None:
        self.model.raise_error(code)

    def stall(self, stalled: bool = True) -> None:
        """Freeze (or resume) the controller's cycle: no ticks, no cyclic data."""
        if stalled:
            self._stalled.set()
        else:
            self._stalled.clear()

    def inject_host_stall(self, seconds: float) -> None:
        """Block the tick thread for `seconds` before its next tick, as a loaded host does now and
        then. Unlike `stall()` the controller's clock runs on, and the cycle catches up."""
        if not 0 < seconds <= self.config.max_lag:
            raise ValueError(f"host stall {seconds} s must be in (0, max_lag ="
                             f" {self.config.max_lag} s]")
        self._host_stalls.append(seconds)

    def set_drift_ppm(self, ppm: float) -> None:
        if not -5000 <= ppm <= 5000:
            raise ValueError(f"drift {ppm} ppm must be within ±5000")
        self._period_ns = self._drifted_period(ppm)

    def _drifted_period(self, ppm: float) -> int:
        return round(self.config.cycle * 1e9 * (1 + ppm * 1e-6))

    # --- the cycle ---------------------------------------------------------------------

    def _tick_loop(self) -> None:
        priority = self.config.realtime_priority
        if priority is not None and hasattr(os, "sched_setscheduler"):
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        max_lag_ns = round(self.config.max_lag * 1e9)
        next_tick = time.monotonic_ns()  # the scheduled time of the next tick
        wake_at = next_tick
        while not self._stop.is_set():
            remaining = wake_at - time.monotonic_ns()
            if remaining > 0:
                time.sleep(remaining / 1e9)
            while self._host_stalls:
                time.sleep(self._host_stalls.popleft())
            if self._stalled.is_set():
                self._next_tick_ns = None  # a frozen controller owes nothing: its clock stopped
                while self._stalled.is_set() and not self._stop.is_set():
                    time.sleep(0.001)
                next_tick = wake_at = time.monotonic_ns()
                continue
            now = time.monotonic_ns()
            if now - next_tick > max_lag_ns:
                self.clock_restarts += 1
                log.warning("kawasaki.emulator.clock_restarted", behind_ms=(now - next_tick) / 1e6)
                next_tick = now
            self._next_tick_ns = next_tick
            while next_tick <= now and self._run_tick(next_tick):
                next_tick += self._period_ns
                self._next_tick_ns = next_tick
            wake_at = next_tick if next_tick > now else now + RETRY_NS

    def _ticks_owed(self) -> int:
        """Ticks whose scheduled time has passed and that this thread has not run yet (a host
        stall): the real controller would have taken that many samples off its FIFO by now."""
        scheduled = self._next_tick_ns
        if scheduled is None:
            return 0
        return max(0, (time.monotonic_ns() - scheduled) // self._period_ns + 1)

    def _run_tick(self, scheduled_ns: int) -> bool:
        """Run the tick scheduled at `scheduled_ns`, unless it would starve before the streamer
        had the time a real controller gives it (see the module docstring); whether it ran."""
        assert self.rtc_server is not None
        self.rtc_server.receive_pending()
        depth, lateness = self.model.rtc_depth, self._lateness_ns
        starving = self.model.starving()
        if starving and not self._underrunning and len(lateness) >= depth and \
                time.monotonic_ns() < scheduled_ns + lateness[-depth]:
            return False
        self._underrunning = starving
        self._publish(self.model.tick(scheduled_ns))
        lateness.append(max(0, time.monotonic_ns() - scheduled_ns))
        return True

    def _publish(self, state: CyclicState) -> None:
        assert self.rtc_server is not None
        self.rtc_server.publish(state)
        pose = Pose.from_krnx(state.xyzoat)
        with self._latest_lock:
            self._latest = MotionSample(state.t_ns, state.tick, state.last_seq, state.underruns,
                                        pose, state.ang, state.rtc_switch)
        for listener in list(self._listeners):
            try:
                listener(state.t_ns, pose)
            except Exception:  # a broken listener must not stop the controller
                log.exception("kawasaki.emulator.listener_failed")
