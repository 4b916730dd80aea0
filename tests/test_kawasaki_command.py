"""The command channel over real loopback sockets against the emulator's AS server."""

from __future__ import annotations

import asyncio
import math
import select
import socket
import threading
from collections.abc import AsyncIterator, Iterator

import numpy as np
import pytest

from drivers.kawasaki.command_client import Backoff, CommandClient
from drivers.kawasaki.emulator import Emulator, EmulatorConfig, EmulatorError
from drivers.kawasaki.faults import (
    CommandRejectedError,
    CommandTimeoutError,
    LinkDownError,
    ProtocolError,
)
from drivers.kawasaki.kinematics import HOME_JOINTS, Arm
from drivers.kawasaki.protocol import ErrorCode, parse_reply

FAST = Backoff(initial=0.01, factor=2.0, maximum=0.05)


@pytest.fixture
def emulator() -> Iterator[Emulator]:
    with Emulator(EmulatorConfig(drift_ppm=0)) as emu:
        yield emu


@pytest.fixture
async def client(emulator: Emulator) -> AsyncIterator[CommandClient]:
    host, port = emulator.command_address
    async with CommandClient(host, port, timeout=0.5, heartbeat_interval=0.1,
                             backoff=FAST) as c:
        yield c


async def wait_for(predicate, timeout: float = 3.0) -> None:  # type: ignore[no-untyped-def]
    """Poll until `predicate()` holds; fails the test (does not hang) after `timeout` s."""
    async with asyncio.timeout(timeout):
        while not await predicate():
            await asyncio.sleep(0.01)


async def test_status_of_a_fresh_controller(client: CommandClient) -> None:
    await client.ping()
    status = await client.status()
    assert status.mode == "REPEAT" and status.motor_on and not status.estop
    assert status.error_code == 0 and not status.rtc and status.program == "-"
    assert status.problems() == []


async def test_where_reports_the_forward_kinematics_in_mm_and_degrees(
        client: CommandClient) -> None:
    pose, joints = await client.where()
    assert joints == pytest.approx(HOME_JOINTS, abs=1e-5)
    expected = Arm().forward(HOME_JOINTS)
    assert pose.distance_to(expected) < 1e-6
    assert pose.orientation_error(expected) < 1e-5


async def test_shared_variables_round_trip_and_unknown_ones_are_refused(
        client: CommandClient) -> None:
    await client.set("labd_trial", 42)
    assert await client.get("labd_trial") == 42
    with pytest.raises(CommandRejectedError) as info:
        await client.get("nosuchvar")
    assert info.value.code == ErrorCode.UNKNOWN_VARIABLE
    with pytest.raises(CommandRejectedError, match="labd_hbtmo"):
        await client.set("labd_hbtmo", -1)


async def test_home_runs_until_the_arm_is_home(client: CommandClient, emulator: Emulator) -> None:
    emulator.model.commanded[0] = 0.05  # the arm is 0.05 rad off home on J1
    emulator.model.servo.position[0] = 0.05
    await client.home()

    async def done() -> bool:
        return not (await client.status()).busy
    await wait_for(done)
    _, joints = await client.where()
    assert joints == pytest.approx(HOME_JOINTS, abs=1e-3)


async def test_estop_is_reported_and_ereset_refused_until_released(
        client: CommandClient, emulator: Emulator) -> None:
    emulator.press_estop()
    status = await client.status()
    assert status.estop and status.error_code == EmulatorError.EMERGENCY_STOP
    assert any("emergency stop" in p for p in status.problems())
    with pytest.raises(CommandRejectedError) as info:
        await client.ereset()
    assert info.value.code == ErrorCode.WRONG_STATE
    with pytest.raises(CommandRejectedError):
        await client.rtc_start()
    emulator.release_estop()
    await client.ereset()
    assert (await client.status()).error_code == 0


async def test_garbage_reply_is_a_protocol_error_then_the_link_recovers(
        client: CommandClient, emulator: Emulator) -> None:
    emulator.garble_replies(1)
    with pytest.raises(ProtocolError, match="link was reset"):
        await client.status()
    assert not client.connected
    await client.ping()  # reconnects by itself
    assert client.reconnects == 1 and client.protocol_errors == 1


async def test_dropped_link_reconnects_with_backoff(client: CommandClient,
                                                    emulator: Emulator) -> None:
    emulator.refuse_connections(command=3)  # the first 3 reconnect attempts are cut at once
    emulator.drop_command_link()

    async def answers() -> bool:
        try:
            await client.ping()
        except (LinkDownError, ProtocolError):
            return False
        return True
    await wait_for(answers)
    assert client.reconnects >= 1


