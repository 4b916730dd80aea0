"""JSON-RPC 2.0 as labd speaks it: parsing a request frame, error codes, and replies.

One ZeroMQ message frame carries one request object (batches are refused). The frame is checked
for size before it is decoded, must be strict UTF-8 and strict JSON: NaN, Infinity and numbers
that overflow to infinity are refused, though Python's `json` would accept them. Params are by
name (an object) and are validated by the method's pydantic model (`labd.api.params`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, JsonValue, ValidationError


class ErrorCode(IntEnum):
    """Stable error codes: the JSON-RPC 2.0 ones, then labd's application codes."""

    PARSE_ERROR = -32700
    INVALID_REQUEST = -32600
    METHOD_NOT_FOUND = -32601
    INVALID_PARAMS = -32602
    INTERNAL_ERROR = -32603
    NOT_FOUND = -32001
    CONFLICT = -32002
    PAYLOAD_TOO_LARGE = -32003
    FORBIDDEN = -32004


RequestId = int | str | None


class RpcError(Exception):
    """An error reply: `code`, a human `message` naming the field, and optional `data`."""

    def __init__(self, code: ErrorCode, message: str, data: JsonValue = None, *,
                 request_id: RequestId = None) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.data = data
        self.request_id = request_id

    def to_json(self) -> dict[str, JsonValue]:
        error: dict[str, JsonValue] = {"code": int(self.code), "message": self.message}
        if self.data is not None:
            error["data"] = self.data
        return error


@dataclass(frozen=True)
class Request:
    method: str
    params: dict[str, Any]
    id: RequestId
    is_notification: bool = False


class _Envelope(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid")

    jsonrpc: Literal["2.0"]
    method: str = Field(min_length=1, max_length=100)
    params: dict[str, Any] = Field(default_factory=dict)
    id: int | str | None = None


def _reject_constant(token: str) -> float:
    raise ValueError(f"{token} is not valid JSON")


def _finite_float(token: str) -> float:
    value = float(token)
    if not math.isfinite(value):
        raise ValueError(f"number {token[:40]} overflows a double")
    return value


def parse_request(raw: bytes, max_bytes: int) -> Request:
    """Decode and check one request frame; raises `RpcError` (with the id, once it is known)."""
    if len(raw) > max_bytes:
        raise RpcError(ErrorCode.PAYLOAD_TOO_LARGE,
                       f"request is {len(raw)} bytes, more than the limit of {max_bytes} bytes",
                       {"size": len(raw), "limit": max_bytes})
    try:
        text = raw.decode("utf-8")
        document = json.loads(text, parse_constant=_reject_constant, parse_float=_finite_float)
    except UnicodeDecodeError as exc:
        raise RpcError(ErrorCode.PARSE_ERROR,
                       f"request is not UTF-8 (invalid byte at offset {exc.start})") from None
    except (ValueError, RecursionError) as exc:
        raise RpcError(ErrorCode.PARSE_ERROR,
                       f"request is not valid JSON: {str(exc)[:200]}") from None

    if isinstance(document, list):
        raise RpcError(ErrorCode.INVALID_REQUEST,
                       "batch requests are not supported; send one request object per message")
    if not isinstance(document, dict):
        raise RpcError(ErrorCode.INVALID_REQUEST,
                       f"a request must be a JSON object, got {type(document).__name__}")
    request_id = _usable_id(document.get("id"))
    if "params" in document and not isinstance(document["params"], dict):
        # null included: "no params" is said by leaving the member out (JSON-RPC 2.0 §4.2).
        given = "an array" if isinstance(document["params"], list) else (
            "null" if document["params"] is None else type(document["params"]).__name__)
        raise RpcError(ErrorCode.INVALID_PARAMS,
                       f"params must be an object of named parameters (or left out), not {given}",
                       request_id=request_id)
    try:
        envelope = _Envelope.model_validate(document)
    except ValidationError as exc:
        raise RpcError(ErrorCode.INVALID_REQUEST, f"invalid request: {summarise(exc)}",
                       error_list(exc), request_id=request_id) from None
    return Request(method=envelope.method, params=envelope.params, id=envelope.id,
                   is_notification="id" not in document)


def _usable_id(value: Any) -> RequestId:
    # Echo the id in an error reply only if it is a legal id; otherwise the reply's id is null.
    if isinstance(value, str) or (isinstance(value, int) and not isinstance(value, bool)):
        return value
    return None


def location(loc: tuple[int | str, ...]) -> str:
    """A pydantic error location as a path: ("recipe", "a", 12) → "recipe.a[12]"."""
    path = ""
    for part in loc:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    return _clip(path or "params")


def _clip(text: str, limit: int = 200) -> str:
    # A deeply nested bad value has a very long path; its two ends say where it is.
    return text if len(text) <= limit else f"{text[:limit // 2]}…{text[-limit // 2:]}"


def error_list(exc: ValidationError, prefix: tuple[int | str, ...] = ()) -> list[JsonValue]:
    """The pydantic errors as [{"loc": "recipe.a[12]", "msg": …, "type": …}], at most 20."""
    return [{"loc": location(prefix + tuple(e["loc"])), "msg": _clip(e["msg"], 500),
             "type": e["type"]}
            for e in exc.errors(include_url=False, include_input=False)[:20]]


def summarise(exc: ValidationError, prefix: tuple[int | str, ...] = ()) -> str:
    """One line naming the first bad field: "recipe.a[12]: a[12] = 4.1 exceeds … (and 2 more)"."""
    errors = exc.errors(include_url=False, include_input=False)
    first = errors[0]
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{location(prefix + tuple(first['loc']))}: {_clip(first['msg'], 500)}{more}"


def dumps(message: Any) -> bytes:
    """Strict JSON bytes; non-finite floats (which JSON cannot carry) become null."""
    try:
        text = json.dumps(message, allow_nan=False, ensure_ascii=False, separators=(",", ":"))
    except ValueError:
        text = json.dumps(_finite(message), allow_nan=False, ensure_ascii=False,
                          separators=(",", ":"))
    return text.encode()


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _finite(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(item) for item in value]
    return value


def result_reply(request_id: RequestId, result: Any) -> bytes:
    return dumps({"jsonrpc": "2.0", "id": request_id, "result": result})


def error_reply(request_id: RequestId, error: RpcError) -> bytes:
    return dumps({"jsonrpc": "2.0", "id": request_id, "error": error.to_json()})
