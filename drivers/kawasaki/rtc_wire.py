"""Framing of the emulator's RTC endpoint (PROTOCOL.md, "Emulator RTC endpoint").

One TCP connection on loopback carries little-endian frames: a 3-byte header (u16 payload length,
u8 type) and the payload.

    'J'  JSON request or response (cold path: SetRtcInfo, Execute, XyzoatToJoint, …)
    'C'  compensation sample (client → emulator): u16 seq, u8 robot, 6 × f32 comp (rad)
    'S'  cyclic state (emulator → client, after every tick); see STATE below
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from typing import Any

from drivers.kawasaki.faults import ProtocolError

HEADER = struct.Struct("<HB")
COMP = struct.Struct("<HB6f")
# tick, t_ns, last_seq, buffer_length, rtc_switch, error_code, status_bits, underruns,
# ang[6], ang_ref[6], xyzoat[6], xyzoat_ref[6], panel flags
STATE = struct.Struct("<IqHHBiII6f6f6f6fB")

JSON, COMP_SAMPLE, STATE_FRAME = ord("J"), ord("C"), ord("S")
MAX_PAYLOAD = 16_384

PANEL_ESTOP, PANEL_HELD, PANEL_MOTOR, PANEL_REPEAT, PANEL_CYCLE, PANEL_ERROR = (
    1, 2, 4, 8, 16, 32)


def frame(kind: int, payload: bytes) -> bytes:
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"frame payload {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    return HEADER.pack(len(payload), kind) + payload


def json_frame(message: dict[str, Any]) -> bytes:
    return frame(JSON, json.dumps(message, separators=(",", ":")).encode())


def parse_json(payload: bytes) -> dict[str, Any]:
    try:
        message = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ProtocolError(f"RTC endpoint: bad JSON frame: {exc}") from None
    if not isinstance(message, dict):
        raise ProtocolError("RTC endpoint: JSON frame is not an object")
    return message


@dataclass(frozen=True, slots=True)
class StateFrame:
    tick: int
    t_ns: int
    last_seq: int
    buffer_length: int
    rtc_switch: bool
    error_code: int
    status_bits: int
    underruns: int
    ang: tuple[float, ...]
    ang_ref: tuple[float, ...]
    xyzoat: tuple[float, ...]
    xyzoat_ref: tuple[float, ...]
    panel: int

    def pack(self) -> bytes:
        return frame(STATE_FRAME, STATE.pack(
            self.tick & 0xFFFFFFFF, self.t_ns, self.last_seq, self.buffer_length,
            int(self.rtc_switch), self.error_code, self.status_bits, self.underruns,
            *self.ang, *self.ang_ref, *self.xyzoat, *self.xyzoat_ref, self.panel))

    @classmethod
    def unpack(cls, payload: bytes) -> StateFrame:
        if len(payload) != STATE.size:
            raise ProtocolError(f"state frame is {len(payload)} bytes, expected {STATE.size}")
        v = STATE.unpack(payload)
        return cls(tick=v[0], t_ns=v[1], last_seq=v[2], buffer_length=v[3],
                   rtc_switch=bool(v[4]), error_code=v[5], status_bits=v[6], underruns=v[7],
                   ang=v[8:14], ang_ref=v[14:20], xyzoat=v[20:26], xyzoat_ref=v[26:32],
                   panel=v[32])


class FrameReader:
    """Splits a byte stream into (type, payload) frames."""

    def __init__(self) -> None:
        self._buffer = bytearray()

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        self._buffer += data
        frames = []
        while len(self._buffer) >= HEADER.size:
            length, kind = HEADER.unpack_from(self._buffer)
            if length > MAX_PAYLOAD or kind not in (JSON, COMP_SAMPLE, STATE_FRAME):
                raise ProtocolError(f"RTC endpoint: bad frame header (type {kind}, {length} B)")
            end = HEADER.size + length
            if len(self._buffer) < end:
                break
            frames.append((kind, bytes(self._buffer[HEADER.size:end])))
            del self._buffer[:end]
        return frames
