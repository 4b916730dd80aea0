"""The emulator's side of the AS command channel: what labd_srv.as does on the F60.

Any number of clients, one thread each (`Listener`). Every request line gets exactly one reply
line (PROTOCOL.md). Fault injection: `garble(n)` sends n garbage replies, `drop_connections()`
cuts every client, `refuse(n)` closes the next n connections as soon as they are accepted.
"""

from __future__ import annotations

import contextlib
import math
import socket
import threading
import time
from collections.abc import Callable

from drivers.kawasaki.emulator.controller import (
    HOME_PROGRAM,
    RTC_PROGRAM,
    ControllerModel,
    RefusedError,
)
from drivers.kawasaki.emulator.listener import Listener
from drivers.kawasaki.protocol import (
    MAX_LINE,
    ErrorCode,
    Reply,
    Request,
    RequestError,
    parse_number,
    parse_request,
)

GARBAGE = b"\xff\xfe garbage \x00 not a reply\n"


class CommandServer(Listener):
    def __init__(self, model: ControllerModel, host: str = "127.0.0.1", port: int = 0,
                 clock: Callable[[], int] = time.monotonic_ns) -> None:
        super().__init__("emu-command", host, port)
        self.model = model
        self.clock = clock
        self._clients: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._garble = 0
        self.requests_served = 0

    # --- fault injection ---------------------------------------------------------------

    def garble(self, count: int = 1) -> None:
        with self._lock:
            self._garble += count

    def drop_connections(self) -> None:
        with self._lock:
            clients = list(self._clients)
        for client in clients:
            with contextlib.suppress(OSError):
                client.shutdown(socket.SHUT_RDWR)

    # --- serving -----------------------------------------------------------------------

    def _admit(self, client: socket.socket) -> None:
        with self._lock:
            self._clients.add(client)

    def _disconnect_all(self) -> None:
        self.drop_connections()

    def _serve(self, client: socket.socket) -> None:
        buffer = b""
        discarding = False  # inside an over-long line already answered: drop up to its LF
        try:
            while self._running:
                data = client.recv(4096)
                if not data:
                    return
                buffer += data
                if discarding:
                    if b"\n" not in buffer:
                        buffer = b""
                        continue
                    buffer = buffer.split(b"\n", 1)[1]
                    discarding = False
                while b"\n" in buffer:
                    line, buffer = buffer.split(b"\n", 1)
                    client.sendall(self._answer(line))
                if len(buffer) > MAX_LINE:  # an over-long line: one ERR 13, then resync at its LF
                    client.sendall(Reply(0, False, code=ErrorCode.TOO_LONG,
                                         message=f"line longer than {MAX_LINE} bytes").encode())
                    buffer, discarding = b"", True
        except OSError:
            return
        finally:
            with self._lock:
                self._clients.discard(client)
            client.close()

    def _answer(self, line: bytes) -> bytes:
        self.model.command_seen(self.clock())
        self.requests_served += 1
        with self._lock:
            garble = self._garble > 0
            self._garble -= garble
        if garble:
            return GARBAGE
        try:
            request = parse_request(line)
        except RequestError as exc:
            return Reply(exc.seq or 0, False, code=exc.code, message=exc.message).encode()
        try:
            fields = self._execute(request)
        except RequestError as exc:
            return Reply(request.seq, False, code=exc.code, message=exc.message).encode()
        except RefusedError as exc:
            return Reply(request.seq, False, code=ErrorCode.WRONG_STATE, message=str(exc)).encode()
        return Reply(request.seq, True, tuple(fields)).encode()

    def _execute(self, request: Request) -> list[str]:
        model, command, args = self.model, request.command, request.args
        if command == "PING":
            return ["PONG"]
        if command == "STATUS":
            return self._status()
        if command == "WHERE":
            return self._where()
        if command == "RESET":
            model.hold()
            time.sleep(model.config.hold_before_kill)  # labd_srv.as: MC HOLD, TWAIT 0.2, MC KILL
            model.reset()
        elif command == "ERESET":
            model.ereset()
        elif command == "HOME":
            model.execute(HOME_PROGRAM)
        elif command == "HOLD":
            model.hold()
        elif command == "GET":
            return [args[0], f"{self._variable(args[0]):.6g}"]
        elif command == "SET":
            self._variable(args[0])
            value = parse_number(args[1], args[0])
            if args[0] == "labd_hbtmo" and not 0 < value <= 600:
                raise RequestError(ErrorCode.BAD_ARGUMENT, f"labd_hbtmo = {value} not in (0, 600]")
            with model.lock:
                model.variables[args[0]] = value
            return [args[0], f"{value:.6g}"]
        elif command == "RTC":
            if args[0] == "START":
                model.execute(RTC_PROGRAM)
            else:
                # labd_srv.as: MC HOLD, TWAIT 0.2, MC KILL. The stream has ended and the arm is
                # settling onto its last compensated pose, which the model's HOLD (a brake
                # where the arm is now) would cut short, so only the wait is played here.
                time.sleep(model.config.hold_before_kill)
                model.rtc_stop()
        return []

    def _variable(self, name: str) -> float:
        with self.model.lock:
            if name not in self.model.variables:
                raise RequestError(ErrorCode.UNKNOWN_VARIABLE, f"no shared variable {name}")
            return self.model.variables[name]

    def _status(self) -> list[str]:
        m = self.model
        with m.lock:
            busy = m.program == HOME_PROGRAM and not m.held
            return [f"mode={'REPEAT' if m.repeat else 'TEACH'}", f"motor={int(m.motor_on)}",
                    f"estop={int(m.estop)}", f"hold={int(m.held)}", f"error={m.error_code}",
                    f"rtc={int(m.rtc_switch)}", f"prog={m.program or '-'}", f"busy={int(busy)}"]

    def _where(self) -> list[str]:
        with self.model.lock:
            joints = self.model.servo.position.copy()
        pose = self.model.arm.forward(joints)
        values = [*pose.to_xyzoat_mm_deg(), *(math.degrees(j) for j in joints)]
        return [f"{v:.4f}" for v in values]
