"""Codec of the AS command channel (PROTOCOL.md, "Command channel").

One request line, one reply line, ASCII, LF-terminated, shorter than 255 bytes (the AS string
limit) including the terminator:

    request:  LABD1 <seq> <COMMAND> [<arg> ...]
    reply:    LABD1 <seq> OK [<field> ...]
              LABD1 <seq> ERR <code> <message ...>

`seq` is 0…9999 and wraps; a reply echoes its request's seq. Tokens are separated by one space
and are printable ASCII without spaces. The parsers reject anything else with `ProtocolError`
(client side) or `RequestError` (server side), so a garbled line can never be mistaken for a reply.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from enum import IntEnum

from drivers.kawasaki.faults import ProtocolError

VERSION = "LABD1"
MAX_LINE = 254  # bytes including the LF; AS strings hold at most 255 characters
SEQ_MODULO = 10_000
TERMINATOR = b"\n"

_TOKEN = re.compile(r"[\x21-\x7e]+")
VARIABLE_NAME = re.compile(r"[a-z][a-z0-9_]{0,14}")  # AS variable names: at most 15 characters


class ErrorCode(IntEnum):
    """The `<code>` of an ERR reply."""

    SYNTAX = 10  # not a LABD1 line, bad seq, bad token
    UNKNOWN_COMMAND = 11
    BAD_ARGUMENT = 12
    TOO_LONG = 13
    WRONG_STATE = 20  # E-stop, error, motors off, RTC already running, …
    BUSY = 21  # a motion (HOME) is still running
    AS_ERROR = 30  # the AS system refused; the message carries the AS error code
    UNKNOWN_VARIABLE = 31


# command -> allowed argument counts
COMMANDS: dict[str, tuple[int, ...]] = {
    "PING": (0,),
    "STATUS": (0,),
    "WHERE": (0,),
    "RESET": (0,),
    "ERESET": (0,),
    "HOME": (0,),
    "HOLD": (0,),
    "GET": (1,),
    "SET": (2,),
    "RTC": (1,),
}
RTC_ACTIONS = ("START", "STOP")


class RequestError(ValueError):
    """A request line the server must answer with ERR `code`."""

    def __init__(self, code: ErrorCode, message: str, seq: int | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.seq = seq


@dataclass(frozen=True, slots=True)
class Request:
    seq: int
    command: str
    args: tuple[str, ...] = ()

    def encode(self) -> bytes:
        line = " ".join((VERSION, str(self.seq), self.command, *self.args)).encode("ascii")
        line += TERMINATOR
        if len(line) > MAX_LINE:
            raise ValueError(f"request is {len(line)} bytes, longer than MAX_LINE = {MAX_LINE}")
        return line


@dataclass(frozen=True, slots=True)
class Reply:
    seq: int
    ok: bool
    fields: tuple[str, ...] = ()
    code: int = 0
    message: str = ""

    def encode(self) -> bytes:
        if self.ok:
            parts = (VERSION, str(self.seq), "OK", *self.fields)
        else:
            parts = (VERSION, str(self.seq), "ERR", str(int(self.code)), *self.message.split())
        line = " ".join(parts).encode("ascii", errors="replace")[: MAX_LINE - 1]
        return line + TERMINATOR

    def key_values(self) -> dict[str, str]:
        """The `key=value` fields of an OK reply (STATUS)."""
        out: dict[str, str] = {}
        for field in self.fields:
            key, sep, value = field.partition("=")
            if not sep or not key:
                raise ProtocolError(f"reply field {field!r} is not key=value")
            out[key] = value
        return out


def make_request(seq: int, command: str, *args: str) -> Request:
    """A validated request; raises ValueError naming the bad part."""
    if not 0 <= seq < SEQ_MODULO:
        raise ValueError(f"seq = {seq} must be in 0…{SEQ_MODULO - 1}")
    request = Request(seq, command, tuple(args))
    _validate_request(request)
    request.encode()  # length check
    return request


def parse_request(line: bytes) -> Request:
    """Decode one request line (with or without its terminator); raises RequestError."""
    if len(line) > MAX_LINE:
        raise RequestError(ErrorCode.TOO_LONG, f"line is {len(line)} bytes, limit {MAX_LINE}")
    tokens = _tokens(line, RequestError(ErrorCode.SYNTAX, "line is not printable ASCII"))
    if len(tokens) < 3 or tokens[0] != VERSION:
        raise RequestError(ErrorCode.SYNTAX, f"expected '{VERSION} <seq> <COMMAND> …'")
    seq = _parse_seq(tokens[1])
    if seq is None:
        raise RequestError(ErrorCode.SYNTAX, f"seq {tokens[1][:12]!r} is not 0…{SEQ_MODULO - 1}")
    request = Request(seq, tokens[2], tuple(tokens[3:]))
    try:
        _validate_request(request)
    except RequestError as exc:
        exc.seq = seq
        raise
    return request


def parse_reply(line: bytes) -> Reply:
    """Decode one reply line; raises ProtocolError on anything that is not a LABD1 reply."""
    if len(line) > MAX_LINE:
        raise ProtocolError(f"reply is {len(line)} bytes, longer than {MAX_LINE}")
    tokens = _tokens(line, ProtocolError(f"reply is not printable ASCII: {line[:40]!r}"))
    if len(tokens) < 3 or tokens[0] != VERSION:
        raise ProtocolError(f"reply does not start with '{VERSION} <seq> OK|ERR': {line[:40]!r}")
    seq = _parse_seq(tokens[1])
    if seq is None:
        raise ProtocolError(f"reply seq {tokens[1][:12]!r} is not 0…{SEQ_MODULO - 1}")
    status = tokens[2]
    if status == "OK":
        return Reply(seq, True, tuple(tokens[3:]))
    if status == "ERR":
        if len(tokens) < 4 or not tokens[3].isdigit():
            raise ProtocolError(f"ERR reply without a numeric code: {line[:40]!r}")
        return Reply(seq, False, (), int(tokens[3]), " ".join(tokens[4:]))
    raise ProtocolError(f"reply status {status[:12]!r} is neither OK nor ERR")


def parse_number(token: str, what: str) -> float:
    """A finite number from a reply or request field; ValueError names `what`."""
    try:
        value = float(token)
    except ValueError:
        raise ValueError(f"{what} = {token[:20]!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{what} = {token!r} is not finite")
    return value


def _tokens(line: bytes, error: Exception) -> list[str]:
    if line.endswith(b"\n"):
        line = line[:-1]
    if line.endswith(b"\r"):
        line = line[:-1]
    try:
        text = line.decode("ascii")
    except UnicodeDecodeError:
        raise error from None
    tokens = text.split(" ")
    if not all(_TOKEN.fullmatch(t) for t in tokens):
        raise error
    return tokens


def _parse_seq(token: str) -> int | None:
    if not token.isdigit() or len(token) > 4:
        return None
    return int(token)


def _validate_request(request: Request) -> None:
    counts = COMMANDS.get(request.command)
    if counts is None:
        raise RequestError(ErrorCode.UNKNOWN_COMMAND, f"unknown command {request.command[:16]}")
    if len(request.args) not in counts:
        raise RequestError(ErrorCode.BAD_ARGUMENT, f"{request.command} takes {counts[0]}"
                           f" argument(s), got {len(request.args)}")
    for arg in request.args:
        if not _TOKEN.fullmatch(arg):
            raise RequestError(ErrorCode.SYNTAX, f"argument {arg[:16]!r} is not a token")
    if request.command == "RTC" and request.args[0] not in RTC_ACTIONS:
        raise RequestError(ErrorCode.BAD_ARGUMENT,
                           f"RTC takes START or STOP, got {request.args[0][:8]}")
    if request.command in ("GET", "SET") and not VARIABLE_NAME.fullmatch(request.args[0]):
        raise RequestError(ErrorCode.BAD_ARGUMENT,
                           f"variable name {request.args[0][:16]!r} must match"
                           f" {VARIABLE_NAME.pattern}")
    if request.command == "SET":
        try:
            parse_number(request.args[1], request.args[0])
        except ValueError as exc:
            raise RequestError(ErrorCode.BAD_ARGUMENT, str(exc)) from None
