"""The emulated F60's state machine: panel, errors, robot programs, the RTC FIFO and the servo.

`ControllerModel` is pure logic behind one lock; the emulator's tick thread calls `tick()` every
cycle and the servers call the operations. Joint angles are rad; KRNX XYZOAT is mm and rad.
"""

from __future__ import annotations

import re
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from drivers.kawasaki.emulator.config import EmulatorConfig
from drivers.kawasaki.emulator.servo import Servo
from drivers.kawasaki.kinematics import Arm
from drivers.kawasaki.pose import Pose

FloatArray = NDArray[np.float64]
AXES = 6
RTC_PROGRAM = "rb_rtc1"
HOME_PROGRAM = "rb_home"


class EmulatorError(IntEnum):
    """Controller error codes the emulator raises (shown by STATUS and KRNX GetCurErrorInfo)."""

    RTC_COMP_LIMIT = 6001  # a compensation sample broke a per-cycle limit (see status bits)
    RTC_FIFO_OVERFLOW = 6002  # more samples arrived than the FIFO holds
    HEARTBEAT_TIMEOUT = 6003  # no command-channel message for heartbeat_timeout: robot held
    EMERGENCY_STOP = 6100


class StatusBit(IntEnum):
    """Per-joint status bits of a compensation sample (4 bits per joint, joint j at 4·j)."""

    STEP = 0x1  # |Δcomp| above comp_step_limit in one cycle
    RANGE = 0x2  # |comp| above comp_range
    JOINT_LIMIT = 0x4  # start + comp beyond the joint's software limit


class RefusedError(Exception):
    """An operation the controller refuses in its present state (AS error)."""


@dataclass(frozen=True, slots=True)
class PanelState:
    estop: bool
    held: bool
    motor_on: bool
    repeat: bool
    cycle: bool  # a robot program is running
    error: bool


@dataclass(frozen=True, slots=True)
class CyclicState:
    """What the controller publishes after each tick (the RT cyclic data)."""

    tick: int
    t_ns: int  # host monotonic time the tick stands for (its scheduled time)
    last_seq: int  # seq of the last compensation sample applied
    buffer_length: int
    rtc_switch: bool
    error_code: int
    status_bits: int
    underruns: int  # cycles with RTC on and an empty FIFO, after the first sample
    ang: tuple[float, ...]  # actual joints (rad)
    ang_ref: tuple[float, ...]  # commanded joints (rad)
    xyzoat: tuple[float, ...]  # actual pose (mm, rad)
    xyzoat_ref: tuple[float, ...]
    panel: PanelState


def status_bits_of(comp: FloatArray, previous: FloatArray, base: FloatArray,
                   config: EmulatorConfig) -> int:
    """The packed per-joint StatusBit word of one compensation sample."""
    word = 0
    step = np.abs(comp - previous) > config.comp_step_limit
    out_of_range = np.abs(comp) > config.comp_range
    beyond = np.abs(base + comp) > config.joint_limit
    for j in range(AXES):
        bits = (StatusBit.STEP * step[j]) | (StatusBit.RANGE * out_of_range[j]) | \
               (StatusBit.JOINT_LIMIT * beyond[j])
        word |= int(bits) << (4 * j)
    return word


