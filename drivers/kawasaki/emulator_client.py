"""`KrnxApi` over the emulator's RTC endpoint: the client, in labd's process or its RT child.
The server it talks to is `emulator/rtc_server.py` (rtc_wire.py; PROTOCOL.md).

Like libkrnx, the state getters read the latest cyclic data the controller pushed (no round trip),
the prime/send pair is one frame per sample, and the cold calls are request/response. Socket
reads happen inside the calls (no background thread): every call first drains what has arrived.

A closed connection is reported at the next call as KRNX_E_RT_NOTCONNECT; cyclic data older than
`stale_after` seconds (a stalled controller, a silent link) as KRNX_E_RT_TIMEOUT.

`get_rtc_buffer_length` returns the FIFO length copied from the last cyclic packet, as libkrnx
does: samples still in transit are not counted, so the value is a hint, not a count.
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import threading
import time
from collections.abc import Sequence
from typing import Any

from drivers.kawasaki.faults import KrnxError, ProtocolError
from drivers.kawasaki.krnx import (
    CompDataRejectedError,
    KrnxApi,
    MotionData,
    PanelInfo,
    PathIkError,
    RtcInfo,
    check_return,
)
from drivers.kawasaki.krnx_codes import ARM_AXES, KrnxCode
from drivers.kawasaki.rtc_wire import (
    COMP,
    COMP_SAMPLE,
    JSON,
    PANEL_CYCLE,
    PANEL_ERROR,
    PANEL_ESTOP,
    PANEL_HELD,
    PANEL_MOTOR,
    PANEL_REPEAT,
    STATE_FRAME,
    FrameReader,
    StateFrame,
    frame,
    json_frame,
    parse_json,
)

STEP_BIT = 0x1  # per-joint status bit of a step over the controller's compensation limit
PATH_CHUNK = 64  # poses per path request: 64 × 6 numbers stay well inside one frame's payload
# The emulator's tick thread shares a loaded host (CPU, the GIL) and is blocked for a few hundred
# ms now and then, then catches up (EmulatorConfig.max_lag); that is not a stalled controller.
STALE_AFTER_S = 1.0


class EmulatorKrnx(KrnxApi):
    def __init__(self, host: str, port: int, *, timeout: float = 1.0,
                 stale_after: float = STALE_AFTER_S) -> None:
        if not 0 < port < 65536:
            raise ValueError(f"port = {port} must be in 1…65535")
        if not (timeout > 0 and stale_after > 0):
            raise ValueError("timeout and stale_after must be > 0 s")
        self.host, self.port = host, port
        self.timeout = timeout
        self.stale_after_ns = int(stale_after * 1e9)
        self._sock: socket.socket | None = None
        self._reader = FrameReader()
        self._lock = threading.RLock()
        self._state: StateFrame | None = None
        self._state_received_ns = 0
        self._responses: dict[int, dict[str, Any]] = {}
        self._next_id = 0
        self._comp_limit = [math.inf] * ARM_AXES
        self._primed: tuple[float, ...] | None = None
        self._last_sent = (0.0,) * ARM_AXES

    # --- connection --------------------------------------------------------------------

    def open(self) -> None:
        with self._lock:
            self.close()
            try:
                sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
            except OSError as exc:
                raise KrnxError("krnx_Open", KrnxCode.E_CONNECT,
                                f"{self.host}:{self.port}: {exc}") from None
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            # blocking mode: a Python-level timeout would make recv(MSG_DONTWAIT) wait for data
            sock.settimeout(None)
            self._sock, self._reader, self._state = sock, FrameReader(), None
            self._request("hello", {})
            self._comp_limit = list(self._request("get_rtc_comp_limit", {"robot": 0}))
            self.select_cyclic_kind()
            self._wait_for_state()

    def close(self) -> None:
        with self._lock:
            if self._sock is not None:
                with contextlib.suppress(OSError):
                    self._sock.close()
            self._sock = None

    def latest_state(self) -> StateFrame | None:
        """The last cyclic data frame (emulator-only diagnostics: underruns, tick count)."""
        with self._lock:
            self._drain()
            return self._state

    # --- cold calls ----------------------------------------------------------------------

    def get_robot_name(self, robot: int) -> str:
        return str(self._request("get_robot_name", {"robot": robot}))

    def exec_mon(self, command: str) -> str:
        return str(self._request("exec_mon", {"command": command}))

    def set_rt_cyclic_data_kind(self, kind: int) -> None:
        with self._lock:
            self._request("set_rt_cyclic_data_kind", {"kind": kind})
            # the packets already in flight carry the old kind: wait for one with the new one
            self._state = None
            self._wait_for_state()

    def get_rt_cyclic_data_kind(self) -> tuple[int, int]:
        requested, sent = self._request("get_rt_cyclic_data_kind", {})
        return int(requested), int(sent)

    def set_rtc_info(self, info: RtcInfo) -> None:
        self._request("set_rtc_info", {"cyc": info.cycle_ms, "buf": info.buffer,
                                       "interpolation": info.interpolation})

    def set_rtc_comp_mask(self, robot: int, mask: int) -> None:
        self._request("set_rtc_comp_mask", {"robot": robot, "mask": mask})

    def old_comp_clear(self, robot: int) -> None:
        with self._lock:
            self._request("old_comp_clear", {"robot": robot})
            self._last_sent = (0.0,) * ARM_AXES
            self._primed = None

    def xyzoat_to_joint(self, robot: int, xyzoat: Sequence[float],
                        old_joint: Sequence[float]) -> tuple[float, ...]:
        result = self._request("xyzoat_to_joint", {"robot": robot, "xyzoat": list(xyzoat),
                                                   "old_joint": list(old_joint)})
        return tuple(float(v) for v in result)

    def joint_to_xyzoat(self, robot: int, joint: Sequence[float]) -> tuple[float, ...]:
        result = self._request("joint_to_xyzoat", {"robot": robot, "joint": list(joint)})
        return tuple(float(v) for v in result)

    def path_to_joints(self, robot: int, path: Sequence[Sequence[float]],
                       start_joint: Sequence[float]) -> list[tuple[float, ...]]:
        """IK along a path in one request per PATH_CHUNK poses, not one per pose: the emulator
        shares its process with the camera and the vision in simulation, so every round trip
        waits for the GIL there."""
        joints: list[tuple[float, ...]] = []
        previous = [float(v) for v in start_joint]
        for first in range(0, len(path), PATH_CHUNK):
            chunk = [[float(v) for v in pose] for pose in path[first:first + PATH_CHUNK]]
            result = self._request("path_to_joint", {"robot": robot, "path": chunk,
                                                     "old_joint": previous})
            solved = [tuple(float(v) for v in joint) for joint in result["joints"]]
            joints.extend(solved)
            if (failure := result.get("failed")) is not None:
                raise PathIkError(first + len(solved), "krnx_XyzoatToJoint",
                                  int(KrnxCode.E_CANNOTCAL), str(failure))
            previous = list(solved[-1])
        return joints

    def joints_to_xyzoat(self, robot: int,
                         joints: Sequence[Sequence[float]]) -> list[tuple[float, ...]]:
        poses: list[tuple[float, ...]] = []
        for first in range(0, len(joints), PATH_CHUNK):
            chunk = [[float(v) for v in joint] for joint in joints[first:first + PATH_CHUNK]]
            result = self._request("joints_to_xyzoat", {"robot": robot, "joints": chunk})
            poses.extend(tuple(float(v) for v in pose) for pose in result)
        return poses

    def execute(self, robot: int, program: str, exec_num: int = 1, step_num: int = 0) -> None:
        self._request("execute", {"robot": robot, "program": program, "exec_num": exec_num,
                                  "step_num": step_num})

    def ereset(self, robot: int) -> None:
        self._request("ereset", {"robot": robot})

    def hold(self, robot: int) -> None:
        self._request("hold", {"robot": robot})

    def kill(self, robot: int) -> None:
        self._request("kill", {"robot": robot})

    # --- the RT path ---------------------------------------------------------------------

    def prime_rtc_comp_data(self, robot: int, comp: Sequence[float]) -> None:
        self._check_robot("krnx_PrimeRtcCompData", robot)
        values = tuple(float(c) for c in comp[:ARM_AXES])
        if len(values) != ARM_AXES or not all(math.isfinite(v) for v in values):
            raise KrnxError("krnx_PrimeRtcCompData", KrnxCode.E_BADARGS,
                            f"need {ARM_AXES} finite values, got {comp!r}")
        with self._lock:
            status = [STEP_BIT if abs(v - last) > limit else 0
                      for v, last, limit in zip(values, self._last_sent, self._comp_limit,
                                                strict=True)]
            if any(status):
                raise CompDataRejectedError(status)
            self._primed = values

    def send_rtc_comp_data(self, seq: int) -> None:
        with self._lock:
            if self._primed is None:
                raise KrnxError("krnx_SendRtcCompData", KrnxCode.E_COMPDATA, "nothing primed")
            sock = self._connected("krnx_SendRtcCompData")
            try:
                sock.sendall(frame(COMP_SAMPLE, COMP.pack(seq & 0xFFFF, 0, *self._primed)))
            except OSError as exc:
                self._lost()
                raise KrnxError("krnx_SendRtcCompData", KrnxCode.E_RT_SEND, str(exc)) from None
            self._last_sent, self._primed = self._primed, None

    def get_rtc_buffer_length(self, robot: int) -> int:
        return self._fresh_state("krnx_GetRtcBufferLength", robot).buffer_length

    def get_rtc_switch(self, robot: int) -> bool:
        return self._fresh_state("krnx_GetRtcSwitch", robot).rtc_switch

    def get_cur_error_info(self, robot: int) -> int:
        return self._fresh_state("krnx_GetCurErrorInfo", robot).error_code

    def get_cur_motion_data_ex(self, robot: int) -> MotionData:
        s = self._fresh_state("krnx_GetCurMotionDataEx", robot)
        return MotionData(s.ang, s.ang_ref, s.xyzoat, s.xyzoat_ref)

    def get_panel_info(self, robot: int) -> PanelInfo:
        p = self._fresh_state("krnx_GetPanelInfo", robot).panel
        return PanelInfo(error=bool(p & PANEL_ERROR), motor=bool(p & PANEL_MOTOR),
                         cycle=bool(p & PANEL_CYCLE), repeat=bool(p & PANEL_REPEAT),
                         run=not p & PANEL_HELD, trigger=True, teach_lock=False,
                         emergency=bool(p & PANEL_ESTOP))

    # --- plumbing ------------------------------------------------------------------------

    @staticmethod
    def _check_robot(function: str, robot: int) -> None:
        if robot != 0:
            raise KrnxError(function, KrnxCode.E_NOROBOT, f"robot {robot}")

    def _connected(self, function: str) -> socket.socket:
        if self._sock is None:
            raise KrnxError(function, KrnxCode.E_RT_NOTCONNECT, "the RTC link is closed")
        return self._sock

    def _lost(self) -> None:
        self.close()

    def _drain(self) -> None:
        """Read everything that has arrived, without blocking."""
        sock = self._sock
        if sock is None:
            return
        while True:
            try:
                data = sock.recv(65536, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._lost()
                return
            if not data:
                self._lost()
                return
            try:
                frames = self._reader.feed(data)
            except ProtocolError:
                self._lost()
                return
            for kind, payload in frames:
                if kind == STATE_FRAME:
                    self._state = StateFrame.unpack(payload)
                    self._state_received_ns = time.monotonic_ns()
                elif kind == JSON:
                    message = parse_json(payload)
                    self._responses[int(message.get("id", -1))] = message

    def _fresh_state(self, function: str, robot: int) -> StateFrame:
        self._check_robot(function, robot)
        with self._lock:
            self._drain()
            self._connected(function)
            state = self._state
            age = time.monotonic_ns() - self._state_received_ns
            if state is None or age > self.stale_after_ns:
                raise KrnxError(function, KrnxCode.E_RT_TIMEOUT,
                                f"no cyclic data from the controller for {age / 1e6:.1f} ms")
            return state

    def _wait_for_state(self) -> None:
        deadline = time.monotonic() + self.timeout
        while self._state is None:
            self._wait_readable("krnx_Open", deadline)

    def _wait_readable(self, function: str, deadline: float) -> None:
        sock = self._connected(function)
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise KrnxError(function, KrnxCode.E_TIMEOUT, f"no answer within {self.timeout} s")
        select.select([sock], [], [], remaining)
        self._drain()

    def _request(self, op: str, args: dict[str, Any]) -> Any:
        function = f"krnx_{op}"
        with self._lock:
            sock = self._connected(function)
            self._next_id += 1
            request_id = self._next_id
            try:
                sock.sendall(json_frame({"id": request_id, "op": op, "args": args}))
            except OSError as exc:
                self._lost()
                raise KrnxError(function, KrnxCode.E_SOCKWRITE, str(exc)) from None
            deadline = time.monotonic() + self.timeout
            while request_id not in self._responses:
                self._wait_readable(function, deadline)
            reply = self._responses.pop(request_id)
        check_return(function, int(reply.get("rc", KrnxCode.E_UNEXPECTED)),
                     int(reply.get("as_err", 0)), str(reply.get("detail", "")))
        return reply.get("result")
