"""`KrnxApi` over the vendor's libkrnx through ctypes (the lab).

Signatures and struct layouts follow krnx.h as published in Kawasaki-Robotics/khi_robot. On Linux
WINAPI is empty, so every function is plain cdecl; `int` return codes are KRNX_E_… when negative.
`krnx_Open` returns the controller number on success.
"""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Sequence
from ctypes import POINTER, c_char_p, c_float, c_int, c_short, c_ushort
from pathlib import Path

from drivers.kawasaki.faults import KrnxError
from drivers.kawasaki.krnx import (
    CompDataRejectedError,
    KrnxApi,
    MotionData,
    PanelInfo,
    RtcInfo,
    check_return,
)
from drivers.kawasaki.krnx_codes import ARM_AXES, KRNX_MAX_CONTROLLER, KRNX_MAXAXES, KrnxCode

FloatAxes = c_float * KRNX_MAXAXES
IntAxes = c_int * KRNX_MAXAXES
Float6 = c_float * 6


class TKrnxRtcInfo(ctypes.Structure):
    _fields_ = [("cyc", c_short), ("buf", c_short), ("interpolation", c_short)]


class TKrnxPanelInfo(ctypes.Structure):
    _fields_ = [(name, c_short) for name in (
        "error_lamp", "motor_lamp", "cycle_lamp", "repeat_lamp", "run_lamp", "trigger_lamp",
        "teach_lock_lamp", "emergency")]


class TKrnxCurMotionDataEx(ctypes.Structure):
    _fields_ = [
        ("ang", FloatAxes),  # actual joints [rad or mm]
        ("ang_ref", FloatAxes),  # commanded joints
        ("cur", FloatAxes),  # motor currents [A]
        ("enc", IntAxes),  # encoder counts
        ("cur_ref", FloatAxes),
        ("cur_sat", FloatAxes),
        ("cur_sat_ref", FloatAxes),
        ("enc_ref", IntAxes),
        ("ang_vel", FloatAxes),  # [rad/s or mm/s]
        ("ang_vel_ref", FloatAxes),
        ("xyzoat", Float6),  # actual pose [mm, rad]
        ("xyzoat_ref", Float6),
        ("xyzoat_vel", c_float),  # [mm/s]
        ("xyzoat_vel_ref", c_float),
    ]


_INT_P = POINTER(c_int)
_FLOAT_P = POINTER(c_float)
# name: (argument types); every function returns int
SIGNATURES: dict[str, list[type]] = {
    "krnx_Open": [c_int, c_char_p],
    "krnx_Close": [c_int],
    "krnx_GetKrnxVersion": [c_char_p, c_int],
    "krnx_SetRtCyclicDataKind": [c_int, c_ushort],
    "krnx_GetRtCyclicDataKind": [c_int, POINTER(c_ushort), POINTER(c_ushort)],
    "krnx_GetRobotName": [c_int, c_int, c_char_p],
    "krnx_ExecMon": [c_int, c_char_p, c_char_p, c_int, _INT_P],
    "krnx_SetRtcInfo": [c_int, POINTER(TKrnxRtcInfo)],
    "krnx_SetRtcCompMask": [c_int, c_int, c_int],
    "krnx_OldCompClear": [c_int, c_int],
    "krnx_PrimeRtcCompData": [c_int, c_int, _FLOAT_P, _INT_P],
    "krnx_SendRtcCompData": [c_int, c_ushort],
    "krnx_GetRtcBufferLength": [c_int, c_int],
    "krnx_GetRtcSwitch": [c_int, c_int, _INT_P],
    "krnx_GetCurErrorInfo": [c_int, c_int, _INT_P],
    "krnx_GetCurMotionDataEx": [c_int, c_int, POINTER(TKrnxCurMotionDataEx)],
    "krnx_GetPanelInfo": [c_int, c_int, POINTER(TKrnxPanelInfo)],
    "krnx_XyzoatToJoint": [c_int, c_int, _FLOAT_P, _FLOAT_P, _FLOAT_P],
    "krnx_JointToXyzoat": [c_int, c_int, _FLOAT_P, _FLOAT_P],
    "krnx_Execute": [c_int, c_int, c_char_p, c_int, c_int, _INT_P],
    "krnx_Ereset": [c_int, c_int, _INT_P],
    "krnx_Hold": [c_int, c_int, _INT_P],
    "krnx_Kill": [c_int, c_int, _INT_P],
}


