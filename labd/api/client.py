"""A small client for the labd API: JSON-RPC calls over DEALER, and an event subscriber.

DEALER rather than REQ, so a timed-out call leaves the socket usable: a late reply to it is
recognised by its id and dropped. Against a CURVE server, pass `keys` (`load_client_keys`); a
client with a key the server does not list gets no reply at all, so its calls time out.

    with Client() as labd:
        labd.add(recipe=Recipe.load("trap.json"))
        print(labd.call("status"))
"""

from __future__ import annotations

import itertools
import json
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import zmq
import zmq.asyncio
from pydantic import JsonValue
from zmq.utils.monitor import recv_monitor_message

from labd.api.curve import ClientKeys
from labd.api.protocol import dumps
from labd.api.sockets import DEFAULT_ENDPOINT, DEFAULT_EVENTS_ENDPOINT
from plans.campaign import Campaign, CampaignPolicy
from plans.recipe import Recipe


class RemoteError(Exception):
    """The daemon answered with a JSON-RPC error."""

    def __init__(self, code: int, message: str, data: JsonValue = None) -> None:
        super().__init__(f"{message} (code {code})")
        self.code = code
        self.message = message
        self.data = data


def add_params(*, recipe: Recipe | None = None, recipes: Iterable[Recipe] | None = None,
               campaign: Campaign | None = None, name: str | None = None,
               policy: CampaignPolicy | None = None) -> dict[str, Any]:
    """`queue.add` params from models (exactly one of recipe, recipes, campaign)."""
    params: dict[str, Any] = {}
    if recipe is not None:
        params["recipe"] = recipe.model_dump(mode="json", by_alias=True)
    if recipes is not None:
        params["recipes"] = [r.model_dump(mode="json", by_alias=True) for r in recipes]
    if campaign is not None:
        params["campaign"] = campaign.model_dump(mode="json", by_alias=True)
    if name is not None:
        params["name"] = name
    if policy is not None:
        params["policy"] = policy.model_dump(mode="json")
    return params


class _Calls:
    def __init__(self) -> None:
        self._ids = itertools.count(1)

    def request(self, method: str, params: dict[str, Any] | None) -> tuple[int, list[bytes]]:
        request_id = next(self._ids)
        message = {"jsonrpc": "2.0", "id": request_id, "method": method, "params": params or {}}
        return request_id, [b"", dumps(message)]

    @staticmethod
    def result(request_id: int, frames: list[bytes]) -> tuple[bool, Any]:
        """(True, result) for the reply to `request_id`, (False, None) for a stale reply."""
        reply = json.loads(frames[-1])
        if reply.get("id") != request_id:
            return False, None
        if "error" in reply:
            error = reply["error"]
            raise RemoteError(error["code"], error["message"], error.get("data"))
        return True, reply["result"]


def _connect_dealer(socket: zmq.Socket, endpoint: str, connect_ms: int,
                    keys: ClientKeys | None) -> None:
    """Set up a DEALER that queues a request only on a connection that is up (IMMEDIATE): with
    no daemon, or one that refuses the CURVE handshake, a send waits `connect_ms` for one and
    fails, instead of queueing forever or blocking with no pipe at all."""
    socket.setsockopt(zmq.LINGER, 0)
    socket.setsockopt(zmq.IMMEDIATE, 1)
    socket.setsockopt(zmq.SNDTIMEO, connect_ms)
    if keys is not None:
        keys.secure(socket)
    socket.connect(endpoint)


def _not_connected(method: str, connect_ms: int, endpoint: str) -> TimeoutError:
    return TimeoutError(f"could not send {method} within {connect_ms} ms: no connection to"
                        f" {endpoint} (is labd running there, and does it accept this key?)")


class NothingListensError(TimeoutError):
    """The connection was refused: no daemon listens at the endpoint. A TimeoutError, like the
    other "no daemon" outcome, so callers that wait for a daemon to come up catch both."""


def _connection_refused(monitor: zmq.Socket, connect_ms: int) -> bool:
    """Whether the socket's first connection attempt was refused, from its monitor events.

    A refusal (nothing listens on the port, no ipc socket file) is reported within
    milliseconds; a host that does not answer at all reports nothing, and the send's own
    `connect_ms` wait covers it."""
    deadline = time.monotonic() + connect_ms / 1000
    while (left_ms := round((deadline - time.monotonic()) * 1000)) > 0 and monitor.poll(left_ms):
        event = recv_monitor_message(monitor)["event"]
        if event == zmq.EVENT_CONNECT_RETRIED:
            return True
        if event in (zmq.EVENT_CONNECTED, zmq.EVENT_HANDSHAKE_SUCCEEDED):
            return False
    return False


