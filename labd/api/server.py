"""The JSON-RPC server: a ROUTER socket on `zmq.asyncio`, answering each request in its own task.

REQ clients send [identity, "", request]; DEALER clients send [identity, request] or the same
with the empty delimiter. The reply goes back with the same envelope. One client's requests are
answered in the order it sent them, so two calls from one client act in that order; requests from
different clients are answered side by side, so a slow one (a learning campaign's first plan at
`queue.add`) holds up nobody else. The handlers keep the mutations in order (`Handlers.call`).
Nothing a client sends can stop the loop: every failure becomes an error reply (or, for a
notification, a log line).

With CURVE (`labd.api.curve`) each message carries its sender's public key; a read-only key's call
to anything but `READ_ONLY_METHODS` is answered with FORBIDDEN before its params are looked at.
"""

from __future__ import annotations

import asyncio
import functools

import structlog
import zmq
import zmq.asyncio

from labd.api.curve import READ_ONLY_METHODS, CurveGuard, Role, may_call
from labd.api.handlers import Handlers
from labd.api.protocol import (
    ErrorCode,
    RpcError,
    error_reply,
    parse_request,
    result_reply,
)

log = structlog.get_logger("labd.api")

MAX_IN_FLIGHT = 64
"""Requests being answered at once; beyond it the server reads no more until one is answered, and
ZeroMQ's queues hold the rest, as they held everything behind the one request answered before."""

OFF_LOOP_BYTES = 64 * 1024
"""Frames larger than this are parsed on a worker thread. A 60 s recipe is about 1 MB of JSON and
takes tens of ms to parse; the float hook runs Python code, so the loop gets the GIL in between."""


class ApiServer:
    """Serves `handlers` on a bound ROUTER socket (see `labd.api.sockets.open_sockets`)."""

    def __init__(self, handlers: Handlers, router: zmq.asyncio.Socket, *,
                 max_request_bytes: int, guard: CurveGuard | None = None) -> None:
        """`guard`: the CURVE guard `router` was secured with; None (loopback) gives every
        client full control."""
        if router.type != zmq.ROUTER:
            raise ValueError("ApiServer needs a ROUTER socket")
        self._handlers = handlers
        self._router = router
        self._max_request_bytes = max_request_bytes
        self._guard = guard

    async def serve_forever(self) -> None:
        """Answer requests until cancelled, each in its own task, a client's in its order."""
        slots = asyncio.Semaphore(MAX_IN_FLIGHT)
        latest: dict[bytes, asyncio.Task[None]] = {}  # by ROUTER identity: a client's last
        answering: set[asyncio.Task[None]] = set()

        def forget(identity: bytes, task: asyncio.Task[None]) -> None:
            answering.discard(task)
            if latest.get(identity) is task:
                del latest[identity]

        try:
            while True:
                await slots.acquire()
                try:
                    frames, role = await self._receive()
                except BaseException:
                    slots.release()
                    raise
                identity = frames[0]
                task = asyncio.create_task(self._serve(frames, role, latest.get(identity), slots))
                latest[identity] = task
                answering.add(task)
                task.add_done_callback(functools.partial(forget, identity))
        finally:
            for task in answering:
                task.cancel()
            await asyncio.gather(*answering, return_exceptions=True)

    async def _serve(self, frames: list[bytes], role: Role | None,
                     after: asyncio.Task[None] | None, slots: asyncio.Semaphore) -> None:
        """Answer one request once the same client's previous one (`after`) is answered."""
        try:
            if after is not None:
                await asyncio.wait([after])
            reply = await self.reply_to(frames, role)
            if reply is not None:
                await self._router.send_multipart(reply)
        except Exception:
            # A reply that cannot be sent (the socket closing) must not go unseen in a task.
            log.exception("api.reply_failed")
        finally:
            slots.release()

    async def _receive(self) -> tuple[list[bytes], Role | None]:
        if self._guard is None:
            return await self._router.recv_multipart(copy=True), Role.CONTROL
        # Only a Frame (copy=False) carries the message's metadata: the sender's key.
        frames = await self._router.recv_multipart(copy=False)
        return [frame.bytes for frame in frames], self._guard.role_of(frames[-1])

    async def reply_to(self, frames: list[bytes],
                       role: Role | None = Role.CONTROL) -> list[bytes] | None:
        """The reply frames for one received multipart message from a client with `role`
        (None: a key on neither allow-list any more), or None (a notification)."""
        identity, rest = frames[0], frames[1:]
        envelope = rest[:1] if rest[:1] == [b""] else []
        body = rest[len(envelope):]
        if len(body) != 1:
            error = RpcError(ErrorCode.INVALID_REQUEST,
                             f"expected one message frame after the envelope, got {len(body)}")
            return [identity, *envelope, error_reply(None, error)]
        reply = await self.answer(body[0], role)
        return None if reply is None else [identity, *envelope, reply]

    async def answer(self, raw: bytes, role: Role | None = Role.CONTROL) -> bytes | None:
        """The reply to one request frame (None for a notification)."""
        try:
            if len(raw) > OFF_LOOP_BYTES:
                request = await asyncio.to_thread(parse_request, raw, self._max_request_bytes)
            else:
                request = parse_request(raw, self._max_request_bytes)
        except RpcError as error:
            return error_reply(error.request_id, error)
        if not may_call(role, request.method):
            reply = error_reply(request.id, forbidden(role, request.method))
            return None if request.is_notification else reply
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


def forbidden(role: Role | None, method: str) -> RpcError:
    """The refusal of `method` to a client with `role`."""
    if role is None:
        return RpcError(ErrorCode.FORBIDDEN, "this client's key has been removed from the "
                        "allow-lists; reconnect with a listed key")
    return RpcError(ErrorCode.FORBIDDEN,
                    f"{method[:100]} needs a full-control key; this client's key is {role}",
                    {"role": str(role), "allowed": sorted(READ_ONLY_METHODS)})
