"""CURVE on the API over real sockets: which keys get answers, and what a read-only key may do.

The server binds 0.0.0.0 (allowed only because CURVE is configured) and the clients connect over
loopback. Keys are made with `labd keys generate`, so the command's files are the ones used.
A refused client gets no reply at all: ZeroMQ never completes its handshake, so its call times out.
"""

from __future__ import annotations

import asyncio
import grp
import json
import os
import shutil
import stat
import threading
from pathlib import Path
from typing import Any

import pytest
import zmq
import zmq.asyncio
from hypothesis import given
from hypothesis import strategies as st

from labd.api import (
    ApiConfig,
    ApiServer,
    Client,
    ClientKeys,
    CurveClientConfig,
    CurveConfig,
    ErrorCode,
    EventPublisher,
    Handlers,
    InsecureBindError,
    RemoteError,
    Role,
    Subscriber,
    bound_endpoint,
    load_client_keys,
    open_sockets,
)
from labd.api.curve import READ_ONLY_METHODS, load_key_pair, load_public_key, may_call
from labd.cli import main as labd
from labd.config import Settings
from labd.journal import AsyncJournal, Journal
from plans.recipe import Recipe

EXAMPLE = Path(__file__).resolve().parents[1] / "recipes" / "examples" / "cycloidal-1200ms.json"
SETTINGS = Settings()
QUICK_S = 1.0
"""How long a client waits for a reply that a refused client must never get."""


class IdleControl:
    async def status(self) -> dict[str, str]:
        return {"state": "idle"}

    def wake(self) -> None:
        """Nothing runs the queue here."""

    async def abort(self) -> None:
        raise AssertionError("a read-only key reached run.abort")


class Keys:
    """A server key pair and three clients: alice (control), bob (read-only), mallory (unlisted).
    """

    def __init__(self, root: Path) -> None:
        self.root = root
        self.control_dir = root / "clients" / "control"
        self.readonly_dir = root / "clients" / "read-only"
        for folder in (self.control_dir, self.readonly_dir):
            folder.mkdir(parents=True)
        for name in ("server", "alice", "bob", "mallory"):
            assert labd(["keys", "generate", name, "--dir", str(root / "keys")]) == 0
        shutil.copy(self.public("alice"), self.control_dir)
        shutil.copy(self.public("bob"), self.readonly_dir)

    def public(self, name: str) -> Path:
        return self.root / "keys" / f"{name}.key"

    def secret(self, name: str) -> Path:
        return self.root / "keys" / f"{name}.key_secret"

    def server_config(self) -> CurveConfig:
        return CurveConfig(secret_key=self.secret("server"), control_keys_dir=self.control_dir,
                           readonly_keys_dir=self.readonly_dir)

    def client(self, name: str, server: str = "server") -> ClientKeys:
        keys = load_client_keys(CurveClientConfig(server_key=self.public(server),
                                                  secret_key=self.secret(name)))
        assert keys is not None
        return keys


class CurveServer:
    """The API server with CURVE on its own event loop thread, bound to 0.0.0.0."""

    def __init__(self, keys: Keys, state_dir: Path) -> None:
        self.config = ApiConfig(endpoint="tcp://0.0.0.0:*", events_endpoint="tcp://0.0.0.0:*",
                                curve=keys.server_config())
        self.state_dir = state_dir
        self._ready = threading.Event()
        self._thread = threading.Thread(target=asyncio.run, args=(self._main(),), daemon=True)
        self._thread.start()
        assert self._ready.wait(30), "server did not start"

    async def _main(self) -> None:
        context = zmq.asyncio.Context()
        sockets = open_sockets(context, self.config)
        journal = AsyncJournal(Journal.in_state_dir(self.state_dir))
        self.events = EventPublisher(sockets.pub)
        handlers = Handlers(journal, IdleControl(), model=SETTINGS.msd_model(),  # type: ignore[arg-type]
                            limits=SETTINGS.limits, events=self.events)
        server = ApiServer(handlers, sockets.router, guard=sockets.guard,
                           max_request_bytes=self.config.max_request_bytes)
        port = bound_endpoint(sockets.router).rpartition(":")[2]
        events_port = bound_endpoint(sockets.pub).rpartition(":")[2]
        self.endpoint = f"tcp://127.0.0.1:{port}"
        self.events_endpoint = f"tcp://127.0.0.1:{events_port}"
        self.loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        serving = asyncio.create_task(server.serve_forever())
        self._ready.set()
        await self._stop.wait()
        serving.cancel()
        await asyncio.gather(serving, return_exceptions=True)
        journal.close()
        sockets.close()
        context.term()

    def publish(self, topic: str, body: dict[str, Any]) -> None:
        self.loop.call_soon_threadsafe(self.events.publish, topic, body)

    def queued(self) -> int:
        with Journal.in_state_dir(self.state_dir, read_only=True) as journal:
            return journal.counts().get("queued", 0)

    def stop(self) -> None:
        self.loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10)


