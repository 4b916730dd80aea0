"""The emulator's RTC endpoint: what libkrnx talks to on a real F60 (PROTOCOL.md).

One client at a time on loopback TCP (a new connection replaces the old one). The reader thread
answers JSON requests and queues compensation samples; the tick thread also takes whatever has
arrived before each tick (`receive_pending()`), as a real controller reads the wire in its own
cycle, so a sample that has arrived is in the FIFO however late the reader thread is scheduled.
The tick thread calls `publish()` with the cyclic state after every tick, and must never block on
it: the real controller sends cyclic data over UDP, whatever the client does. So nothing is
written with a blocking send; bytes the socket cannot take yet wait in a buffer, and while any
wait, a new cyclic frame is dropped (`cyclic_dropped`), as a datagram to a client that does not
read would be. Replies are never dropped. The last two minutes of
samples received are recorded with their arrival times, so tests can prove what was (and was not)
sent.
"""

from __future__ import annotations

import contextlib
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.kawasaki.emulator.controller import (
    AXES,
    ControllerModel,
    CyclicState,
    RefusedError,
)
from drivers.kawasaki.emulator.listener import Listener
from drivers.kawasaki.faults import KinematicsError, ProtocolError
from drivers.kawasaki.krnx_codes import CyclicKind, KrnxCode
from drivers.kawasaki.pose import Pose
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
    FrameReader,
    StateFrame,
    json_frame,
    parse_json,
)


@dataclass(frozen=True, slots=True)
class ReceivedSample:
    seq: int
    t_ns: int  # host monotonic arrival time
    comp: tuple[float, ...]


NO_POSE = (0.0,) * 6


def state_frame(state: CyclicState, kind: int = CyclicKind.LEGACY) -> StateFrame:
    """The cyclic packet for `state`, with the tool pose only if `kind` asks for it (as libkrnx
    fills TKrnxCurMotionDataEx.xyzoat only for KRNX_CYC_KIND_XYZOAT)."""
    p = state.panel
    panel = (PANEL_ESTOP * p.estop | PANEL_HELD * p.held | PANEL_MOTOR * p.motor_on
             | PANEL_REPEAT * p.repeat | PANEL_CYCLE * p.cycle | PANEL_ERROR * p.error)
    with_pose = bool(kind & CyclicKind.XYZOAT)
    return StateFrame(state.tick, state.t_ns, state.last_seq, state.buffer_length,
                      state.rtc_switch, state.error_code, state.status_bits, state.underruns,
                      state.ang, state.ang_ref, state.xyzoat if with_pose else NO_POSE,
                      state.xyzoat_ref if with_pose else NO_POSE, panel)


# Two minutes of samples at 4 ms: longer than any test's trial, and bounded, so that an emulator
# serving a simulated night does not hold every sample it was ever sent (the soak benchmark saw
# the daemon's memory climb with an unbounded log).
RECEIVED_LOG_SAMPLES = 30_000


