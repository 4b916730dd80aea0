"""A real mosquitto broker for tests, and a subscriber that records what it delivers.

The broker is a `mosquitto` process on a free loopback port that the test can kill (SIGKILL, no
goodbye) and start again on the same port. The listener is a second aiomqtt client in its own
thread with its own event loop, so a test may block its own loop (and with it the publisher under
test) while it restarts the broker and subscribes, and still know the order of events.
"""

from __future__ import annotations

import asyncio
import contextlib
import getpass
import json
import shutil
import signal
import socket
import ssl
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import aiomqtt
import pytest

MOSQUITTO = shutil.which("mosquitto") or shutil.which("mosquitto", path="/usr/sbin:/usr/bin")

NO_MOSQUITTO = "the mosquitto broker is not installed (the Makefile installs it)"

WAIT_S = 15.0
"""How long a test waits for something that should happen before it fails (not a timing
assertion: a deadline, so a broken test fails instead of hanging)."""


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class Broker:
    """mosquitto on 127.0.0.1:`port`; `extra` are further mosquitto.conf lines for the listener
    (TLS files, `allow_anonymous false`, a password file…)."""

    def __init__(self, folder: Path, extra: tuple[str, ...] = ()) -> None:
        assert MOSQUITTO is not None
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        self.conf = folder / "mosquitto.conf"
        anonymous = () if any(line.startswith("allow_anonymous") for line in extra) else (
            "allow_anonymous true",)
        # Run as started: as root, mosquitto would otherwise become user "mosquitto", which
        # cannot read the test's private folder (certificates, log).
        self.conf.write_text("\n".join((
            f"user {getpass.getuser()}", f"log_dest file {folder / 'mosquitto.log'}",
            f"listener {self.port} 127.0.0.1", *anonymous, *extra)) + "\n")
        self.process: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        """Start the broker and return once its port takes connections."""
        with (self.folder / "mosquitto.out").open("ab") as out:
            self.process = subprocess.Popen([MOSQUITTO, "-c", str(self.conf)], stdout=out,
                                            stderr=subprocess.STDOUT)
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            assert self.process.poll() is None, f"mosquitto exited: {self.log()}"
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=1.0).close()
                return
            except OSError:
                time.sleep(0.01)
        raise AssertionError(f"mosquitto did not listen on {self.port}: {self.log()}")

    def kill(self) -> None:
        """SIGKILL: the broker vanishes without closing anything politely."""
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGKILL)
            self.process.wait()

    def log(self) -> str:
        text = "".join(path.read_text() for name in ("mosquitto.out", "mosquitto.log")
                       if (path := self.folder / name).exists())
        return text[-2000:]


@contextlib.contextmanager
def started_broker(folder: Path, extra: tuple[str, ...] = ()) -> Iterator[Broker]:
    """A running broker for the test's duration (skips the test if mosquitto is missing)."""
    if MOSQUITTO is None:
        pytest.skip(NO_MOSQUITTO)
    broker = Broker(folder, extra)
    broker.start()
    try:
        yield broker
    finally:
        broker.kill()


@dataclass(frozen=True)
class Received:
    topic: str
    body: dict[str, Any]
    qos: int
    retain: bool


class Listener:
    """Subscribes to `topic` (QoS 1) on its own thread and keeps every message it gets."""

    def __init__(self, port: int, topic: str = "labd/#", *, host: str = "127.0.0.1",
                 **client_options: Any) -> None:
        self.port, self.topic, self.host = port, topic, host
        self.client_options = client_options
        self.messages: list[Received] = []
        self._lock = threading.Lock()
        self._subscribed = threading.Event()
        self._error: BaseException | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task[None] | None = None
        self._thread = threading.Thread(target=self._thread_main, daemon=True)

    def __enter__(self) -> Listener:
        """Start, and return once the broker has acknowledged the subscription."""
        self._thread.start()
        if not self._subscribed.wait(WAIT_S) or self._error is not None:
            raise AssertionError(f"the listener could not subscribe: {self._error!r}")
        return self

    def __exit__(self, *_: object) -> None:
        if self._loop is not None and self._task is not None and self._thread.is_alive():
            with contextlib.suppress(RuntimeError):  # the loop may have just ended by itself
                self._loop.call_soon_threadsafe(self._task.cancel)
        self._thread.join(WAIT_S)

    def received(self, topic_end: str = "") -> list[Received]:
        with self._lock:
            return [m for m in self.messages if m.topic.endswith(topic_end)]

    async def wait_for(self, predicate: Callable[[Received], bool]) -> Received:
        """The first message (so far or to come) that satisfies `predicate`."""
        deadline = time.monotonic() + WAIT_S
        while (found := self._first(predicate)) is None:
            self._check(deadline)
            await asyncio.sleep(0.01)
        return found

    def wait(self, predicate: Callable[[Received], bool], timeout_s: float = WAIT_S) -> Received:
        """`wait_for` for a test whose publisher runs in another process: this one blocks."""
        deadline = time.monotonic() + timeout_s
        while (found := self._first(predicate)) is None:
            self._check(deadline)
            time.sleep(0.01)
        return found

    def _first(self, predicate: Callable[[Received], bool]) -> Received | None:
        with self._lock:
            return next((m for m in self.messages if predicate(m)), None)

    def _check(self, deadline: float) -> None:
        if time.monotonic() > deadline:
            raise AssertionError(f"no such message in time; got {self.received()}")

    def _thread_main(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._task = asyncio.current_task()
        try:
            async with aiomqtt.Client(self.host, self.port, **self.client_options) as client:
                await client.subscribe(self.topic, qos=1)
                self._subscribed.set()
                async for message in client.messages:
                    assert isinstance(message.payload, bytes)
                    with self._lock:
                        self.messages.append(Received(
                            str(message.topic), json.loads(message.payload), message.qos,
                            message.retain))
        except asyncio.CancelledError:
            pass
        except aiomqtt.MqttError as exc:  # the broker went away: the record stays readable
            self._error = exc
        finally:
            self._subscribed.set()


def tls_files(folder: Path) -> dict[str, Path]:
    """A throwaway CA, a broker certificate for DNS:localhost only, and a client certificate,
    made with the openssl command line (EC keys: quick to generate)."""
    openssl = shutil.which("openssl")
    if openssl is None:
        pytest.skip("the openssl command is needed to make test certificates")

    def run(*args: str) -> None:
        subprocess.run([openssl, *args], check=True, capture_output=True, cwd=folder)

    key = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    run("req", "-x509", *key, "-keyout", "ca.key", "-out", "ca.crt", "-days", "2",
        "-subj", "/CN=labd test CA")
    for name, extension in (("server", "subjectAltName=DNS:localhost"),
                            ("client", "extendedKeyUsage=clientAuth")):
        run("req", *key, "-keyout", f"{name}.key", "-out", f"{name}.csr",
            "-subj", f"/CN=labd test {name}")
        (folder / f"{name}.ext").write_text(extension + "\n")
        run("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.crt", "-CAkey", "ca.key",
            "-CAcreateserial", "-out", f"{name}.crt", "-days", "2", "-extfile", f"{name}.ext")
    return {name: folder / name for name in
            ("ca.crt", "server.crt", "server.key", "client.crt", "client.key")}


def client_tls(files: dict[str, Path]) -> ssl.SSLContext:
    """The listener's TLS: trusts the test CA, presents the client certificate."""
    context = ssl.create_default_context(cafile=str(files["ca.crt"]))
    context.load_cert_chain(str(files["client.crt"]), str(files["client.key"]))
    context.check_hostname = False
    return context
