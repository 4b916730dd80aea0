"""The MQTT publisher: the daemon enqueues, one task talks to the broker.

The daemon calls `publish_state`, `publish_trial` and `publish_eta` from its event loop; they
encode the event and return at once, so nothing the broker does (slow, gone, refusing) can delay
a trial. `run()` is a task that connects, sends what is waiting and, while the broker is away,
retries with exponential backoff. Meanwhile trial and η messages wait in a bounded outbox (full:
the oldest go, counted), and only the newest state is kept: the retained state is always the
current one, never a stale one replayed.

Topics (docs/architecture.md "MQTT telemetry"):
- `labd/<station>/state`, retained, QoS 1. Each connection first (re)publishes the newest state
  with `"online": true`; the last will, published by the broker when the connection is lost
  without a goodbye, replaces it with `"online": false, "state": "offline"`. `close()` does the
  same on purpose, since a clean disconnect does not fire the will, and so does a `run()`
  cancelled without `close()` (the daemon going down on an error).
- `labd/<station>/trial`, QoS 1: trial events, `"event"` being started, progress or finished.
- `labd/<station>/eta`, QoS 0: the live free-surface height, decimated to `eta_rate_hz`.

QoS 1 messages stay queued until the broker acknowledges them, so they arrive at least once (a
reconnect may repeat one whose acknowledgement was lost).
"""

from __future__ import annotations

import asyncio
import contextlib
import ssl
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import aiomqtt
import structlog

from labd.api.protocol import dumps
from labd.telemetry.config import MqttConfig
from labd.telemetry.decimate import Decimator
from labd.telemetry.outbox import Message, Outbox

log = structlog.get_logger("labd.telemetry")

TOPIC_ROOT = "labd"


@dataclass(frozen=True)
class Topics:
    state: str
    trial: str
    eta: str

    @classmethod
    def for_station(cls, station: str) -> Topics:
        if not station or any(c in station for c in "/+#\0"):
            raise ValueError(f"station {station!r} must be one non-empty MQTT topic level "
                             "(no '/', '+', '#')")
        base = f"{TOPIC_ROOT}/{station}"
        return cls(state=f"{base}/state", trial=f"{base}/trial", eta=f"{base}/eta")


@dataclass(frozen=True)
class TelemetryStats:
    """`queued`: trial/η messages waiting; `dropped`: lost to a full outbox since start;
    `published`: messages the broker took (acknowledged, for QoS 1); `attempts` and `connects`:
    connections tried and made; `eta_skipped`: η samples thinned out by the rate limit."""

    connected: bool
    attempts: int
    connects: int
    published: int
    queued: int
    dropped: int
    eta_skipped: int