class RtcServer(Listener):
    def __init__(self, model: ControllerModel, host: str = "127.0.0.1", port: int = 0,
                 clock: Callable[[], int] = time.monotonic_ns) -> None:
        super().__init__("emu-rtc", host, port)
        self.model = model
        self.clock = clock
        self._client: socket.socket | None = None
        self._reader = FrameReader()
        self._send_lock = threading.Lock()
        self._unsent = bytearray()  # bytes for the client that its socket could not take yet
        self.cyclic_dropped = 0  # cyclic frames not sent: the client was not reading
        # held while frames are read and applied, and by drop_link: a sample is either applied
        # (and recorded) before the drop, or discarded with the dropped connection; reading under
        # it keeps the two readers (reader thread, tick thread) from reordering the byte stream
        self._receive_lock = threading.Lock()
        self.received: deque[ReceivedSample] = deque(maxlen=RECEIVED_LOG_SAMPLES)
        self.link_drops: list[int] = []  # monotonic ns of every injected drop
        self.cyclic_kind = int(CyclicKind.LEGACY)  # per connection, the library's default

    def drop_link(self) -> None:
        """Cut the client's connection now (the cable is pulled)."""
        with self._receive_lock:
            self.link_drops.append(self.clock())
            self._disconnect()

    @property
    def connected(self) -> bool:
        return self._client is not None

    def publish(self, state: CyclicState) -> None:
        client = self._client
        if client is not None:
            self._send(client, state_frame(state, self.cyclic_kind).pack(), droppable=True)

    def _send(self, client: socket.socket, frame: bytes = b"", *, droppable: bool) -> None:
        """Queue `frame` for `client` and write what its socket takes now, without blocking (an
        empty frame only flushes). A droppable (cyclic) frame is dropped while older bytes wait:
        an EmulatorKrnx client reads only inside its calls, so an idle one stops reading, and a
        blocking send would freeze the tick thread (seen after two idle minutes)."""
        lost = False
        with self._send_lock:
            if self._client is not client:
                return
            try:
                if droppable and not self._flush(client):
                    self.cyclic_dropped += 1
                    return
                self._unsent += frame
                self._flush(client)
            except OSError:
                lost = True
        if lost:
            self._disconnect(client)

    def _flush(self, client: socket.socket) -> bool:
        """Write unsent bytes until the socket would block (call with the send lock held);
        whether all went."""
        while self._unsent:
            try:
                sent = client.send(self._unsent, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return False
            del self._unsent[:sent]
        return True

    def _disconnect(self, only: socket.socket | None = None) -> None:
        with self._send_lock:
            client = self._client
            if client is None or (only is not None and client is not only):
                return
            self._client = None
            self._unsent.clear()
        with contextlib.suppress(OSError):
            client.shutdown(socket.SHUT_RDWR)
        client.close()

    def _admit(self, client: socket.socket) -> None:
        """One client at a time: a new connection replaces the old one."""
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._disconnect()
        with self._receive_lock, self._send_lock:
            self._client, self._reader = client, FrameReader()
            self.cyclic_kind = int(CyclicKind.LEGACY)

    def _disconnect_all(self) -> None:
        self._disconnect()

    def receive_pending(self) -> None:
        """Apply every frame that has arrived, without waiting (the tick thread, before a tick)."""
        client = self._client
        if client is not None:
            self._receive(client)

    def _serve(self, client: socket.socket) -> None:
        try:
            while self._running and self._client is client:
                readable, _, _ = select.select([client], [], [], 0.1)
                if readable and not self._receive(client):
                    break
                self._send(client, droppable=False)  # a reply left over while ticks are stalled
        except (OSError, ValueError):  # closed under select by a drop
            pass
        self._disconnect(client)

    def _receive(self, client: socket.socket) -> bool:
        """Read and apply what has arrived from `client`; False once it is gone."""
        with self._receive_lock:
            if self._client is not client:
                return False  # dropped: what was still in flight never reached the controller
            try:
                while True:
                    try:
                        data = client.recv(65536, socket.MSG_DONTWAIT)
                    except (BlockingIOError, InterruptedError):
                        return True
                    if not data:
                        break
                    for kind, payload in self._reader.feed(data):
                        if kind == COMP_SAMPLE:
                            self._sample(payload)
                        elif kind == JSON:
                            reply = self._request(parse_json(payload))
                            self._send(client, json_frame(reply), droppable=False)
            except (OSError, ProtocolError):
                pass
        self._disconnect(client)
        return False

    def _sample(self, payload: bytes) -> None:
        if len(payload) != COMP.size:
            raise ProtocolError(f"compensation frame is {len(payload)} bytes, not {COMP.size}")
        seq, robot, *comp = COMP.unpack(payload)
        self.received.append(ReceivedSample(seq, self.clock(), tuple(comp)))
        if robot == 0:
            self.model.push_comp(seq, np.array(comp, dtype=float))

    def _request(self, message: dict[str, Any]) -> dict[str, Any]:
        reply: dict[str, Any] = {"id": message.get("id"), "rc": int(KrnxCode.NOERROR), "as_err": 0}
        try:
            op = str(message.get("op"))
            args = message.get("args") or {}
            if not isinstance(args, dict):
                raise ValueError("args must be an object")
            if int(args.get("robot", 0)) != 0:
                reply["rc"] = int(KrnxCode.E_NOROBOT)
                return reply
            reply["result"] = self._operation(op, args)
        except RefusedError as exc:
            reply.update(rc=int(KrnxCode.E_ASERROR), as_err=-1, detail=str(exc))
        except KinematicsError as exc:
            reply.update(rc=int(KrnxCode.E_CANNOTCAL), detail=str(exc))
        except (ValueError, TypeError, KeyError) as exc:
            reply.update(rc=int(KrnxCode.E_BADARGS), detail=str(exc))
        return reply

    def _path_to_joint(self, path: list[Any], old_joint: Any) -> dict[str, Any]:
        """IK pose by pose, each seeded with the previous solution; the solved prefix and the
        reason the first unsolvable pose failed (None if all were solved)."""
        joints: list[list[float]] = []
        previous = old_joint
        for xyzoat in path:
            try:
                previous = list(self.model.arm.inverse(Pose.from_krnx(xyzoat), near=previous))
            except KinematicsError as exc:
                return {"joints": joints, "failed": str(exc)}
            joints.append(previous)
        return {"joints": joints, "failed": None}

    def _operation(self, op: str, args: dict[str, Any]) -> Any:
        m = self.model
        if op == "hello":
            return {"axes": AXES, "cycle_ms": round(m.config.cycle * 1000)}
        if op == "set_rt_cyclic_data_kind":
            kind = int(args["kind"])
            if not 0 <= kind <= CyclicKind.SUPPORTED:
                raise ValueError(f"cyclic kind 0x{kind:X} has bits beyond"
                                 f" 0x{CyclicKind.SUPPORTED:X}")
            self.cyclic_kind = kind
        elif op == "get_rt_cyclic_data_kind":
            return [self.cyclic_kind, self.cyclic_kind]
        elif op == "get_robot_name":
            return m.config.robot_name
        elif op == "exec_mon":
            return m.monitor(str(args["command"]))
        elif op == "set_rtc_info":
            m.set_rtc_info(int(args["cyc"]), int(args["buf"]), int(args["interpolation"]))
        elif op == "set_rtc_comp_mask":
            m.set_comp_mask(int(args["mask"]))
        elif op == "old_comp_clear":
            m.old_comp_clear()
        elif op == "get_rtc_comp_limit":
            return [m.config.comp_step_limit] * AXES
        elif op == "xyzoat_to_joint":
            joints = m.arm.inverse(Pose.from_krnx(args["xyzoat"]), near=args["old_joint"])
            return list(joints)
        elif op == "joint_to_xyzoat":
            return list(m.arm.forward(args["joint"]).to_krnx())
        elif op == "path_to_joint":
            return self._path_to_joint(args["path"], args["old_joint"])
        elif op == "joints_to_xyzoat":
            return [list(m.arm.forward(joint).to_krnx()) for joint in args["joints"]]
        elif op == "execute":
            m.execute(str(args["program"]))
        elif op == "ereset":
            m.ereset()
        elif op == "hold":
            m.hold()
        elif op == "kill":
            m.kill()
        else:
            raise ValueError(f"unknown operation {op!r}")
        return None
