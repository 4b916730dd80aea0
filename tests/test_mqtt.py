"""MQTT telemetry against a real mosquitto broker: topics, QoS, the retained state, the last
will, the backlog across a broker crash, TLS with client certificates and passwords; plus the
config's refusals, the outbox and the η decimation as properties."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import AsyncIterator, Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zmq
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from labd.config import Settings
from labd.telemetry import MqttConfig, MqttTls, Telemetry
from labd.telemetry.decimate import Decimator
from labd.telemetry.events import FanOutPublisher
from labd.telemetry.outbox import Message, Outbox
from tests.mqtt_broker import (
    MOSQUITTO,
    NO_MOSQUITTO,
    WAIT_S,
    Broker,
    Listener,
    Received,
    client_tls,
    free_port,
    started_broker,
    tls_files,
)

REPO = Path(__file__).resolve().parents[1]


# -- the broker and the publisher under test ---------------------------------------------------

@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Broker]:
    with started_broker(tmp_path) as broker:
        yield broker


def quick_config(port: int, **overrides: Any) -> MqttConfig:
    """Loopback, short keepalive and backoff so a test sees reconnects quickly."""
    options: dict[str, Any] = {"enabled": True, "host": "127.0.0.1", "port": port,
                               "keepalive_s": 2, "timeout_s": 5.0, "reconnect_min_s": 0.05,
                               "reconnect_max_s": 0.2}
    return MqttConfig(**(options | overrides))


@contextlib.asynccontextmanager
async def running(telemetry: Telemetry) -> AsyncIterator[Telemetry]:
    task = asyncio.create_task(telemetry.run())
    try:
        yield telemetry
    finally:
        await telemetry.close(timeout_s=WAIT_S)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def until(condition: Callable[[], bool]) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert time.monotonic() < deadline, "condition not reached"
        await asyncio.sleep(0.01)


def trial_numbers(listener: Listener) -> list[int]:
    return [m.body["n"] for m in listener.received("/trial")]


# -- messages on every topic --------------------------------------------------------------------

async def test_each_topic_carries_its_messages_with_its_qos(broker: Broker) -> None:
    telemetry = Telemetry(quick_config(broker.port, eta_rate_hz=10.0), "rig1")
    with Listener(broker.port) as listener:
        async with running(telemetry):
            telemetry.publish_state({"state": "running", "reason": None})
            telemetry.publish_trial({"event": "started", "item_id": 7, "recipe": "cyc"})
            telemetry.publish_eta(1_000_000_000, -0.0042)
            telemetry.publish_eta(1_050_000_000, -0.0050)  # 50 ms later: above 10 Hz, skipped
            telemetry.publish_eta(1_100_000_000, -0.0061)
            await listener.wait_for(lambda m: m.body.get("eta_m") == -0.0061)
            state = await listener.wait_for(lambda m: m.body.get("state") == "running")
    assert state.topic == "labd/rig1/state" and state.qos == 1
    assert state.body["online"] is True and state.body["station"] == "rig1"
    (trial,) = listener.received("/trial")
    assert trial.topic == "labd/rig1/trial" and trial.qos == 1
    assert trial.body["event"] == "started" and trial.body["item_id"] == 7
    eta = listener.received("/eta")
    assert [m.body["eta_m"] for m in eta] == [-0.0042, -0.0061]
    assert {m.qos for m in eta} == {0} and eta[0].body["t_monotonic_ns"] == 1_000_000_000
    assert telemetry.stats.eta_skipped == 1 and telemetry.stats.dropped == 0


async def test_a_late_subscriber_gets_the_newest_state_only(broker: Broker) -> None:
    telemetry = Telemetry(quick_config(broker.port), "rig1")
    async with running(telemetry):
        for state in ("idle", "running", "paused"):
            telemetry.publish_state({"state": state, "reason": "test"})
        await until(lambda: telemetry.stats.published >= 1)
        with Listener(broker.port, "labd/rig1/state") as late:
            retained = await late.wait_for(lambda m: True)
    # Only the newest state ever left the outbox: no stale "idle"/"running" was replayed.
    assert retained.retain and retained.body["state"] == "paused"
    assert [m.body["state"] for m in late.received()] == ["paused"]


async def test_close_marks_the_station_offline(broker: Broker) -> None:
    telemetry = Telemetry(quick_config(broker.port), "rig1")
    async with running(telemetry):
        telemetry.publish_state({"state": "running", "reason": None})
        await until(lambda: telemetry.stats.published >= 1)
    assert not telemetry.stats.connected
    with Listener(broker.port) as late:
        retained = await late.wait_for(lambda m: True)
    assert retained.retain and retained.body["online"] is False
    assert (retained.body["state"], retained.body["reason"]) == ("offline", "stopped")


async def test_cancelled_without_close_still_marks_the_station_offline(broker: Broker) -> None:
    telemetry = Telemetry(quick_config(broker.port), "rig1")
    task = asyncio.create_task(telemetry.run())
    telemetry.publish_state({"state": "running", "reason": None})
    await until(lambda: telemetry.stats.published >= 1)
    task.cancel()  # what the daemon's clean-up does when it goes down on an error
    with pytest.raises(asyncio.CancelledError):
        await task
    with Listener(broker.port) as late:
        retained = await late.wait_for(lambda m: True)
    assert retained.retain and retained.body["state"] == "offline"
    assert retained.body["reason"] == "connection lost"


@pytest.mark.parametrize("station", ["", "a/b", "rig+", "#"])
def test_a_station_must_be_one_topic_level(station: str) -> None:
    with pytest.raises(ValueError, match="one non-empty MQTT topic level"):
        Telemetry(MqttConfig(), station)


PUBLISHER_SCRIPT = textwrap.dedent("""
    import asyncio, sys
    from labd.telemetry import MqttConfig, Telemetry

    async def main() -> None:
        config = MqttConfig(enabled=True, host="127.0.0.1", port=int(sys.argv[1]), keepalive_s=1)
        telemetry = Telemetry(config, "doomed")
        task = asyncio.create_task(telemetry.run())
        telemetry.publish_state({"state": "running", "reason": None})
        while telemetry.stats.published < 1:
            await asyncio.sleep(0.01)
        print("published", flush=True)
        await task

    asyncio.run(main())
