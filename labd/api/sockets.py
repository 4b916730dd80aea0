"""Where the API listens, and the one place its sockets are made.

A non-loopback endpoint is refused here unless `api.curve` is configured: the API can queue
motion on a robot, so anything reachable from the network must encrypt and authenticate its
clients (CURVE with allow-lists of public keys, `labd.api.curve`). Without it only loopback,
`ipc://` and `inproc://` binds are allowed, and every local client has full control.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass

import zmq
import zmq.asyncio
from pydantic import BaseModel, ConfigDict, Field, field_validator

from labd.api.curve import CurveClientConfig, CurveConfig, CurveGuard, load_client_keys

DEFAULT_ENDPOINT = "tcp://127.0.0.1:5555"
DEFAULT_EVENTS_ENDPOINT = "tcp://127.0.0.1:5556"
MiB = 1024 * 1024


class InsecureBindError(ValueError):
    """A bind that would expose the API beyond this machine without authentication."""


class ApiConfig(BaseModel):
    """`endpoint`: the JSON-RPC ROUTER; `events_endpoint`: the PUB; `max_request_bytes`: the
    largest request frame answered (bigger ones get -32003; over 4× it the peer is dropped);
    `curve`: the server's CURVE keys and client allow-lists (needed for a non-loopback bind);
    `curve_client`: the keys a client (`labd status`, `labd watch`, …) connects with."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    endpoint: str = DEFAULT_ENDPOINT
    events_endpoint: str = DEFAULT_EVENTS_ENDPOINT
    max_request_bytes: int = Field(default=8 * MiB, ge=4096, le=512 * MiB)
    curve: CurveConfig | None = None
    curve_client: CurveClientConfig | None = None

    @field_validator("endpoint", "events_endpoint")
    @classmethod
    def _zmq_endpoint(cls, value: str) -> str:
        if not value.startswith(("tcp://", "ipc://", "inproc://")):
            raise ValueError(f"{value!r} must start with tcp://, ipc:// or inproc://")
        return value

    @property
    def hard_limit_bytes(self) -> int:
        """Frames larger than this make ZeroMQ drop the peer before the daemon reads them."""
        return 4 * self.max_request_bytes


def is_local(endpoint: str) -> bool:
    """True for `ipc://`, `inproc://` and TCP on a loopback address (127.0.0.0/8, ::1)."""
    transport, _, address = endpoint.partition("://")
    if transport in ("ipc", "inproc"):
        return True
    host = address.rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # "*", an interface name or a host name: it could be anything


def require_local(endpoint: str) -> None:
    if not is_local(endpoint):
        raise InsecureBindError(
            f"refusing to bind {endpoint}: a non-loopback endpoint needs CURVE authentication "
            "with an allow-list of client keys, which is not configured (api.curve); bind "
            "tcp://127.0.0.1 (and tunnel over SSH) instead")


def check_binds(config: ApiConfig) -> None:
    """The bind rule, one for `labd run` and `labd config check`: without `api.curve` both
    endpoints must be local; raises InsecureBindError naming the first that is not."""
    if config.curve is None:
        for endpoint in (config.endpoint, config.events_endpoint):
            require_local(endpoint)


def check_client(config: ApiConfig) -> None:
    """The client's side of the bind rule, for `labd config check --client`: a daemon serves a
    non-loopback endpoint only over CURVE, so a client of one needs `api.curve_client`, and the
    key files it names must load (ValueError naming the file otherwise)."""
    if config.curve_client is None:
        for endpoint in (config.endpoint, config.events_endpoint):
            if not is_local(endpoint):
                raise InsecureBindError(
                    f"{endpoint} is not loopback, so the daemon serves it only over CURVE: set "
                    "api.curve_client.server_key and secret_key (see `labd keys generate`)")
    load_client_keys(config.curve_client)


@dataclass(frozen=True)
class ApiSockets:
    """The bound sockets and, with CURVE, the guard that authenticates their clients."""

    router: zmq.asyncio.Socket
    pub: zmq.asyncio.Socket
    guard: CurveGuard | None

    def close(self) -> None:
        self.router.close()
        self.pub.close()
        if self.guard is not None:
            self.guard.stop()


def open_sockets(context: zmq.asyncio.Context, config: ApiConfig) -> ApiSockets:
    """Bind the ROUTER (requests) and PUB (events) sockets, both CURVE servers if `config.curve`
    is set (then call this on the running event loop, which serves the ZAP handler)."""
    check_binds(config)
    guard = None if config.curve is None else CurveGuard(context, config.curve)
    router = context.socket(zmq.ROUTER)
    pub = context.socket(zmq.PUB)
    sockets = ApiSockets(router, pub, guard)
    try:
        if guard is not None:
            guard.start()
        for socket in (router, pub):
            socket.setsockopt(zmq.LINGER, 0)
            if guard is not None:
                guard.secure(socket)
        router.setsockopt(zmq.MAXMSGSIZE, config.hard_limit_bytes)
        router.bind(config.endpoint)
        pub.bind(config.events_endpoint)
    except BaseException:
        sockets.close()
        raise
    return sockets


def bound_endpoint(socket: zmq.Socket) -> str:
    """The endpoint actually bound (resolves a `tcp://127.0.0.1:*` wildcard port)."""
    return socket.getsockopt_string(zmq.LAST_ENDPOINT)
