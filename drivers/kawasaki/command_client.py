"""Asyncio client of the AS command channel (PROTOCOL.md), with timeouts, heartbeat and backoff.

One request is in flight at a time. A reply that is late, garbled or carries the wrong seq is a
protocol fault: the connection is dropped at once (so a stale reply can never be read as the
answer to a later request) and the next request reconnects, with exponential backoff. Requests are
not retried automatically: HOME or RTC START must not run twice behind the caller's back.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from dataclasses import dataclass

import structlog

from drivers.kawasaki.faults import (
    CommandRejectedError,
    CommandTimeoutError,
    KawasakiError,
    LinkDownError,
    ProtocolError,
)
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.protocol import (
    MAX_LINE,
    SEQ_MODULO,
    Reply,
    make_request,
    parse_number,
    parse_reply,
)

log = structlog.get_logger(__name__)


@dataclass(frozen=True)
class Backoff:
    """Reconnect delays: initial, ×factor after each failure, capped at maximum (s)."""

    initial: float = 0.05
    factor: float = 2.0
    maximum: float = 2.0

    def delays(self) -> list[float]:
        """The delays up to and including the first one at the cap."""
        out, delay = [], self.initial
        while delay < self.maximum:
            out.append(delay)
            delay *= self.factor
        return [*out, self.maximum]


@dataclass(frozen=True)
class ControllerStatus:
    """The STATUS reply: panel state, error code and the running program."""

    mode: str  # REPEAT or TEACH
    motor_on: bool
    estop: bool
    held: bool  # RUN/HOLD switch at HOLD, or the program was held
    error_code: int  # 0 when there is no error
    rtc: bool  # the RTC switch
    program: str  # the robot program running, '-' for none
    busy: bool  # a HOME motion is running

    @classmethod
    def from_reply(cls, reply: Reply) -> ControllerStatus:
        kv = reply.key_values()
        try:
            return cls(mode=kv["mode"], motor_on=_flag(kv["motor"]), estop=_flag(kv["estop"]),
                       held=_flag(kv["hold"]), error_code=int(kv["error"]),
                       rtc=_flag(kv["rtc"]), program=kv["prog"], busy=_flag(kv["busy"]))
        except (KeyError, ValueError) as exc:
            raise ProtocolError(f"STATUS reply is missing or has a bad field: {exc}") from None

    def problems(self) -> list[str]:
        """What keeps the robot from moving, each as an instruction to the operator."""
        out = []
        if self.estop:
            out.append("release the emergency stop, then send ERESET")
        if self.error_code:
            out.append(f"clear controller error {self.error_code} (ERESET) and check the pendant")
        if not self.motor_on:
            out.append("switch the motor power on")
        if self.mode != "REPEAT":
            out.append("set the TEACH/REPEAT switch to REPEAT")
        if self.held:
            out.append("set RUN/HOLD to RUN (or RESET the held program)")
        return out


def _flag(text: str) -> bool:
    if text not in ("0", "1"):
        raise ValueError(f"flag {text!r} is not 0 or 1")
    return text == "1"


class CommandClient:
    """The asyncio side of the command channel. Use `async with CommandClient(...)`."""

    def __init__(self, host: str, port: int, *, timeout: float = 1.0,
                 heartbeat_interval: float = 0.5, backoff: Backoff = Backoff(),
                 connect_attempts: int = 6) -> None:
        if not 0 < port < 65536:
            raise ValueError(f"port = {port} must be in 1…65535")
        if not (math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"timeout = {timeout} s must be > 0")
        if connect_attempts < 1:
            raise ValueError(f"connect_attempts = {connect_attempts} must be ≥ 1")
        self.host, self.port = host, port
        self.timeout = timeout
        self.heartbeat_interval = heartbeat_interval
        self.backoff = backoff
        self.connect_attempts = connect_attempts
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._lock = asyncio.Lock()
        self._seq = 0
        self._heartbeat: asyncio.Task[None] | None = None
        self.reconnects = 0  # successful connections after the first
        self.protocol_errors = 0
        self._ever_connected = False

    async def __aenter__(self) -> CommandClient:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def connected(self) -> bool:
        return self._writer is not None and not self._writer.is_closing()

    async def connect(self) -> None:
        """Connect (with backoff) and start the heartbeat; LinkDownError after the attempts."""
        async with self._lock:
            await self._ensure_connected()
        if self.heartbeat_interval > 0 and self._heartbeat is None:
            self._heartbeat = asyncio.create_task(self._beat(), name="kawasaki-heartbeat")

    async def close(self) -> None:
        if self._heartbeat is not None:
            self._heartbeat.cancel()
            # wait(), not await: awaiting the cancelled task raises CancelledError, and
            # suppressing that would also swallow a cancellation of close() itself.
            await asyncio.wait([self._heartbeat])
            self._heartbeat = None
        await self._drop()

    async def request(self, command: str, *args: str) -> Reply:
        """Send one request and return its OK reply; ERR raises CommandRejectedError."""
        async with self._lock:
            await self._ensure_connected()
            assert self._reader is not None and self._writer is not None
            seq = self._seq
            self._seq = (self._seq + 1) % SEQ_MODULO
            line = make_request(seq, command, *args).encode()
            try:
                self._writer.write(line)
                await asyncio.wait_for(self._writer.drain(), self.timeout)
                raw = await asyncio.wait_for(self._reader.readuntil(b"\n"), self.timeout)
                reply = parse_reply(raw)
                if reply.seq != seq:
                    raise ProtocolError(f"reply seq {reply.seq} does not match request seq {seq}")
            except TimeoutError:
                await self._drop()
                raise CommandTimeoutError(
                    f"no reply to {command} within {self.timeout} s from {self.host}:{self.port};"
                    " the link was reset (check the AS server program labd_srv is running)"
                ) from None
            except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, ValueError,
                    ProtocolError) as exc:
                self.protocol_errors += 1
                await self._drop()
                if isinstance(exc, asyncio.IncompleteReadError) and not exc.partial:
                    raise LinkDownError(
                        f"controller closed the command link during {command}") from None
                raise ProtocolError(f"bad reply to {command}: {exc}; the link was reset") from None
            except OSError as exc:
                await self._drop()
                raise LinkDownError(f"command link lost during {command}: {exc}") from None
        if not reply.ok:
            raise CommandRejectedError(command, reply.code, reply.message)
        return reply

    # --- typed commands ----------------------------------------------------------------

    async def ping(self) -> None:
        await self.request("PING")

    async def status(self) -> ControllerStatus:
        return ControllerStatus.from_reply(await self.request("STATUS"))

    async def where(self) -> tuple[Pose, tuple[float, ...]]:
        """Current pose and joint angles (rad), from the AS `WHERE` (mm and degrees)."""
        reply = await self.request("WHERE")
        if len(reply.fields) != 12:
            raise ProtocolError(f"WHERE reply has {len(reply.fields)} fields, expected 12")
        try:
            values = [parse_number(f, "WHERE field") for f in reply.fields]
        except ValueError as exc:
            raise ProtocolError(str(exc)) from None
        return Pose.from_xyzoat_mm_deg(values[:6]), tuple(math.radians(v) for v in values[6:])

    async def reset(self) -> None:
        await self.request("RESET")

    async def ereset(self) -> None:
        await self.request("ERESET")

    async def home(self) -> None:
        await self.request("HOME")

    async def hold(self) -> None:
        await self.request("HOLD")

    async def get(self, name: str) -> float:
        reply = await self.request("GET", name)
        if len(reply.fields) != 2 or reply.fields[0] != name:
            raise ProtocolError(f"GET {name} reply {reply.fields!r} is not '<name> <value>'")
        try:
            return parse_number(reply.fields[1], name)
        except ValueError as exc:
            raise ProtocolError(str(exc)) from None

    async def set(self, name: str, value: float) -> None:
        if not math.isfinite(value):
            raise ValueError(f"{name} = {value} must be finite")
        await self.request("SET", name, f"{value:.6g}")

    async def rtc_start(self) -> None:
        await self.request("RTC", "START")

    async def rtc_stop(self) -> None:
        await self.request("RTC", "STOP")

    # --- connection management ---------------------------------------------------------

    async def _ensure_connected(self) -> None:
        if self.connected:
            return
        last_error: Exception | None = None
        delays = self.backoff.delays()
        for attempt in range(self.connect_attempts):
            try:
                self._reader, self._writer = await asyncio.wait_for(
                    asyncio.open_connection(self.host, self.port, limit=MAX_LINE + 2),
                    self.timeout)
            except (OSError, TimeoutError) as exc:
                last_error = exc
                await asyncio.sleep(delays[min(attempt, len(delays) - 1)])
                continue
            if self._ever_connected:
                self.reconnects += 1
                log.info("kawasaki.command.reconnected", host=self.host, port=self.port,
                         attempt=attempt + 1)
            self._ever_connected = True
            return
        raise LinkDownError(
            f"cannot reach the AS command server at {self.host}:{self.port} after"
            f" {self.connect_attempts} attempts ({last_error}); check the cable, the controller's"
            " IP address and that the PC program labd_srv is running")

    async def _drop(self) -> None:
        writer, self._reader, self._writer = self._writer, None, None
        if writer is not None:
            writer.close()
            # Only the peer's errors: a cancellation must reach the caller. Swallowed here, it
            # left a heartbeat cancelled mid-drop looping on, and close(), which waits for it,
            # never returned: a daemon that did not stop on SIGTERM.
            with contextlib.suppress(OSError):
                await writer.wait_closed()

    async def _beat(self) -> None:
        """PING when idle, so the AS server's heartbeat timeout never holds a healthy robot."""
        while True:
            await asyncio.sleep(self.heartbeat_interval)
            if self._lock.locked():
                continue
            try:
                await self.ping()
            except KawasakiError as exc:
                log.warning("kawasaki.command.heartbeat_failed", error=str(exc))