""")


async def test_the_last_will_marks_a_killed_publisher_offline(broker: Broker) -> None:
    with Listener(broker.port, "labd/doomed/state") as listener:
        process = subprocess.Popen([sys.executable, "-c", PUBLISHER_SCRIPT, str(broker.port)],
                                   cwd=REPO, stdout=subprocess.PIPE)
        try:
            assert process.stdout is not None
            lines = iter(process.stdout.readline, b"")  # structlog writes there too
            assert b"published\n" in lines, "the publisher exited"
            await listener.wait_for(lambda m: m.body["online"] is True)
        finally:
            process.send_signal(signal.SIGKILL)
            process.wait()
        will = await listener.wait_for(lambda m: m.body["online"] is False)
    assert will.body == {"station": "doomed", "online": False, "state": "offline",
                         "reason": "connection lost"}
    with Listener(broker.port, "labd/doomed/state") as late:
        retained = await late.wait_for(lambda m: True)
    assert retained.retain and retained.body["state"] == "offline"


# -- the broker crashes and comes back ---------------------------------------------------------

async def test_backlog_is_delivered_after_the_broker_restarts(broker: Broker) -> None:
    telemetry = Telemetry(quick_config(broker.port, backlog=100), "rig1")
    async with running(telemetry):
        with Listener(broker.port) as before:
            for n in range(5):
                telemetry.publish_trial({"event": "progress", "n": n})
            await before.wait_for(lambda m: m.body.get("n") == 4)
            # All acknowledged (the state and five trials): nothing is in flight at the crash.
            await until(lambda: telemetry.stats.published == 6)
            broker.kill()
        await until(lambda: not telemetry.stats.connected)
        for n in range(5, 30):
            telemetry.publish_trial({"event": "progress", "n": n})
        telemetry.publish_state({"state": "paused", "reason": "while the broker was down"})
        assert telemetry.stats.queued == 25
        # Blocking calls: the publisher's loop stands still until the listener is subscribed,
        # so everything it sends after the restart is seen.
        broker.start()
        with Listener(broker.port) as after:
            await after.wait_for(lambda m: m.body.get("n") == 29)
            state = await after.wait_for(lambda m: m.topic.endswith("/state"))
    assert trial_numbers(before) == list(range(5))
    assert trial_numbers(after) == list(range(5, 30))
    assert state.body["state"] == "paused" and state.body["dropped"] == 0
    assert telemetry.stats.connects == 2 and telemetry.stats.dropped == 0


async def test_an_overflowing_backlog_drops_the_oldest_and_counts_them(broker: Broker) -> None:
    telemetry = Telemetry(quick_config(broker.port, backlog=10), "rig1")
    async with running(telemetry):
        telemetry.publish_state({"state": "running", "reason": None})
        await until(lambda: telemetry.stats.published >= 1)
        broker.kill()
        await until(lambda: not telemetry.stats.connected)
        for n in range(25):
            telemetry.publish_trial({"event": "progress", "n": n})
        assert (telemetry.stats.queued, telemetry.stats.dropped) == (10, 15)
        broker.start()
        with Listener(broker.port) as after:
            await after.wait_for(lambda m: m.body.get("n") == 24)
            state = await after.wait_for(lambda m: m.topic.endswith("/state"))
    assert trial_numbers(after) == list(range(15, 25))
    assert state.body["dropped"] == 15 and state.body["state"] == "running"


async def test_no_broker_at_all_costs_the_caller_nothing(tmp_path: Path) -> None:
    telemetry = Telemetry(quick_config(free_port(), backlog=3), "rig1")
    async with running(telemetry):
        for n in range(5):
            telemetry.publish_trial({"event": "progress", "n": n})  # returns at once
        await until(lambda: telemetry.stats.attempts >= 3)
        assert telemetry.stats.connects == 0
    assert (telemetry.stats.queued, telemetry.stats.dropped) == (3, 2)


# -- the daemon's events, fanned out ---------------------------------------------------------

async def test_fan_out_sends_every_event_to_pub_and_the_right_ones_to_mqtt(
        broker: Broker) -> None:
    context = zmq.Context()
    pub, sub = context.socket(zmq.PUB), context.socket(zmq.SUB)
    try:
        port = pub.bind_to_random_port("tcp://127.0.0.1")
        sub.connect(f"tcp://127.0.0.1:{port}")
        sub.subscribe(b"")
        sub.setsockopt(zmq.RCVTIMEO, 50)
        telemetry = Telemetry(quick_config(broker.port), "rig1")
        events = FanOutPublisher(pub, telemetry)
        deadline = time.monotonic() + WAIT_S
        while True:  # PUB drops messages until the subscription has arrived
            assert time.monotonic() < deadline, "the SUB socket never subscribed"
            events.publish("probe", {})
            with contextlib.suppress(zmq.Again):
                sub.recv_multipart()
                break
        with Listener(broker.port) as listener:
            async with running(telemetry):
                events.publish("state", {"state": "running", "reason": None})
                events.publish("queue", {"change": "added"})
                events.publish("trial.finished", {"item_id": 3, "status": "done"})
                events.publish("eta", {"frame_id": 9, "eta_m": 0.002, "t_monotonic_ns": 5})
                with pytest.raises(ValueError, match="topic"):
                    events.publish("Bad Topic", {"state": "x"})
                await listener.wait_for(lambda m: m.topic.endswith("/eta"))
                await listener.wait_for(lambda m: m.body.get("state") == "running")
        zmq_topics = []
        with contextlib.suppress(zmq.Again):
            while True:
                zmq_topics.append(sub.recv_multipart()[0].decode())
    finally:
        pub.close(linger=0)
        sub.close(linger=0)
        context.term()
    assert [t for t in zmq_topics if t != "probe"] == ["state", "queue", "trial.finished", "eta"]
    mqtt = {m.topic.rsplit("/", 1)[1]: m.body for m in listener.received()
            if m.body.get("state") != "offline"}
    assert set(mqtt) == {"state", "trial", "eta"}
    assert mqtt["trial"]["event"] == "finished" and mqtt["trial"]["status"] == "done"
    assert mqtt["eta"]["eta_m"] == 0.002
    assert "x" not in [m.body.get("state") for m in listener.received()]


# -- TLS and passwords, against a broker that insists on both ----------------------------------

@pytest.fixture
def tls_broker(tmp_path: Path) -> Iterator[tuple[Broker, dict[str, Path]]]:
    if MOSQUITTO is None:  # before making certificates and a password file for it
        pytest.skip(NO_MOSQUITTO)
    files = tls_files(tmp_path)
    passwords = tmp_path / "passwords"
    subprocess.run(["mosquitto_passwd", "-c", "-b", str(passwords), "labd", "s3cret"],
                   check=True, capture_output=True)
    with started_broker(tmp_path, (
            f"cafile {files['ca.crt']}", f"certfile {files['server.crt']}",
            f"keyfile {files['server.key']}", "require_certificate true",
            "allow_anonymous false", f"password_file {passwords}")) as broker:
        yield broker, files


def tls_config(broker: Broker, files: dict[str, Path], *, insecure: bool = False,
               **overrides: Any) -> MqttConfig:
    tls = MqttTls(enabled=True, ca_file=files["ca.crt"], cert_file=files["client.crt"],
                  key_file=files["client.key"], insecure=insecure)
    options = {"host": "localhost", "tls": tls, "username": "labd", "password": "s3cret"}
    return quick_config(broker.port, **(options | overrides))


def tls_listener(broker: Broker, files: dict[str, Path]) -> Listener:
    return Listener(broker.port, tls_context=client_tls(files), tls_insecure=True,
                    username="labd", password="s3cret")


async def publishes(config: MqttConfig, listener: Listener) -> Received:
    telemetry = Telemetry(config, "tls")
    async with running(telemetry):
        telemetry.publish_trial({"event": "started", "item_id": 1})
        return await listener.wait_for(lambda m: m.topic.endswith("/trial"))


async def never_connects(config: MqttConfig) -> None:
    telemetry = Telemetry(config, "tls")
    async with running(telemetry):
        await until(lambda: telemetry.stats.attempts >= 2)
        assert telemetry.stats.connects == 0


async def test_tls_with_client_certificate_and_password(tls_broker) -> None:
    broker, files = tls_broker
    with tls_listener(broker, files) as listener:
        received = await publishes(tls_config(broker, files), listener)
    assert received.body["item_id"] == 1


async def test_tls_refusals(tls_broker) -> None:
    broker, files = tls_broker
    await never_connects(tls_config(broker, files, password="wrong"))
    # The broker's certificate names localhost, not 127.0.0.1.
    await never_connects(tls_config(broker, files, host="127.0.0.1"))
    with tls_listener(broker, files) as listener:
        received = await publishes(tls_config(broker, files, host="127.0.0.1", insecure=True),
                                   listener)
    assert received.body["event"] == "started"


# -- configuration --------------------------------------------------------------------------

@pytest.fixture
def pem_files(tmp_path: Path) -> dict[str, Path]:
    files = {name: tmp_path / f"{name}.pem" for name in ("ca", "cert", "key")}
    for path in files.values():
        path.write_text("not really PEM\n")
    return files


def test_every_tls_and_credential_combination_is_accepted_or_refused_by_name(
        pem_files: dict[str, Path]) -> None:
    for enabled, ca, cert, key, insecure, user, password in itertools.product(
            (False, True), repeat=7):
        tls = {"enabled": enabled, "insecure": insecure,
               **({"ca_file": pem_files["ca"]} if ca else {}),
               **({"cert_file": pem_files["cert"]} if cert else {}),
               **({"key_file": pem_files["key"]} if key else {})}
        options = {"tls": tls, **({"username": "u"} if user else {}),
                   **({"password": "p"} if password else {})}
        problems = []
        if cert != key:
            problems.append("mqtt.tls.cert_file and mqtt.tls.key_file go together")
        elif not enabled and (ca or cert or insecure):
            problems.append("mqtt.tls.enabled is false")
        if password and not user:
            problems.append("mqtt.password needs mqtt.username")
        case = f"{options}"
        if not problems:
            MqttConfig(**options)
            continue
        with pytest.raises(ValidationError) as refused:
            MqttConfig(**options)
        # One model's validator reports its first problem; the TLS section is checked first.
        assert problems[0] in str(refused.value), case


def test_tls_files_must_exist(tmp_path: Path) -> None:
    with pytest.raises(ValidationError) as refused:
        MqttConfig(tls={"enabled": True, "ca_file": tmp_path / "missing.crt"})
    assert "tls.ca_file" in str(refused.value) and "not point to a file" in str(refused.value)


def test_a_bad_pem_fails_when_telemetry_is_built(pem_files: dict[str, Path]) -> None:
    config = MqttConfig(enabled=True, tls={"enabled": True, "ca_file": pem_files["ca"]})
    with pytest.raises(OSError):  # ssl.SSLError: the daemon refuses to start, naming the cause
        Telemetry(config, "rig1")


@pytest.mark.parametrize(("options", "field"), [
    ({"port": 0}, "port"), ({"port": 65536}, "port"), ({"keepalive_s": 0}, "keepalive_s"),
    ({"keepalive_s": 70000}, "keepalive_s"), ({"backlog": 0}, "backlog"),
    ({"eta_rate_hz": 0}, "eta_rate_hz"), ({"eta_rate_hz": float("nan")}, "eta_rate_hz"),
    ({"host": ""}, "host"), ({"client_id": "has space"}, "client_id"),
    ({"reconnect_min_s": 0}, "reconnect_min_s"), ({"surprise": 1}, "surprise"),
])
def test_out_of_range_values_are_refused_by_name(options: dict[str, Any], field: str) -> None:
    with pytest.raises(ValidationError) as refused:
        MqttConfig(**options)
    assert field in str(refused.value)


def test_backoff_bounds_must_be_ordered() -> None:
    with pytest.raises(ValidationError, match=r"reconnect_min_s \(10.0\) must not exceed"):
        MqttConfig(reconnect_min_s=10, reconnect_max_s=1)


def test_default_port_follows_tls(pem_files: dict[str, Path]) -> None:
    assert MqttConfig().broker_port == 1883
    assert MqttConfig(tls={"enabled": True}).broker_port == 8883
    assert MqttConfig(port=1999, tls={"enabled": True}).broker_port == 1999
    assert MqttConfig().identifier("rig1") == "labd-rig1"


def test_settings_take_mqtt_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    assert Settings().mqtt.enabled is False  # labd runs without a broker by default
    for key, value in {"ENABLED": "true", "PORT": "1999", "USERNAME": "lab",
                       "PASSWORD": "hunter2", "TLS__ENABLED": "true"}.items():
        monkeypatch.setenv(f"LABD_MQTT__{key}", value)
    settings = Settings()
    assert (settings.mqtt.enabled, settings.mqtt.broker_port) == (True, 1999)
    assert settings.mqtt.password is not None
    assert settings.mqtt.password.get_secret_value() == "hunter2"
    # The config snapshot in every MCAP file must not carry the password.
    assert "hunter2" not in str(settings.model_dump(mode="json"))


# -- the outbox and the decimator, as properties ------------------------------------------------

@given(capacity=st.integers(1, 8),
       operations=st.lists(st.sampled_from(["put", "take", "fail"]), max_size=80))
def test_outbox_keeps_the_newest_in_order_and_counts_every_loss(
        capacity: int, operations: list[str]) -> None:
    outbox = Outbox(capacity)
    put, delivered, in_flight = 0, [], None
    for operation in operations:
        if operation == "put":
            outbox.put(Message("t", str(put).encode(), qos=1))
            put += 1
        elif in_flight is None:
            in_flight = outbox.take()
        elif operation == "take":  # delivered
            delivered.append(int(in_flight.payload))
            in_flight = None
        else:  # delivery failed: back to the front
            outbox.put_back(in_flight)
            in_flight = None
        assert len(outbox) <= capacity
        held = len(outbox) + (in_flight is not None)
        assert put == len(delivered) + outbox.dropped + held
    rest = [int(m.payload) for m in iter(outbox.take, None)]
    assert delivered + rest == sorted(delivered + rest)  # FIFO: never out of order
    if in_flight is None and outbox.dropped and rest:
        assert rest[-1] == put - 1  # what survives a drop is the newest


@given(rate_hz=st.floats(1.0, 100.0),
       gaps_ms=st.lists(st.floats(0.0, 300.0), min_size=1, max_size=200))
def test_decimator_never_exceeds_its_rate_and_never_starves(
        rate_hz: float, gaps_ms: list[float]) -> None:
    decimator = Decimator(rate_hz)
    times = list(itertools.accumulate(round(g * 1e6) for g in gaps_ms))
    kept: list[int] = []
    for t in times:
        if decimator.accept(t):
            kept.append(t)
        else:
            # Refused only while less than a period has passed since the last kept sample.
            assert t - kept[-1] < decimator.period_ns
    assert kept[0] == times[0]
    for i, j in itertools.combinations(range(len(kept)), 2):
        assert kept[j] - kept[i] > (j - i - 1) * decimator.period_ns


def test_decimator_halves_a_jittered_20_hz_stream_to_10_hz() -> None:
    decimator = Decimator(10.0)
    jitter_ms = itertools.cycle((0.0, 9.0, -7.0, 4.0, -12.0))
    times = [round((50.0 * k + next(jitter_ms)) * 1e6) for k in range(1, 201)]
    kept = [t for t in times if decimator.accept(t)]
    assert len(kept) == 100