class ControllerModel:
    def __init__(self, config: EmulatorConfig, arm: Arm | None = None) -> None:
        self.config = config
        self.arm = arm or Arm()
        self.lock = threading.RLock()
        home = np.array(config.home_joints, dtype=float)
        self.servo = Servo(home, bandwidth_hz=config.servo_bandwidth_hz,
                           damping=config.servo_damping, dt=config.cycle / config.substeps)
        self.commanded = home.copy()
        self.estop = False
        self.held = False
        self.motor_on = True
        self.repeat = True
        self.error_code = 0
        self.status_bits = 0
        self.program: str | None = None
        self.rtc_switch = False
        self.rtc_base = home.copy()
        self.comp = np.zeros(AXES)
        self.comp_mask = (1 << AXES) - 1
        self.rtc_cycle_ms = round(config.cycle * 1000)
        self.rtc_depth = 1
        self.interpolation = True
        self.fifo: deque[tuple[int, FloatArray]] = deque()
        self.last_seq = 0
        self.received_any = False
        self.underruns = 0
        self.tick_count = 0
        self.heartbeat_armed = False
        self.last_command_ns = 0
        self.rtc_start_pose: Pose | None = None
        # AS system switches the driver reads and sets through krnx_ExecMon (TYPE SWITCH, SW)
        self.switches: dict[str, bool] = {"ZDBLREFFLT_MODSTABLE": True}
        # ticks the emulator's thread owes after a host stall (set by the Emulator): samples that
        # the real controller, whose clock never stalls, would already have applied
        self.ticks_owed: Callable[[], int] = lambda: 0
        # the AS shared variables the command channel can GET/SET (labd_srv.as declares them)
        self.variables: dict[str, float] = {
            "labd_hbtmo": config.heartbeat_timeout,  # heartbeat timeout (s)
            "labd_trial": 0.0,  # trial number, for the pendant display
            "labd_speed": 10.0,  # monitor speed for HOME (%)
        }

    # --- operations (servers call these) -----------------------------------------------

    def require_ready(self, what: str) -> None:
        if self.estop:
            raise RefusedError(f"{what}: emergency stop is pressed")
        if self.error_code:
            raise RefusedError(f"{what}: controller error {self.error_code}, send ERESET")
        if not self.motor_on:
            raise RefusedError(f"{what}: motor power is off")

    def execute(self, program: str) -> None:
        with self.lock:
            self.require_ready(f"EXECUTE {program}")
            if self.program is not None and not self.held:
                raise RefusedError(f"EXECUTE {program}: {self.program} is already running")
            if program == RTC_PROGRAM:
                self._start_rtc()
            elif program == HOME_PROGRAM:
                self.program, self.held = HOME_PROGRAM, False
            else:
                raise RefusedError(f"EXECUTE {program}: no such program")

    def _start_rtc(self) -> None:
        # rb_rtc1 does JMOVE #rtchome1 (taught with HERE at the current pose), then RTC_SW ON;
        # the compensation is relative to the commanded joints at this moment.
        self.program, self.held = RTC_PROGRAM, False
        self.rtc_base = self.commanded.copy()
        self.comp = np.zeros(AXES)
        self.fifo.clear()
        self.received_any = False
        self.underruns = 0
        self.status_bits = 0
        self.rtc_switch = True
        self.rtc_start_pose = self.arm.forward(self.rtc_base)

    def rtc_stop(self) -> None:
        """RTC_SW OFF: the program ends and the arm stays at its compensated pose."""
        with self.lock:
            if self.program == RTC_PROGRAM:
                self._end_program()

    def _end_program(self) -> None:
        self.rtc_switch = False
        self.program, self.held = None, False
        self.fifo.clear()
        self.comp = np.zeros(AXES)
        self.rtc_base = self.commanded.copy()

    def hold(self) -> None:
        """HOLD: the program stops, the RTC switch drops and the arm brakes where it is."""
        with self.lock:
            if self.program is not None:
                self.held = True
            self._brake()

    def _brake(self) -> None:
        self.rtc_switch = False
        self.fifo.clear()
        self.commanded = self.servo.position.copy()
        self.servo.stop()

    def kill(self) -> None:
        with self.lock:
            self._brake()
            self._end_program()

    def reset(self) -> None:
        """The command channel's RESET: kill the robot program and clear RTC state."""
        with self.lock:
            self.kill()
            self.status_bits = 0
            self.underruns = 0

    def ereset(self) -> None:
        with self.lock:
            if self.estop:
                raise RefusedError("ERESET: emergency stop is still pressed")
            self.error_code = 0
            self.status_bits = 0
            self.motor_on = True

    def raise_error(self, code: int) -> None:
        """A controller error: the program is held and the RTC switch drops."""
        with self.lock:
            self.error_code = int(code)
            if self.program is not None:
                self.held = True
            self._brake()

    def set_estop(self, pressed: bool) -> None:
        with self.lock:
            self.estop = pressed
            if pressed:
                self.motor_on = False
                self.raise_error(EmulatorError.EMERGENCY_STOP)

    def set_rtc_info(self, cycle_ms: int, depth: int, interpolation: int) -> None:
        with self.lock:
            expected = round(self.config.cycle * 1000)
            if cycle_ms != expected:
                raise ValueError(f"RTC cycle {cycle_ms} ms: this controller runs {expected} ms")
            if not 1 <= depth <= self.config.fifo_capacity:
                raise ValueError(f"RTC buffer {depth} must be in 1…{self.config.fifo_capacity}")
            if interpolation not in (0, 1):
                raise ValueError(f"interpolation {interpolation} must be 0 or 1")
            self.rtc_cycle_ms, self.rtc_depth = cycle_ms, depth
            self.interpolation = bool(interpolation)

    def set_comp_mask(self, mask: int) -> None:
        with self.lock:
            if not 0 <= mask < (1 << AXES):
                raise ValueError(f"mask 0x{mask:X} has bits beyond the {AXES} axes")
            self.comp_mask = mask

    def old_comp_clear(self) -> None:
        with self.lock:
            self.fifo.clear()
            self.comp = np.zeros(AXES)

    def push_comp(self, seq: int, comp: FloatArray) -> None:
        with self.lock:
            if not self.rtc_switch:
                return  # like the real controller: samples outside RTC mode are ignored
            if len(self.fifo) >= self.config.fifo_capacity + self.ticks_owed():
                self.raise_error(EmulatorError.RTC_FIFO_OVERFLOW)
                return
            self.fifo.append((seq, comp))

    def monitor(self, command: str) -> str:
        """The few AS monitor commands the driver sends (krnx_ExecMon); others are refused.
        AS prints a switch as -1 (ON) or 0 (OFF)."""
        with self.lock:
            if match := re.fullmatch(r"TYPE SWITCH\((\w+)\)", command):
                if match[1] not in self.switches:
                    raise RefusedError(f"{command}: no such switch")
                return f"{-int(self.switches[match[1]])}\r\n"
            if match := re.fullmatch(r"SW (\w+)=(ON|OFF)", command):
                if match[1] not in self.switches:
                    raise RefusedError(f"{command}: no such switch")
                self.switches[match[1]] = match[2] == "ON"
                return ""
            if re.fullmatch(r"TYPE SYSDATA\(ZROB\.NOWAXIS,1\)", command):
                return f"{AXES}\r\n"
            raise RefusedError(f"{command}: not a monitor command this emulator knows")

    def command_seen(self, now_ns: int) -> None:
        with self.lock:
            self.heartbeat_armed = True
            self.last_command_ns = now_ns

    # --- the cycle ---------------------------------------------------------------------

    def starving(self) -> bool:
        """Whether the next tick would be an underrun: RTC streaming, and its FIFO empty."""
        with self.lock:
            return (self.rtc_switch and not self.held and self.received_any
                    and not self.fifo)

    def tick(self, now_ns: int) -> CyclicState:
        with self.lock:
            self.tick_count += 1
            target = self.commanded
            if self.rtc_switch and not self.held:
                target = self._rtc_target()
            elif self.program == HOME_PROGRAM and not self.held:
                target = self._home_target()
            self._servo_cycle(target)
            self._check_heartbeat(now_ns)
            return self._snapshot(now_ns)

    def _rtc_target(self) -> FloatArray:
        # The FIFO is a jitter buffer: the first sample is applied once `rtc_depth` have
        # arrived (SetRtcInfo's buf), so the stream then runs that many cycles ahead.
        if not self.received_any and len(self.fifo) < self.rtc_depth:
            return self.rtc_base + self.comp
        if self.fifo:
            seq, comp = self.fifo.popleft()
            mask = np.array([(self.comp_mask >> j) & 1 for j in range(AXES)], dtype=float)
            comp = comp * mask
            bits = status_bits_of(comp, self.comp, self.rtc_base, self.config)
            if bits:
                self.status_bits = bits
                self.raise_error(EmulatorError.RTC_COMP_LIMIT)
                return self.commanded
            self.comp, self.last_seq, self.received_any = comp, seq, True
        elif self.received_any:
            self.underruns += 1  # the controller holds the last compensation
        return self.rtc_base + self.comp

    def _home_target(self) -> FloatArray:
        home = np.array(self.config.home_joints)
        step = self.config.home_speed * self.config.cycle
        delta = np.clip(home - self.commanded, -step, step)
        target = self.commanded + delta
        if np.allclose(target, home, atol=1e-12) and \
                np.max(np.abs(self.servo.position - home)) < 1e-4:
            self.program = None
        return target

    def _servo_cycle(self, target: FloatArray) -> None:
        n = self.config.substeps
        start = self.commanded
        for k in range(1, n + 1):
            reference = start + (target - start) * (k / n) if self.interpolation else target
            self.servo.step(reference)
        self.commanded = np.array(target, dtype=float)

    def _check_heartbeat(self, now_ns: int) -> None:
        timeout_ns = self.variables["labd_hbtmo"] * 1e9
        if (self.heartbeat_armed and self.program is not None and not self.held
                and now_ns - self.last_command_ns > timeout_ns):
            self.raise_error(EmulatorError.HEARTBEAT_TIMEOUT)

    def _snapshot(self, now_ns: int) -> CyclicState:
        actual = self.servo.position
        return CyclicState(
            tick=self.tick_count, t_ns=now_ns, last_seq=self.last_seq,
            buffer_length=len(self.fifo), rtc_switch=self.rtc_switch,
            error_code=self.error_code, status_bits=self.status_bits, underruns=self.underruns,
            ang=tuple(actual), ang_ref=tuple(self.commanded),
            xyzoat=self.arm.forward(actual).to_krnx(),
            xyzoat_ref=self.arm.forward(self.commanded).to_krnx(),
            panel=self.panel())

    def panel(self) -> PanelState:
        return PanelState(estop=self.estop, held=self.held, motor_on=self.motor_on,
                          repeat=self.repeat, cycle=self.program is not None and not self.held,
                          error=self.error_code != 0)