def load_library(path: str | Path) -> ctypes.CDLL:
    """Load libkrnx and declare the functions the driver uses; a missing one is an error."""
    try:
        library = ctypes.CDLL(str(path))
    except OSError as exc:
        raise KrnxError("dlopen", KrnxCode.E_NOTSUPPORTED,
                        f"cannot load libkrnx from {path}: {exc} (set robot.libkrnx)") from None
    for name, argtypes in SIGNATURES.items():
        try:
            function = getattr(library, name)
        except AttributeError:
            raise KrnxError(name, KrnxCode.E_NOTSUPPORTED, f"{path} does not export it") from None
        function.argtypes = argtypes
        function.restype = c_int
    return library


def library_version(library: ctypes.CDLL) -> str:
    """krnx_GetKrnxVersion: e.g. 'KRNX Linux-x86_64 DEV 2.7.2 2023/04/26 12:31'."""
    text = ctypes.create_string_buffer(256)
    check_return("krnx_GetKrnxVersion", int(library.krnx_GetKrnxVersion(text, len(text))))
    return text.value.decode("ascii", "replace")


def _axes(values: Sequence[float], what: str) -> ctypes.Array[c_float]:
    if not 1 <= len(values) <= KRNX_MAXAXES:
        raise ValueError(f"{what} needs 1…{KRNX_MAXAXES} values, got {len(values)}")
    return FloatAxes(*(float(v) for v in values))