async def test_unreachable_server_raises_link_down_after_the_attempts() -> None:
    with socket.socket() as probe:  # a port with nobody listening
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    c = CommandClient("127.0.0.1", port, timeout=0.2, heartbeat_interval=0, backoff=FAST,
                      connect_attempts=3)
    with pytest.raises(LinkDownError, match="after 3 attempts"):
        await c.connect()


async def test_silent_server_times_out_and_nothing_hangs() -> None:
    listener = socket.create_server(("127.0.0.1", 0))
    accepted: list[socket.socket] = []
    thread = threading.Thread(target=lambda: accepted.append(listener.accept()[0]), daemon=True)
    thread.start()
    c = CommandClient("127.0.0.1", listener.getsockname()[1], timeout=0.1, heartbeat_interval=0)
    try:
        with pytest.raises(CommandTimeoutError, match="no reply to STATUS"):
            await c.status()
        assert not c.connected
    finally:
        await c.close()
        for s in accepted:
            s.close()
        listener.close()


async def test_heartbeat_timeout_holds_the_robot(emulator: Emulator) -> None:
    host, port = emulator.command_address
    async with CommandClient(host, port, heartbeat_interval=0) as c:  # no heartbeat
        await c.set("labd_hbtmo", 0.1)
        await c.rtc_start()

        async def held() -> bool:
            return emulator.model.held
        await wait_for(held)
        status = await c.status()
    assert status.held and not status.rtc and status.error_code == EmulatorError.HEARTBEAT_TIMEOUT


async def test_heartbeat_keeps_a_healthy_link_alive(emulator: Emulator) -> None:
    host, port = emulator.command_address
    async with CommandClient(host, port, heartbeat_interval=0.02) as c:
        await c.set("labd_hbtmo", 0.15)
        await c.rtc_start()
        served = emulator.command_server.requests_served  # type: ignore[union-attr]

        async def beats() -> bool:  # several heartbeat periods pass
            return emulator.command_server.requests_served > served + 15  # type: ignore[union-attr]
        await wait_for(beats)
        status = await c.status()
        assert status.rtc and not status.held and status.error_code == 0
        await c.rtc_stop()


async def test_a_heartbeat_cancelled_while_it_drops_the_link_still_ends(
        client: CommandClient, monkeypatch: pytest.MonkeyPatch) -> None:
    """close() cancels the heartbeat and waits for it; a cancellation that lands while a failed
    ping is closing the link must end the task, or close() (and a daemon's stop) never returns."""
    closing = asyncio.Event()

    async def slow_close() -> None:
        closing.set()
        await asyncio.Event().wait()  # a peer that takes its time to close

    assert client._writer is not None
    monkeypatch.setattr(client._writer, "wait_closed", slow_close)
    dropping = asyncio.create_task(client._drop())
    await asyncio.wait_for(closing.wait(), 3.0)
    dropping.cancel()
    with pytest.raises(asyncio.CancelledError):
        await asyncio.wait_for(dropping, 3.0)
    async with asyncio.timeout(3.0):
        await client.close()


async def test_a_cancelled_close_is_cancelled_while_the_heartbeat_winds_down(
        client: CommandClient, monkeypatch: pytest.MonkeyPatch) -> None:
    """close() waits for the cancelled heartbeat; a cancellation of close() itself reaches its
    caller rather than being taken for the heartbeat's own."""
    pinging, winding_down, released = asyncio.Event(), asyncio.Event(), asyncio.Event()

    async def slow_ping() -> None:
        pinging.set()
        try:
            await asyncio.Event().wait()
        except asyncio.CancelledError:
            winding_down.set()
            await released.wait()
            raise

    monkeypatch.setattr(client, "ping", slow_ping)
    await asyncio.wait_for(pinging.wait(), 3.0)
    closing = asyncio.create_task(client.close())
    await asyncio.wait_for(winding_down.wait(), 3.0)
    closing.cancel()
    with pytest.raises(asyncio.CancelledError):
        await asyncio.wait_for(closing, 3.0)
    released.set()
    async with asyncio.timeout(3.0):
        await client.close()


async def test_where_angles_are_radians(client: CommandClient) -> None:
    _, joints = await client.where()
    assert joints[2] == pytest.approx(math.radians(90), abs=1e-5)


