"""The KRNX calls the driver needs, behind one small interface.

Two implementations: `CtypesKrnx` (the vendor's libkrnx, in the lab) and `EmulatorKrnx` (a client
of the controller emulator). The streamer and the `Robot` cannot tell them apart.

`open()` also selects the cyclic data the driver reads (`DRIVER_CYCLIC_KIND`, which adds the tool
pose to the library's default) and checks that the controller took it: libkrnx leaves
`TKrnxCurMotionDataEx.xyzoat` at zero otherwise.

Units are KRNX's own, as in krnx.h: joint angles in rad (mm for linear axes), XYZOAT in mm for
x, y, z and rad for O, A, T. Every method raises `KrnxError` on a negative return code, except
that `prime_rtc_comp_data` raises `CompDataRejectedError` carrying the per-joint status words.
Methods are synchronous and meant for one thread at a time (the streamer's, or a worker thread of
the event loop before and after a trial); implementations serialise calls with a lock.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

from drivers.kawasaki.faults import KrnxError
from drivers.kawasaki.krnx_codes import DRIVER_CYCLIC_KIND, CyclicKind, KrnxCode, is_warning


class CompDataRejectedError(KrnxError):
    """krnx_PrimeRtcCompData refused a sample; `status` holds each joint's status word."""

    def __init__(self, status: Sequence[int]) -> None:
        self.status = tuple(status)
        bad = ", ".join(f"JT{j + 1}=0x{s:X}" for j, s in enumerate(self.status) if s)
        super().__init__("krnx_PrimeRtcCompData", KrnxCode.E_COMPDATA,
                         f"joint status {bad}; the sample was not sent")


class PathIkError(KrnxError):
    """IK along a path failed; `index` is the first pose without a solution."""

    def __init__(self, index: int, function: str, code: int, detail: str = "") -> None:
        super().__init__(function, code, f"path pose {index}: {detail}" if detail else
                         f"path pose {index}")
        self.index = index


@dataclass(frozen=True, slots=True)
class RtcInfo:
    """TKrnxRtcInfo: cycle (ms), buffer depth (samples), interpolation (1 = linear)."""

    cycle_ms: int = 4
    buffer: int = 1
    interpolation: int = 1

    def __post_init__(self) -> None:
        for name, low, high in (("cycle_ms", 1, 100), ("buffer", 1, 100),
                                ("interpolation", 0, 1)):
            value = getattr(self, name)
            if not low <= value <= high:
                raise ValueError(f"RtcInfo.{name} = {value} must be in {low}…{high}")


@dataclass(frozen=True, slots=True)
class MotionData:
    """The part of TKrnxCurMotionDataEx the driver reads (arm axes only)."""

    ang: tuple[float, ...]  # actual joints (rad)
    ang_ref: tuple[float, ...]  # commanded joints (rad)
    xyzoat: tuple[float, ...]  # actual pose (mm, rad)
    xyzoat_ref: tuple[float, ...]  # commanded pose (mm, rad)


@dataclass(frozen=True, slots=True)
class PanelInfo:
    """TKrnxPanelInfo, as booleans (KRNX reports -1 for a lit lamp, 0 for off)."""

    error: bool
    motor: bool
    cycle: bool
    repeat: bool
    run: bool
    trigger: bool
    teach_lock: bool
    emergency: bool