class Client:
    """Blocking client; `timeout_s` bounds the wait for each reply (TimeoutError after it) and
    `connect_timeout_s` (default: the same) the wait for a connection; `keys` for CURVE.

    With `fail_if_refused`, the first call raises `NothingListensError` as soon as the
    connection is refused, instead of waiting `connect_timeout_s` for a daemon to appear: what
    a command line wants, and not what a program waiting for the daemon to start wants."""

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, *, timeout_s: float = 10.0,
                 connect_timeout_s: float | None = None, context: zmq.Context | None = None,
                 keys: ClientKeys | None = None, fail_if_refused: bool = False) -> None:
        self._timeout_ms = round(timeout_s * 1000)
        self._connect_ms = round((connect_timeout_s or timeout_s) * 1000)
        self._endpoint = endpoint
        self._socket = (context or zmq.Context.instance()).socket(zmq.DEALER)
        # The monitor must exist before connect() to see the first attempt.
        self._monitor = self._socket.get_monitor_socket() if fail_if_refused else None
        _connect_dealer(self._socket, endpoint, self._connect_ms, keys)
        self._calls = _Calls()

    def call(self, method: str, params: dict[str, Any] | None = None) -> Any:
        """Call `method`; returns its result or raises `RemoteError`."""
        if self._monitor is not None:
            refused = _connection_refused(self._monitor, self._connect_ms)
            self._stop_monitoring()
            if refused:
                raise NothingListensError(f"nothing listens at {self._endpoint}: is labd running"
                                          f" there? (labd status; systemctl status labd)")
        request_id, frames = self._calls.request(method, params)
        try:
            self._socket.send_multipart(frames)
        except zmq.Again:
            raise _not_connected(method, self._connect_ms, self._endpoint) from None
        while True:
            if not self._socket.poll(self._timeout_ms):
                raise TimeoutError(f"no reply to {method} within {self._timeout_ms} ms")
            done, result = self._calls.result(request_id, self._socket.recv_multipart())
            if done:
                return result

    def add(self, **kwargs: Any) -> Any:
        """`queue.add` with models; see `add_params`. Returns {campaign_id, item_ids}."""
        return self.call("queue.add", add_params(**kwargs))

    def _stop_monitoring(self) -> None:
        if self._monitor is not None:
            self._socket.disable_monitor()
            self._monitor.close()
            self._monitor = None

    def close(self) -> None:
        self._stop_monitoring()
        self._socket.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class AsyncClient:
    """The same on `zmq.asyncio`, for use inside an event loop."""

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, *, timeout_s: float = 10.0,
                 connect_timeout_s: float | None = None,
                 context: zmq.asyncio.Context | None = None,
                 keys: ClientKeys | None = None) -> None:
        self._timeout_ms = round(timeout_s * 1000)
        self._connect_ms = round((connect_timeout_s or timeout_s) * 1000)
        self._endpoint = endpoint
        self._socket = (context or zmq.asyncio.Context.instance()).socket(zmq.DEALER)
        _connect_dealer(self._socket, endpoint, self._connect_ms, keys)
        self._calls = _Calls()

    async def call(self, method: str, params: dict[str, Any] | None = None) -> Any:
        request_id, frames = self._calls.request(method, params)
        try:
            await self._socket.send_multipart(frames)
        except zmq.Again:
            raise _not_connected(method, self._connect_ms, self._endpoint) from None
        while True:
            if not await self._socket.poll(self._timeout_ms):
                raise TimeoutError(f"no reply to {method} within {self._timeout_ms} ms")
            done, result = self._calls.result(request_id, await self._socket.recv_multipart())
            if done:
                return result

    def close(self) -> None:
        self._socket.close()


@dataclass(frozen=True)
class Event:
    topic: str
    body: dict[str, Any]


class Subscriber:
    """Receives events whose topic starts with one of `topics` ("" = everything).

    PUB/SUB drops what is sent before the subscription reaches the daemon (a few ms after
    connecting), so a subscriber sees events from shortly after it starts."""

    def __init__(self, endpoint: str = DEFAULT_EVENTS_ENDPOINT, topics: Iterable[str] = ("",), *,
                 context: zmq.Context | None = None, keys: ClientKeys | None = None) -> None:
        self._socket = (context or zmq.Context.instance()).socket(zmq.SUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        if keys is not None:
            keys.secure(self._socket)
        for topic in topics:
            self._socket.setsockopt(zmq.SUBSCRIBE, topic.encode())
        self._socket.connect(endpoint)

    def receive(self, timeout_s: float | None = None) -> Event | None:
        """The next event, or None after `timeout_s` (None waits for ever)."""
        timeout = None if timeout_s is None else round(timeout_s * 1000)
        if not self._socket.poll(timeout):
            return None
        topic, body = self._socket.recv_multipart()
        return Event(topic=topic.decode(), body=json.loads(body))

    def close(self) -> None:
        self._socket.close()

    def __enter__(self) -> Subscriber:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