def test_server_answers_every_garbage_line_with_one_parseable_reply(emulator: Emulator) -> None:
    """Whatever arrives, the AS server answers each line once, in the protocol, and keeps going."""
    rng = np.random.default_rng(7)
    lines = [bytes(rng.integers(0, 256, size=int(rng.integers(0, 120)), dtype=np.uint8))
             .replace(b"\n", b"") + b"\n" for _ in range(40)]
    lines += [b"LABD1 5 PING\n", b"LABD1 6 SET labd_trial 1e400\n", b"LABD1 7 GET labd_trial\n"]
    with socket.create_connection(emulator.command_address, timeout=2) as sock:
        sock.sendall(b"".join(lines))
        stream = sock.makefile("rb")
        replies = [parse_reply(stream.readline()) for _ in lines]
    assert all(not r.ok for r in replies[:40])
    assert replies[40].ok and replies[40].fields == ("PONG",) and replies[40].seq == 5
    assert not replies[41].ok and replies[41].code == ErrorCode.BAD_ARGUMENT
    assert replies[42].ok and replies[42].seq == 7


@pytest.mark.parametrize("length", [255, 300, 4096, 10_000])
def test_an_over_long_line_gets_exactly_one_reply_and_the_next_is_in_step(
        emulator: Emulator, length: int) -> None:
    """ERR 13 once, whatever the length and however the line is split into segments; the rest of
    the line up to its LF is discarded, so the following request gets its own reply."""
    long_line = b"LABD1 1 SET labd_trial " + b"9" * length + b"\n"
    with socket.create_connection(emulator.command_address, timeout=2) as sock:
        stream = sock.makefile("rb")
        for start in range(0, len(long_line), 200):  # segments, as TCP may deliver them
            sock.sendall(long_line[start:start + 200])
        sock.sendall(b"LABD1 2 PING\n")
        first, second = parse_reply(stream.readline()), parse_reply(stream.readline())
        sock.sendall(b"LABD1 3 GET labd_trial\n")
        third = parse_reply(stream.readline())
    assert not first.ok and first.code == ErrorCode.TOO_LONG
    assert second.ok and second.seq == 2 and second.fields == ("PONG",)
    assert third.ok and third.seq == 3 and float(third.fields[1]) == 0  # the SET never ran


class RecordingServer:
    """A line server that answers PING after a pause and records whether another line had
    already arrived when it answered: a client that pipelined would show up as an overlap."""

    def __init__(self) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.address = self.server.getsockname()
        self.lines: list[bytes] = []
        self.overlaps = 0
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        client, _ = self.server.accept()
        buffer = b""
        while True:
            while b"\n" not in buffer:
                data = client.recv(4096)
                if not data:
                    return
                buffer += data
            line, buffer = buffer.split(b"\n", 1)
            self.lines.append(line)
            # wait long enough for a pipelined line to arrive before answering this one
            if buffer or select.select([client], [], [], 0.05)[0]:
                self.overlaps += 1
            client.sendall(b"LABD1 " + line.split()[1] + b" OK PONG\n")

    def close(self) -> None:
        self.server.close()


async def test_the_client_sends_one_request_at_a_time() -> None:
    """AS's TCP_RECV returns whatever segment arrived, so two requests in flight could reach
    labd_srv as one line: concurrent callers are serialised by the client."""
    server = RecordingServer()
    try:
        async with CommandClient(*server.address, timeout=2.0, heartbeat_interval=60) as client:
            await asyncio.gather(*(client.ping() for _ in range(6)))
        assert len(server.lines) == 6 and server.overlaps == 0
    finally:
        server.close()


@pytest.mark.parametrize(("command", "args", "match"), [
    ("GET", ("Labd-trial",), "variable name"),
    ("SET", ("labd_trial", "abc"), "number"),
    ("PING", ("extra",), "argument"),
    ("SET", ("labd_trial", "1" * 300), "longer than MAX_LINE"),
])
async def test_what_labd_srv_does_not_check_the_client_refuses_before_sending(
        command: str, args: tuple[str, ...], match: str) -> None:
    server = RecordingServer()
    try:
        async with CommandClient(*server.address, timeout=2.0, heartbeat_interval=60) as client:
            with pytest.raises(ValueError, match=match):
                await client.request(command, *args)
            await client.ping()  # the link is still in step
        assert [line.split()[2] for line in server.lines] == [b"PING"]
    finally:
        server.close()
