"""labd's ZeroMQ API: JSON-RPC 2.0 on a ROUTER socket, events on PUB
(docs/architecture.md "ZeroMQ API").

Wiring, as the daemon does it:

    sockets = open_sockets(context, config.api)     # CURVE servers if config.api.curve is set
    events = EventPublisher(sockets.pub)
    handlers = Handlers(journal, scheduler, model=settings.msd_model(), limits=settings.limits,
                        events=events)
    await ApiServer(handlers, sockets.router, max_request_bytes=config.api.max_request_bytes,
                    guard=sockets.guard).serve_forever()
    sockets.close()
"""

from labd.api.client import AsyncClient, Client, Event, RemoteError, Subscriber
from labd.api.curve import ClientKeys, CurveClientConfig, CurveConfig, Role, load_client_keys
from labd.api.events import EventPublisher, Topic
from labd.api.handlers import Handlers
from labd.api.protocol import ErrorCode, RpcError
from labd.api.server import ApiServer
from labd.api.sockets import (
    ApiConfig,
    ApiSockets,
    InsecureBindError,
    bound_endpoint,
    open_sockets,
)

__all__ = [
    "ApiConfig",
    "ApiServer",
    "ApiSockets",
    "AsyncClient",
    "Client",
    "ClientKeys",
    "CurveClientConfig",
    "CurveConfig",
    "ErrorCode",
    "Event",
    "EventPublisher",
    "Handlers",
    "InsecureBindError",
    "RemoteError",
    "Role",
    "RpcError",
    "Subscriber",
    "Topic",
    "bound_endpoint",
    "load_client_keys",
    "open_sockets",
]