@pytest.fixture
def keys(tmp_path: Path) -> Keys:
    return Keys(tmp_path)


@pytest.fixture
def server(keys: Keys, tmp_path: Path) -> Any:
    running = CurveServer(keys, tmp_path / "state")
    yield running
    running.stop()


def call(server: CurveServer, method: str, params: dict[str, Any] | None = None, *,
         keys: ClientKeys | None, timeout_s: float = 10.0) -> Any:
    with Client(server.endpoint, keys=keys, timeout_s=timeout_s) as client:
        return client.call(method, params)


def add_params(name: str = "r") -> dict[str, Any]:
    recipe = Recipe.load(EXAMPLE).model_copy(update={"name": name})
    return {"recipe": recipe.model_dump(mode="json", by_alias=True)}


def test_a_control_key_queues_end_to_end(server: CurveServer, keys: Keys) -> None:
    added = call(server, "queue.add", add_params("alice-1"), keys=keys.client("alice"))
    assert len(added["item_ids"]) == 1
    listed = call(server, "queue.list", keys=keys.client("alice"))["items"]
    assert [item["recipe_name"] for item in listed] == ["alice-1"]
    assert server.queued() == 1


def test_a_read_only_key_reads_but_cannot_queue_or_abort(server: CurveServer,
                                                         keys: Keys) -> None:
    bob = keys.client("bob")
    assert call(server, "status", keys=bob)["run"] == {"state": "idle"}
    assert call(server, "queue.list", keys=bob) == {"items": []}
    for method, params in (("queue.add", add_params()), ("run.abort", {}), ("queue.clear", {})):
        with pytest.raises(RemoteError) as refused:
            call(server, method, params, keys=bob)
        assert refused.value.code == ErrorCode.FORBIDDEN
        assert method in refused.value.message and "read-only" in refused.value.message
    assert server.queued() == 0


def test_an_unknown_key_gets_no_reply(server: CurveServer, keys: Keys) -> None:
    with pytest.raises(TimeoutError):
        call(server, "status", keys=keys.client("mallory"), timeout_s=QUICK_S)
    assert call(server, "status", keys=keys.client("alice"))["run"]["state"] == "idle"


def test_a_plaintext_client_gets_nothing(server: CurveServer, keys: Keys) -> None:
    with pytest.raises(TimeoutError):
        call(server, "status", keys=None, timeout_s=QUICK_S)
    with pytest.raises(TimeoutError):
        call(server, "queue.add", add_params(), keys=None, timeout_s=QUICK_S)
    assert server.queued() == 0


def test_a_client_that_trusts_another_server_key_gets_nothing(server: CurveServer,
                                                              keys: Keys) -> None:
    # alice's listed key, but she expects the server to be mallory: the handshake cannot finish.
    with pytest.raises(TimeoutError):
        call(server, "status", keys=keys.client("alice", server="mallory"), timeout_s=QUICK_S)


def test_events_reach_listed_keys_only(server: CurveServer, keys: Keys) -> None:
    with Subscriber(server.events_endpoint, keys=keys.client("bob")) as listed, \
            Subscriber(server.events_endpoint, keys=None) as plaintext, \
            Subscriber(server.events_endpoint, keys=keys.client("mallory")) as unknown:
        received = None
        for attempt in range(100):  # until the subscription has reached the PUB socket
            server.publish("state", {"attempt": attempt})
            if (received := listed.receive(timeout_s=0.1)) is not None:
                break
        assert received is not None and received.topic == "state"
        server.publish("state", {"attempt": "last"})
        assert listed.receive(timeout_s=QUICK_S) is not None
        assert plaintext.receive(timeout_s=0.1) is None
        assert unknown.receive(timeout_s=0.1) is None


def test_allow_list_changes_apply_to_open_connections(server: CurveServer, keys: Keys) -> None:
    with Client(server.endpoint, keys=keys.client("alice")) as alice, \
            Client(server.endpoint, keys=keys.client("bob")) as bob:
        assert alice.call("status")["run"]["state"] == "idle"
        with pytest.raises(RemoteError):
            bob.call("queue.add", add_params())

        (keys.control_dir / "alice.key").unlink()
        (keys.readonly_dir / "bob.key").rename(keys.control_dir / "bob.key")

        with pytest.raises(RemoteError) as revoked:
            alice.call("status")
        assert revoked.value.code == ErrorCode.FORBIDDEN
        assert "removed" in revoked.value.message
        assert len(bob.call("queue.add", add_params("bob-1"))["item_ids"]) == 1
    assert server.queued() == 1


