"""How much the journal and the API cost over their floors, measured in the same run.

- journal: one acknowledged `add_recipe`, and one claim + finish cycle, against a bare SQLite
  INSERT + COMMIT with the same pragmas on the same disk (the fsync floor);
- API: a `status` round trip through the full server against a bare ROUTER echo on asyncio, and
  `queue.add` of a 60 s recipe against encoding it to JSON and validating it once (the floor of
  any JSON interface: the API adds transport, a second decode, the journal write and the reply).

Figures are medians over repeated runs (ms), each with its ratio to the baseline.
"""

from __future__ import annotations

import asyncio
import json
import sqlite3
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

from labd.api import ApiConfig, ApiServer, Client, Handlers, bound_endpoint, open_sockets
from labd.api.client import add_params
from labd.config import Settings
from labd.journal import AsyncJournal, Journal, TrialResult
from plans.recipe import Recipe

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = Recipe.load(ROOT / "recipes" / "examples" / "cycloidal-1200ms.json")


def median_ms(action: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        action()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def long_recipe() -> Recipe:
    """A 60 s cycloidal move (15001 samples, the largest recipe the default limits allow)."""
    T, D, dt = 60.0, 0.5, 0.004
    t = np.arange(round(T / dt) + 1) * dt
    w = 2 * np.pi / T
    s = D * (t / T - np.sin(w * t) / (2 * np.pi))
    v = D / T * (1 - np.cos(w * t))
    a = D * w / T * np.sin(w * t)
    return Recipe.from_arrays("cycloidal-60s", s, v, a, dt=dt)


def report(name: str, value_ms: float, baseline_name: str, baseline_ms: float) -> None:
    print(f"{name:<44} {value_ms:8.3f} ms   {value_ms / baseline_ms:6.2f}× {baseline_name} "
          f"({baseline_ms:.3f} ms)")


def bench_journal(state_dir: Path) -> None:
    state_dir.mkdir()
    bare = sqlite3.connect(state_dir / "bare.db", isolation_level=None)
    bare.execute("PRAGMA journal_mode=WAL")
    bare.execute("PRAGMA synchronous=FULL")
    bare.execute("CREATE TABLE t (id INTEGER PRIMARY KEY, body TEXT)")
    body = EXAMPLE.to_json()

    def bare_commit() -> None:
        bare.execute("BEGIN IMMEDIATE")
        bare.execute("INSERT INTO t (body) VALUES (?)", (body,))
        bare.execute("COMMIT")

    floor = median_ms(bare_commit, 200)
    with Journal.in_state_dir(state_dir) as journal:
        report("journal add_recipe (acknowledged)", median_ms(
            lambda: journal.add_recipe(EXAMPLE), 200), "bare commit", floor)

        def cycle() -> None:
            claimed = journal.claim_next()
            assert claimed is not None
            journal.finish(claimed.item_id, TrialResult(status="done"))

        report("journal claim_next + finish", median_ms(cycle, 150), "bare commit", floor)


class Thread:
    """Runs a coroutine factory on its own loop in a thread; `ready` carries its endpoint."""

    def __init__(self, main: Callable[[threading.Event, list[str]], object]) -> None:
        self.ready, self.endpoint = threading.Event(), []
        self.thread = threading.Thread(target=lambda: asyncio.run(main(self.ready,
                                                                       self.endpoint)),
                                       daemon=True)
        self.thread.start()
        self.ready.wait(30)


async def echo_server(ready: threading.Event, endpoint: list[str]) -> None:
    context = zmq.asyncio.Context()
    router = context.socket(zmq.ROUTER)
    router.bind("tcp://127.0.0.1:*")
    endpoint.append(bound_endpoint(router))
    ready.set()
    while True:
        await router.send_multipart(await router.recv_multipart())


class IdleControl:
    async def status(self) -> dict[str, str]:
        return {"state": "idle"}

    def wake(self) -> None:
        """Nothing runs the queue here."""


def api_server(state_dir: Path) -> Callable[[threading.Event, list[str]], object]:
    async def main(ready: threading.Event, endpoint: list[str]) -> None:
        settings = Settings()
        config = ApiConfig(endpoint="tcp://127.0.0.1:*", events_endpoint="tcp://127.0.0.1:*")
        router = open_sockets(zmq.asyncio.Context(), config).router
        handlers = Handlers(AsyncJournal(Journal.in_state_dir(state_dir)), IdleControl(),
                            model=settings.msd_model(), limits=settings.limits)
        endpoint.append(bound_endpoint(router))
        ready.set()
        await ApiServer(handlers, router,
                        max_request_bytes=config.max_request_bytes).serve_forever()
    return main


def bench_api(state_dir: Path) -> None:
    echo = Thread(echo_server)
    server = Thread(api_server(state_dir))
    dealer = zmq.Context.instance().socket(zmq.DEALER)
    dealer.connect(echo.endpoint[0])
    ping = json.dumps({"jsonrpc": "2.0", "id": 1, "method": "status"}).encode()

    def echo_round_trip() -> None:
        dealer.send_multipart([b"", ping])
        dealer.recv_multipart()

    floor = median_ms(echo_round_trip, 500)
    big = long_recipe()
    params = add_params(recipe=big)
    with Client(server.endpoint[0]) as client:
        report("API status round trip", median_ms(lambda: client.call("status"), 500),
               "bare ROUTER echo", floor)
        floor = median_ms(lambda: Recipe.model_validate_json(json.dumps(params["recipe"])), 20)
        report(f"API queue.add, {big.n_samples}-sample recipe",
               median_ms(lambda: client.call("queue.add", params), 20),
               "encode + validate alone", floor)


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        bench_journal(Path(tmp) / "journal")
        bench_api(Path(tmp) / "api")
    return 0


if __name__ == "__main__":
    sys.exit(main())
