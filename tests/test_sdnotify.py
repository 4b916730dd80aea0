"""sd_notify against a real datagram socket, as systemd would hold it."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from pathlib import Path

import pytest

from labd.sdnotify import Notifier, reporting, status_line


@pytest.fixture
def notify_socket(tmp_path: Path):
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2.0)
    yield path, sock
    sock.close()


def test_messages_arrive_as_key_value_lines(notify_socket) -> None:
    path, sock = notify_socket
    notifier = Notifier({"NOTIFY_SOCKET": str(path)})
    notifier.ready("idle")
    lines = sock.recv(4096).decode().splitlines()
    assert "READY=1" in lines and "STATUS=idle" in lines
    notifier.stopping()
    assert "STOPPING=1" in sock.recv(4096).decode().splitlines()
    notifier.close()


async def test_watchdog_pings_at_half_the_interval(notify_socket) -> None:
    path, sock = notify_socket
    notifier = Notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "100000"})
    assert notifier.watchdog_interval_s == pytest.approx(0.05)
    task = asyncio.create_task(notifier.watchdog())
    sock.settimeout(5.0)
    pings = [await asyncio.to_thread(sock.recv, 4096) for _ in range(3)]
    task.cancel()
    assert pings == [b"WATCHDOG=1"] * 3


async def test_a_blocked_event_loop_stops_pinging(notify_socket) -> None:
    # The pings must come from the loop itself: a pinger thread would keep a hung daemon alive.
    path, sock = notify_socket
    arrivals: list[float] = []

    def receive() -> None:
        sock.settimeout(1.0)
        while (data := _recv_or_none(sock)) is not None:
            if data == b"WATCHDOG=1":
                arrivals.append(time.monotonic())

    receiver = threading.Thread(target=receive)
    receiver.start()
    notifier = Notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "100000"})
    task = asyncio.create_task(notifier.watchdog())
    await asyncio.sleep(0.2)
    blocked_at = time.monotonic()
    time.sleep(0.5)  # a blocking call on the loop: a hung daemon
    unblocked_at = time.monotonic()
    await asyncio.sleep(0.2)
    task.cancel()
    receiver.join()

    assert not any(blocked_at + 0.01 < t < unblocked_at for t in arrivals), arrivals
    assert any(t < blocked_at for t in arrivals) and any(t >= unblocked_at for t in arrivals)


def _recv_or_none(sock: socket.socket) -> bytes | None:
    try:
        return sock.recv(4096)
    except TimeoutError:
        return None


def test_without_a_socket_everything_is_a_no_op() -> None:
    notifier = Notifier({})
    assert not notifier.enabled and notifier.watchdog_interval_s is None
    notifier.ready()


def test_watchdog_for_another_pid_is_ignored(notify_socket) -> None:
    path, _ = notify_socket
    notifier = Notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "100000",
                         "WATCHDOG_PID": "1"})
    assert notifier.watchdog_interval_s is None


def test_a_reader_that_falls_behind_never_blocks_the_sender(notify_socket) -> None:
    # Nobody reads: the queue (net.unix.max_dgram_qlen, often 10) fills. A blocking send would
    # then freeze the daemon's event loop; pings are dropped and counted instead.
    path, _ = notify_socket
    notifier = Notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "100000"})
    sender = threading.Thread(target=lambda: [notifier.notify(wait_s=0.0, WATCHDOG=1)
                                              for _ in range(2000)], daemon=True)
    sender.start()
    sender.join(timeout=30)
    assert not sender.is_alive(), "the sender blocked on a full notify socket"
    assert notifier.dropped > 0
    notifier.stopping()  # a state message waits a little for room, then gives up too
    assert notifier.dropped > 1
    notifier.close()


def test_status_lines_follow_the_run() -> None:
    assert status_line("state", {"state": "idle", "reason": None}) == "idle"
    assert status_line("state", {"state": "paused", "reason": "trial 3 faulted: E-stop"}) == \
        "paused: trial 3 faulted: E-stop"
    assert status_line("trial.started", {"item_id": 3, "recipe": "scurve-928ms"}) == \
        "running trial 3: scurve-928ms"
    assert status_line("trial.finished", {"item_id": 3, "status": "done"}) == "trial 3 done"
    assert status_line("eta", {"eta_m": 0.001}) is None


def test_reporting_publishes_everything_and_reports_what_systemd_shows(notify_socket) -> None:
    path, sock = notify_socket
    published: list[str] = []
    notifier = Notifier({"NOTIFY_SOCKET": str(path)})
    publish = reporting(notifier, lambda topic, body: published.append(topic))
    publish("eta", {"eta_m": 0.001})
    publish("trial.started", {"item_id": 7, "recipe": "cyc"})
    assert published == ["eta", "trial.started"]
    assert sock.recv(4096) == b"STATUS=running trial 7: cyc"  # eta sent nothing
    notifier.close()