class CtypesKrnx(KrnxApi):
    def __init__(self, library: str | Path, hostname: str, cont_no: int = 0,
                 axes: int = ARM_AXES) -> None:
        if not 0 <= cont_no < KRNX_MAX_CONTROLLER:
            raise ValueError(f"cont_no = {cont_no} must be in 0…{KRNX_MAX_CONTROLLER - 1}")
        if not 1 <= axes <= KRNX_MAXAXES:
            raise ValueError(f"axes = {axes} must be in 1…{KRNX_MAXAXES}")
        if not hostname or len(hostname) > 63:
            raise ValueError("hostname must be 1…63 characters")
        self.lib = load_library(library)
        self.hostname, self.cont_no, self.axes = hostname, cont_no, axes
        self._lock = threading.Lock()

    def _call(self, name: str, *args: object) -> int:
        with self._lock:
            return int(getattr(self.lib, name)(*args))

    def _as_call(self, name: str, *args: object) -> None:
        as_err = c_int(0)
        code = self._call(name, self.cont_no, *args, ctypes.byref(as_err))
        check_return(name, code, as_err.value)

    def open(self) -> None:
        code = self._call("krnx_Open", self.cont_no, self.hostname.encode("ascii"))
        if code != self.cont_no:
            raise KrnxError("krnx_Open", code if code < 0 else KrnxCode.E_UNEXPECTED,
                            f"cannot connect to the controller at {self.hostname}"
                            f" (cont_no {self.cont_no}): is it on, reachable and not already"
                            " connected to another KRNX client?")
        self.select_cyclic_kind()

    @property
    def version(self) -> str:
        return library_version(self.lib)

    def get_robot_name(self, robot: int) -> str:
        name = ctypes.create_string_buffer(64)  # krnx.h gives no size; AS names are short
        check_return("krnx_GetRobotName",
                     self._call("krnx_GetRobotName", self.cont_no, robot, name))
        return name.value.decode("ascii", "replace").strip()

    def exec_mon(self, command: str) -> str:
        if not command.isascii() or not 0 < len(command) <= 250:
            raise ValueError(f"monitor command {command!r} must be 1…250 ASCII characters")
        output, as_err = ctypes.create_string_buffer(1024), c_int(0)
        code = self._call("krnx_ExecMon", self.cont_no, command.encode("ascii"), output,
                          len(output), ctypes.byref(as_err))
        check_return("krnx_ExecMon", code, as_err.value, command)
        return output.value.decode("ascii", "replace")

    def set_rt_cyclic_data_kind(self, kind: int) -> None:
        check_return("krnx_SetRtCyclicDataKind",
                     self._call("krnx_SetRtCyclicDataKind", self.cont_no, kind & 0xFFFF))

    def get_rt_cyclic_data_kind(self) -> tuple[int, int]:
        requested, sent = c_ushort(0), c_ushort(0)
        check_return("krnx_GetRtCyclicDataKind", self._call(
            "krnx_GetRtCyclicDataKind", self.cont_no, ctypes.byref(requested),
            ctypes.byref(sent)))
        return requested.value, sent.value

    def close(self) -> None:
        check_return("krnx_Close", self._call("krnx_Close", self.cont_no))

    def set_rtc_info(self, info: RtcInfo) -> None:
        struct = TKrnxRtcInfo(info.cycle_ms, info.buffer, info.interpolation)
        check_return("krnx_SetRtcInfo",
                     self._call("krnx_SetRtcInfo", self.cont_no, ctypes.byref(struct)))

    def set_rtc_comp_mask(self, robot: int, mask: int) -> None:
        check_return("krnx_SetRtcCompMask",
                     self._call("krnx_SetRtcCompMask", self.cont_no, robot, mask))

    def old_comp_clear(self, robot: int) -> None:
        check_return("krnx_OldCompClear", self._call("krnx_OldCompClear", self.cont_no, robot))

    def prime_rtc_comp_data(self, robot: int, comp: Sequence[float]) -> None:
        values, status = _axes(comp, "comp"), IntAxes()
        code = self._call("krnx_PrimeRtcCompData", self.cont_no, robot, values, status)
        if code == KrnxCode.E_COMPDATA or (code == 0 and any(status[: self.axes])):
            raise CompDataRejectedError(list(status[: self.axes]))
        check_return("krnx_PrimeRtcCompData", code)

    def send_rtc_comp_data(self, seq: int) -> None:
        check_return("krnx_SendRtcCompData",
                     self._call("krnx_SendRtcCompData", self.cont_no, seq & 0xFFFF))

    def get_rtc_buffer_length(self, robot: int) -> int:
        return check_return("krnx_GetRtcBufferLength",
                            self._call("krnx_GetRtcBufferLength", self.cont_no, robot))

    def get_rtc_switch(self, robot: int) -> bool:
        switch = c_int(0)
        check_return("krnx_GetRtcSwitch",
                     self._call("krnx_GetRtcSwitch", self.cont_no, robot, ctypes.byref(switch)))
        return switch.value != 0

    def get_cur_error_info(self, robot: int) -> int:
        error = c_int(0)
        check_return("krnx_GetCurErrorInfo",
                     self._call("krnx_GetCurErrorInfo", self.cont_no, robot, ctypes.byref(error)))
        return error.value

    def get_cur_motion_data_ex(self, robot: int) -> MotionData:
        data = TKrnxCurMotionDataEx()
        check_return("krnx_GetCurMotionDataEx",
                     self._call("krnx_GetCurMotionDataEx", self.cont_no, robot,
                                ctypes.byref(data)))
        n = self.axes
        return MotionData(ang=tuple(data.ang[:n]), ang_ref=tuple(data.ang_ref[:n]),
                          xyzoat=tuple(data.xyzoat), xyzoat_ref=tuple(data.xyzoat_ref))

    def get_panel_info(self, robot: int) -> PanelInfo:
        panel = TKrnxPanelInfo()
        check_return("krnx_GetPanelInfo",
                     self._call("krnx_GetPanelInfo", self.cont_no, robot, ctypes.byref(panel)))
        return PanelInfo(error=panel.error_lamp != 0, motor=panel.motor_lamp != 0,
                         cycle=panel.cycle_lamp != 0, repeat=panel.repeat_lamp != 0,
                         run=panel.run_lamp != 0, trigger=panel.trigger_lamp != 0,
                         teach_lock=panel.teach_lock_lamp != 0, emergency=panel.emergency != 0)

    def xyzoat_to_joint(self, robot: int, xyzoat: Sequence[float],
                        old_joint: Sequence[float]) -> tuple[float, ...]:
        if len(xyzoat) != 6:
            raise ValueError(f"xyzoat needs 6 values, got {len(xyzoat)}")
        joint = FloatAxes()
        check_return("krnx_XyzoatToJoint", self._call(
            "krnx_XyzoatToJoint", self.cont_no, robot, _axes(xyzoat, "xyzoat"), joint,
            _axes(old_joint, "old_joint")))
        return tuple(joint[: self.axes])

    def joint_to_xyzoat(self, robot: int, joint: Sequence[float]) -> tuple[float, ...]:
        xyzoat = FloatAxes()
        check_return("krnx_JointToXyzoat", self._call(
            "krnx_JointToXyzoat", self.cont_no, robot, _axes(joint, "joint"), xyzoat))
        return tuple(xyzoat[:6])

    def execute(self, robot: int, program: str, exec_num: int = 1, step_num: int = 0) -> None:
        if not program.isascii() or not 0 < len(program) <= 15:
            raise ValueError(f"program name {program!r} must be 1…15 ASCII characters")
        self._as_call("krnx_Execute", robot, program.encode("ascii"), exec_num, step_num)

    def ereset(self, robot: int) -> None:
        self._as_call("krnx_Ereset", robot)

    def hold(self, robot: int) -> None:
        self._as_call("krnx_Hold", robot)

    def kill(self, robot: int) -> None:
        self._as_call("krnx_Kill", robot)
