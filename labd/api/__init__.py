"""labd's ZeroMQ API: JSON-RPC 2.0 on a ROUTER socket, events on PUB (ARCHITECTURE.md).

Wiring, as the daemon does it:

    router, pub = open_sockets(context, config.api)
    events = EventPublisher(pub)
    handlers = Handlers(journal, scheduler, model=settings.msd_model(), limits=settings.limits,
                        events=events)
    await ApiServer(handlers, router, max_request_bytes=config.api.max_request_bytes
                    ).serve_forever()
"""

from labd.api.client import AsyncClient, Client, Event, RemoteError, Subscriber
from labd.api.events import EventPublisher, Topic
from labd.api.handlers import Handlers
from labd.api.protocol import ErrorCode, RpcError
from labd.api.server import ApiServer
from labd.api.sockets import ApiConfig, InsecureBindError, bound_endpoint, open_sockets

__all__ = [
    "ApiConfig",
    "ApiServer",
    "AsyncClient",
    "Client",
    "ErrorCode",
    "Event",
    "EventPublisher",
    "Handlers",
    "InsecureBindError",
    "RemoteError",
    "RpcError",
    "Subscriber",
    "Topic",
    "bound_endpoint",
    "open_sockets",
]