class KrnxApi(ABC):
    """One controller (cont_no fixed at construction), robot numbers from 0."""

    @abstractmethod
    def open(self) -> None:
        """krnx_Open: connect to the controller."""

    @abstractmethod
    def close(self) -> None:
        """krnx_Close."""

    @abstractmethod
    def set_rt_cyclic_data_kind(self, kind: int) -> None:
        """krnx_SetRtCyclicDataKind: which data the controller puts in each cyclic packet."""

    @abstractmethod
    def get_rt_cyclic_data_kind(self) -> tuple[int, int]:
        """krnx_GetRtCyclicDataKind: (the kind KRNX asked for, the kind the controller sends)."""

    def select_cyclic_kind(self, kind: int = DRIVER_CYCLIC_KIND, timeout: float = 0.5) -> None:
        """Select `kind`, then wait until the controller sends it (KrnxError after `timeout` s).

        Called by `open()`: without CyclicKind.XYZOAT the tool pose reads as zeros. libkrnx keeps
        the requested kind at once (GetRtCyclicDataKind's first value) while the second, what the
        controller sends, changes only when the controller's packets do: hence the wait."""
        self.set_rt_cyclic_data_kind(kind)
        deadline = time.monotonic() + timeout
        while True:
            requested, sent = self.get_rt_cyclic_data_kind()
            if requested & kind == kind and sent & kind == kind:
                return
            if time.monotonic() > deadline:
                missing = CyclicKind(kind & ~(requested & sent))
                raise KrnxError("krnx_SetRtCyclicDataKind", KrnxCode.E_RT_NOTSUPPORTED,
                                f"asked for cyclic kind 0x{kind:04X}; after {timeout} s the"
                                f" controller sends 0x{sent:04X} (KRNX 0x{requested:04X}),"
                                f" missing {missing!r}")
            time.sleep(0.004)

    @abstractmethod
    def get_robot_name(self, robot: int) -> str:
        """krnx_GetRobotName: the arm's model name as the controller knows it (e.g. MC004N…)."""

    @abstractmethod
    def exec_mon(self, command: str) -> str:
        """krnx_ExecMon: run an AS monitor command (TYPE …, SW …) and return what it printed."""

    @abstractmethod
    def set_rtc_info(self, info: RtcInfo) -> None:
        """krnx_SetRtcInfo."""

    @abstractmethod
    def set_rtc_comp_mask(self, robot: int, mask: int) -> None:
        """krnx_SetRtcCompMask: bit j enables compensation of joint j+1."""

    @abstractmethod
    def old_comp_clear(self, robot: int) -> None:
        """krnx_OldCompClear: forget the previous session's compensation."""

    @abstractmethod
    def prime_rtc_comp_data(self, robot: int, comp: Sequence[float]) -> None:
        """krnx_PrimeRtcCompData: stage one sample (joint offsets from the RTC start, rad)."""

    @abstractmethod
    def send_rtc_comp_data(self, seq: int) -> None:
        """krnx_SendRtcCompData: send the primed samples with a 16-bit sequence number."""

    @abstractmethod
    def get_rtc_buffer_length(self, robot: int) -> int:
        """krnx_GetRtcBufferLength: samples waiting in the controller's FIFO."""

    @abstractmethod
    def get_rtc_switch(self, robot: int) -> bool:
        """krnx_GetRtcSwitch: is RTC_SW on?"""

    @abstractmethod
    def get_cur_error_info(self, robot: int) -> int:
        """krnx_GetCurErrorInfo: the controller's current error code, 0 for none."""

    @abstractmethod
    def get_cur_motion_data_ex(self, robot: int) -> MotionData:
        """krnx_GetCurMotionDataEx."""

    @abstractmethod
    def get_panel_info(self, robot: int) -> PanelInfo:
        """krnx_GetPanelInfo."""

    @abstractmethod
    def xyzoat_to_joint(self, robot: int, xyzoat: Sequence[float],
                        old_joint: Sequence[float]) -> tuple[float, ...]:
        """krnx_XyzoatToJoint: IK, taking the branch nearest `old_joint`."""

    @abstractmethod
    def joint_to_xyzoat(self, robot: int, joint: Sequence[float]) -> tuple[float, ...]:
        """krnx_JointToXyzoat: FK."""

    def path_to_joints(self, robot: int, path: Sequence[Sequence[float]],
                       start_joint: Sequence[float]) -> list[tuple[float, ...]]:
        """krnx_XyzoatToJoint along `path` (XYZOAT poses), each seeded with the previous solution.

        libkrnx solves one pose per call, which is what this does. An implementation that can
        solve a stretch of path in one exchange (the emulator's) overrides it with the same
        results. Raises `PathIkError` with the index of the first pose that has no solution."""
        joints: list[tuple[float, ...]] = []
        previous = start_joint
        for index, xyzoat in enumerate(path):
            try:
                previous = self.xyzoat_to_joint(robot, xyzoat, previous)
            except KrnxError as exc:
                raise PathIkError(index, exc.function, exc.code, str(exc)) from None
            joints.append(previous)
        return joints

    def joints_to_xyzoat(self, robot: int,
                         joints: Sequence[Sequence[float]]) -> list[tuple[float, ...]]:
        """krnx_JointToXyzoat for each of `joints`; overridable likewise."""
        return [self.joint_to_xyzoat(robot, joint) for joint in joints]

    @abstractmethod
    def execute(self, robot: int, program: str, exec_num: int = 1, step_num: int = 0) -> None:
        """krnx_Execute: start a robot program."""

    @abstractmethod
    def ereset(self, robot: int) -> None:
        """krnx_Ereset: clear the error."""

    @abstractmethod
    def hold(self, robot: int) -> None:
        """krnx_Hold: hold the robot program (the RTC switch drops)."""

    @abstractmethod
    def kill(self, robot: int) -> None:
        """krnx_Kill: end the robot program."""


def check_return(function: str, code: int, as_err_code: int = 0, detail: str = "") -> int:
    """Raise KrnxError for a negative KRNX return code (or an AS error); return the code.

    A warning code (KRNX_WARN_SING: near a singularity) is returned, not raised: the call did
    its work."""
    if as_err_code:
        detail = f"AS error {as_err_code}" + (f": {detail}" if detail else "")
    if code < 0 and not is_warning(code):
        raise KrnxError(function, code, detail)
    if as_err_code:
        raise KrnxError(function, KrnxCode.E_ASERROR, detail)
    return code
