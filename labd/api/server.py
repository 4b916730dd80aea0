"""The JSON-RPC server: a ROUTER socket on `zmq.asyncio`, answering one request at a time.

REQ clients send [identity, "", request]; DEALER clients send [identity, request] or the same
with the empty delimiter. The reply goes back with the same envelope. Requests are answered in
arrival order, so two calls from one client act in the order they were sent. Nothing a client
sends can stop the loop: every failure becomes an error reply (or, for a notification, a log
line).
"""

from __future__ import annotations

import asyncio

import structlog
import zmq
import zmq.asyncio

from labd.api.handlers import Handlers
from labd.api.protocol import (
    ErrorCode,
    RpcError,
    error_reply,
    parse_request,
    result_reply,
)

log = structlog.get_logger("labd.api")

OFF_LOOP_BYTES = 64 * 1024
"""Frames larger than this are parsed on a worker thread. A 60 s recipe is about 1 MB of JSON and
takes tens of ms to parse; the float hook runs Python code, so the loop gets the GIL in between."""


class ApiServer:
    """Serves `handlers` on a bound ROUTER socket (see `labd.api.sockets.open_sockets`)."""

    def __init__(self, handlers: Handlers, router: zmq.asyncio.Socket, *,
                 max_request_bytes: int) -> None:
        if router.type != zmq.ROUTER:
            raise ValueError("ApiServer needs a ROUTER socket")
        self._handlers = handlers
        self._router = router
        self._max_request_bytes = max_request_bytes

    async def serve_forever(self) -> None:
        """Answer requests until cancelled."""
        while True:
            frames = await self._router.recv_multipart(copy=True)
            reply = await self.reply_to(frames)
            if reply is not None:
                await self._router.send_multipart(reply)

    async def reply_to(self, frames: list[bytes]) -> list[bytes] | None:
        """The reply frames for one received multipart message, or None (a notification)."""
        identity, rest = frames[0], frames[1:]
        envelope = rest[:1] if rest[:1] == [b""] else []
        body = rest[len(envelope):]
        if len(body) != 1:
            error = RpcError(ErrorCode.INVALID_REQUEST,
                             f"expected one message frame after the envelope, got {len(body)}")
            return [identity, *envelope, error_reply(None, error)]
        reply = await self.answer(body[0])
        return None if reply is None else [identity, *envelope, reply]

    async def answer(self, raw: bytes) -> bytes | None:
        """The reply to one request frame (None for a notification)."""
        try:
            if len(raw) > OFF_LOOP_BYTES:
                request = await asyncio.to_thread(parse_request, raw, self._max_request_bytes)
            else:
                request = parse_request(raw, self._max_request_bytes)
        except RpcError as error:
            return error_reply(error.request_id, error)
        try:
            result = await self._handlers.call(request.method, request.params)
            reply = result_reply(request.id, result)
        except RpcError as error:
            reply = error_reply(request.id, error)
        except Exception:
            log.exception("api.internal_error", method=request.method)
            reply = error_reply(request.id, RpcError(
                ErrorCode.INTERNAL_ERROR, f"internal error in {request.method}; see the labd log"))
        return None if request.is_notification else reply