def test_a_non_loopback_bind_needs_curve_and_curve_allows_it(keys: Keys) -> None:
    context = zmq.asyncio.Context()

    async def bind(config: ApiConfig) -> None:
        open_sockets(context, config).close()

    plain = ApiConfig(endpoint="tcp://0.0.0.0:*", events_endpoint="tcp://0.0.0.0:*")
    with pytest.raises(InsecureBindError, match=r"api\.curve"):
        asyncio.run(bind(plain))
    asyncio.run(bind(plain.model_copy(update={"curve": keys.server_config()})))
    context.term()


def test_bad_curve_files_are_named(keys: Keys, tmp_path: Path) -> None:
    context = zmq.asyncio.Context()
    base = ApiConfig(endpoint="tcp://0.0.0.0:*", events_endpoint="tcp://0.0.0.0:*")

    def attempt(**curve: Any) -> None:
        config = base.model_copy(
            update={"curve": keys.server_config().model_copy(update=curve)})
        asyncio.run(_open_and_close(context, config))

    with pytest.raises(ValueError, match="holds only a public key"):
        attempt(secret_key=keys.public("server"))
    with pytest.raises(ValueError, match="does not exist"):
        attempt(control_keys_dir=tmp_path / "nowhere")
    os.chmod(keys.secret("server"), 0o644)
    with pytest.raises(ValueError, match="readable by every user"):
        attempt()
    context.term()


async def _open_and_close(context: zmq.asyncio.Context, config: ApiConfig) -> None:
    open_sockets(context, config).close()


def test_keys_generate_round_trip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert labd(["keys", "generate", "carol", "--dir", str(tmp_path / "k")]) == 0
    public_file, secret_file = tmp_path / "k" / "carol.key", tmp_path / "k" / "carol.key_secret"
    printed = capsys.readouterr().out
    pair = load_key_pair(secret_file)
    assert load_public_key(public_file) == pair.public
    assert pair.public.decode() in printed and "control_keys_dir" in printed
    assert zmq.curve_public(pair.secret) == pair.public  # the halves belong together
    assert stat.S_IMODE(secret_file.stat().st_mode) == 0o600
    assert stat.S_IMODE(public_file.stat().st_mode) == 0o644
    assert labd(["keys", "generate", "carol", "--dir", str(tmp_path / "k")]) == 2
    assert load_key_pair(secret_file) == pair  # not overwritten


def test_keys_generate_group_readable(tmp_path: Path) -> None:
    group = grp.getgrgid(os.getgid()).gr_name
    assert labd(["keys", "generate", "server", "--dir", str(tmp_path), "--group", group]) == 0
    secret = tmp_path / "server.key_secret"
    assert stat.S_IMODE(secret.stat().st_mode) == 0o640
    assert secret.stat().st_gid == os.getgid()
    assert labd(["keys", "generate", "other", "--dir", str(tmp_path),
                 "--group", "no-such-group-here"]) == 2
    assert not (tmp_path / "other.key").exists()


def test_read_only_methods_are_real_and_change_nothing() -> None:
    handlers = Handlers(None, None, model=SETTINGS.msd_model(),  # type: ignore[arg-type]
                        limits=SETTINGS.limits)
    assert set(READ_ONLY_METHODS) <= set(handlers.methods)
    mutating = {"queue.add", "queue.remove", "queue.move", "queue.clear", "queue.start",
                "queue.stop", "run.pause", "run.resume", "run.abort"}
    assert mutating == set(handlers.methods) - READ_ONLY_METHODS


@given(st.one_of(st.sampled_from(sorted(READ_ONLY_METHODS | {"queue.add", "run.abort"})),
                 st.text(max_size=30)))
def test_roles_decide_calls(method: str) -> None:
    assert may_call(Role.CONTROL, method)
    assert may_call(Role.READ_ONLY, method) == (method in READ_ONLY_METHODS)
    assert not may_call(None, method)


def test_the_cli_connects_with_the_client_keys_in_its_config(
        server: CurveServer, keys: Keys, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "client.toml"
    config.write_text(f"""
[api]
endpoint = "{server.endpoint}"
events_endpoint = "{server.events_endpoint}"

[api.curve_client]
server_key = "{keys.public('server')}"
secret_key = "{keys.secret('bob')}"
""")
    capsys.readouterr()
    assert labd(["--config", str(config), "status", "--json"]) == 0
    printed = capsys.readouterr().out  # the server thread's log lines are in it too
    status = json.loads(printed[printed.index('{\n  "run"'):])
    assert status["run"] == {"state": "idle"}
    assert labd(["--config", str(config), "submit", str(EXAMPLE)]) == 1
    assert "read-only" in capsys.readouterr().err