class Telemetry:
    """Telemetry of one station. Call the `publish_*` methods from the event loop's thread."""

    def __init__(self, config: MqttConfig, station: str, *,
                 clock: Callable[[], float] = time.time) -> None:
        self.config = config
        self.station = station
        self.topics = Topics.for_station(station)
        self._clock = clock
        self._tls: ssl.SSLContext | None = config.tls.context()
        self._outbox = Outbox(config.backlog)
        self._eta = Decimator(config.eta_rate_hz)
        self._state: dict[str, Any] = {"state": "online"}
        self._state_at = clock()
        self._online = True
        self._state_pending = True
        self._wake = asyncio.Event()
        self._closing = asyncio.Event()
        self._finished = asyncio.Event()
        self._running = False
        self._connected = False
        self._attempts = 0
        self._connects = 0
        self._published = 0
        self._eta_skipped = 0

    # -- the daemon's side: enqueue only --------------------------------------------------------

    def publish_state(self, body: Mapping[str, Any]) -> None:
        """Make `body` (e.g. {"state": "running", "reason": None}) the station's state."""
        self._state, self._state_at = dict(body), self._clock()
        self._state_pending = True
        self._wake.set()

    def publish_trial(self, body: Mapping[str, Any]) -> None:
        """Queue a trial event (QoS 1)."""
        self._enqueue(Message(self.topics.trial, dumps({"at": self._clock(), **body}), qos=1))

    def publish_eta(self, t_ns: int, eta_m: float) -> None:
        """Offer an η sample (m) taken at monotonic `t_ns`; kept at most `eta_rate_hz` times a
        second (QoS 0)."""
        if not self._eta.accept(t_ns):
            self._eta_skipped += 1
            return
        payload = dumps({"at": self._clock(), "t_monotonic_ns": t_ns, "eta_m": eta_m})
        self._enqueue(Message(self.topics.eta, payload, qos=0))

    @property
    def stats(self) -> TelemetryStats:
        return TelemetryStats(connected=self._connected, attempts=self._attempts,
                              connects=self._connects, published=self._published,
                              queued=len(self._outbox), dropped=self._outbox.dropped,
                              eta_skipped=self._eta_skipped)

    def _enqueue(self, message: Message) -> None:
        self._outbox.put(message)
        self._wake.set()

    # -- the broker's side: one task ------------------------------------------------------------

    async def run(self) -> None:
        """Connect, deliver, reconnect with backoff; returns after `close()`. It never raises:
        every broker or network failure is logged and retried."""
        self._running = True
        delay_s = self.config.reconnect_min_s
        try:
            while not self._closing.is_set():
                self._attempts += 1
                try:
                    async with self._client() as client:
                        self._connected = True
                        self._connects += 1
                        delay_s = self.config.reconnect_min_s
                        log.info("mqtt.connected", host=self.config.host,
                                 port=self.config.broker_port, station=self.station)
                        try:
                            await self._serve(client)
                        except asyncio.CancelledError:
                            await self._last_word(client)
                            raise
                        return
                except aiomqtt.MqttError as exc:
                    log.warning("mqtt.unavailable", host=self.config.host,
                                port=self.config.broker_port, error=_reason(exc),
                                retry_in_s=delay_s, queued=len(self._outbox),
                                dropped=self._outbox.dropped)
                except Exception:
                    # Whatever else paho or TLS throws, telemetry must not take the daemon down.
                    log.exception("mqtt.error", retry_in_s=delay_s)
                finally:
                    self._connected = False
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(delay_s):
                        await self._closing.wait()
                delay_s = min(2 * delay_s, self.config.reconnect_max_s)
        finally:
            self._running = False
            self._finished.set()

    async def close(self, timeout_s: float = 2.0) -> None:
        """Publish the offline state and whatever is queued, then let `run()` return; gives up
        after `timeout_s` (s) if the broker is away or slow."""
        self._online = False
        self.publish_state({"state": "offline", "reason": "stopped"})
        self._closing.set()
        if self._running:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(timeout_s):
                    await self._finished.wait()

    def _client(self) -> aiomqtt.Client:
        config = self.config
        will = aiomqtt.Will(self.topics.state, self._will_payload(), qos=1, retain=True)
        return aiomqtt.Client(
            config.host, config.broker_port, identifier=config.identifier(self.station),
            username=config.username,
            password=config.password.get_secret_value() if config.password else None,
            will=will, keepalive=config.keepalive_s, timeout=config.timeout_s,
            tls_context=self._tls, tls_insecure=config.tls.insecure if self._tls else None)

    def _will_payload(self) -> bytes:
        return dumps({"station": self.station, "online": False, "state": "offline",
                      "reason": "connection lost"})

    def _state_payload(self) -> bytes:
        # Built when sent, so it carries the newest state and the drops counted so far; `at` is
        # when the state began.
        return dumps({"station": self.station, "online": self._online, "at": self._state_at,
                      "dropped": self._outbox.dropped, **self._state})

    async def _last_word(self, client: aiomqtt.Client) -> None:
        """Cancelled without `close()` (the daemon is going down on an error): leaving now
        disconnects cleanly, which fires no will, so say what the will would have said."""
        with contextlib.suppress(Exception):
            async with asyncio.timeout(1.0):
                await client.publish(self.topics.state, self._will_payload(), qos=1,
                                     retain=True)

    async def _serve(self, client: aiomqtt.Client) -> None:
        # A publish waiting for its PUBACK does not notice a dead connection; the message
        # iterator does (we subscribe to nothing, so it only ever ends with the connection).
        sender = asyncio.create_task(self._send_all(client))
        watcher = asyncio.create_task(_until_disconnected(client))
        try:
            done, _ = await asyncio.wait({sender, watcher}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in (sender, watcher):
                task.cancel()
            await asyncio.gather(sender, watcher, return_exceptions=True)
        for task in done:
            task.result()

    async def _send_all(self, client: aiomqtt.Client) -> None:
        """Send the state when it changed and then the outbox, oldest first; returns when
        closing and everything is out."""
        self._state_pending = True  # every connection starts by overwriting the will
        while True:
            message = self._next()
            if message is None:
                if self._closing.is_set():
                    return
                self._wake.clear()
                await self._wake.wait()
                continue
            try:
                await client.publish(message.topic, message.payload, qos=message.qos,
                                     retain=message.retain, timeout=self.config.timeout_s)
            except BaseException:
                self._give_back(message)
                raise
            self._published += 1

    def _next(self) -> Message | None:
        if self._state_pending:
            self._state_pending = False
            return Message(self.topics.state, self._state_payload(), qos=1, retain=True)
        return self._outbox.take()

    def _give_back(self, message: Message) -> None:
        if message.topic == self.topics.state:
            self._state_pending = True  # the payload is rebuilt from the newest state
        else:
            self._outbox.put_back(message)


async def _until_disconnected(client: aiomqtt.Client) -> None:
    async for _ in client.messages:
        pass


def _reason(error: aiomqtt.MqttError) -> str:
    # aiomqtt says "Disconnected during message iteration"; the cause says why.
    return f"{error}: {error.__cause__}" if error.__cause__ is not None else str(error)
