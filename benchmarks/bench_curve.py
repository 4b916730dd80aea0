"""What CURVE costs the API, against the same server in plaintext, measured in the same run.

Two servers run side by side on loopback, each the full `ApiServer` with its journal: one plain,
one a CURVE server with a control allow-list (ZAP handler, per-request role lookup). Figures:

- `status` round trip on an open connection (encryption, the User-Id read, the allow-list check);
- `queue.add` of a 60 s recipe, about 1 MB of JSON (encryption's cost per byte);
- a new client's first reply: connect, handshake (CURVE: key exchange and a ZAP request) and one
  `status` call.

Each is a median in ms, with its ratio to the plaintext server's figure.
"""

from __future__ import annotations

import asyncio
import shutil
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zmq
import zmq.asyncio

from labd.api import (
    ApiConfig,
    ApiServer,
    Client,
    ClientKeys,
    CurveConfig,
    Handlers,
    bound_endpoint,
    open_sockets,
)
from labd.api.client import add_params
from labd.api.curve import generate_key_pair, load_key_pair, load_public_key
from labd.config import Settings
from labd.journal import AsyncJournal, Journal
from labd.logs import configure_logging
from plans.recipe import Recipe


class IdleControl:
    async def status(self) -> dict[str, str]:
        return {"state": "idle"}

    def wake(self) -> None:
        """Nothing runs the queue here."""


class Server:
    """An API server on its own event loop thread; `endpoint` is where a client connects."""

    def __init__(self, state_dir: Path, config: ApiConfig) -> None:
        self._ready = threading.Event()
        self._state_dir, self._config = state_dir, config
        threading.Thread(target=asyncio.run, args=(self._main(),), daemon=True).start()
        self._ready.wait(30)

    async def _main(self) -> None:
        settings = Settings()
        sockets = open_sockets(zmq.asyncio.Context(), self._config)
        handlers = Handlers(AsyncJournal(Journal.in_state_dir(self._state_dir)), IdleControl(),
                            model=settings.msd_model(), limits=settings.limits)
        port = bound_endpoint(sockets.router).rpartition(":")[2]
        self.endpoint = f"tcp://127.0.0.1:{port}"
        self._ready.set()
        await ApiServer(handlers, sockets.router, guard=sockets.guard,
                        max_request_bytes=self._config.max_request_bytes).serve_forever()


def paired_medians_ms(curve: Callable[[], object], plain: Callable[[], object],
                     repeats: int) -> tuple[float, float]:
    """Median times of the two actions, run alternately so that both see the same machine load
    (the machine is shared, and a 2-core load swing moves either figure by tens of per cent)."""
    times: tuple[list[float], list[float]] = ([], [])
    for _ in range(repeats):
        for action, sink in ((curve, times[0]), (plain, times[1])):
            start = time.perf_counter()
            action()
            sink.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times[0]), 1e3 * statistics.median(times[1])


def long_recipe() -> Recipe:
    """A 60 s cycloidal move: 15001 samples, the largest recipe the default limits allow."""
    T, D, dt = 60.0, 0.5, 0.004
    t = np.arange(round(T / dt) + 1) * dt
    w = 2 * np.pi / T
    return Recipe.from_arrays("cycloidal-60s", D * (t / T - np.sin(w * t) / (2 * np.pi)),
                              D / T * (1 - np.cos(w * t)), D * w / T * np.sin(w * t), dt=dt)


def report(name: str, figures: tuple[float, float]) -> None:
    curve_ms, plain_ms = figures
    print(f"{name:<44} {curve_ms:8.3f} ms   {curve_ms / plain_ms:6.2f}× plaintext "
          f"({plain_ms:.3f} ms)")


def main() -> int:
    configure_logging("warning", json=False)  # one "key accepted" line per connection otherwise
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        generate_key_pair(root / "keys", "server")
        generate_key_pair(root / "keys", "client")
        (root / "control").mkdir()
        shutil.copy(root / "keys" / "client.key", root / "control")
        local = "tcp://127.0.0.1:*"
        plain = Server(root / "plain", ApiConfig(endpoint=local, events_endpoint=local))
        curve = Server(root / "curve", ApiConfig(
            endpoint="tcp://0.0.0.0:*", events_endpoint="tcp://0.0.0.0:*",
            curve=CurveConfig(secret_key=root / "keys" / "server.key_secret",
                              control_keys_dir=root / "control")))
        keys = ClientKeys(server_public=load_public_key(root / "keys" / "server.key"),
                          pair=load_key_pair(root / "keys" / "client.key_secret"))

        with Client(plain.endpoint) as p, Client(curve.endpoint, keys=keys) as c:
            p.call("status"), c.call("status")  # connected and warm
            report("status round trip", paired_medians_ms(
                lambda: c.call("status"), lambda: p.call("status"), 1000))
            params = add_params(recipe=long_recipe())
            report("queue.add, 15001-sample recipe (~1 MB)", paired_medians_ms(
                lambda: c.call("queue.add", params), lambda: p.call("queue.add", params), 30))

        def first_reply(endpoint: str, client_keys: ClientKeys | None) -> Callable[[], object]:
            def connect_and_call() -> None:
                with Client(endpoint, keys=client_keys) as client:
                    client.call("status")
            return connect_and_call

        report("new client: connect + handshake + status", paired_medians_ms(
            first_reply(curve.endpoint, keys), first_reply(plain.endpoint, None), 100))
    return 0


if __name__ == "__main__":
    sys.exit(main())
