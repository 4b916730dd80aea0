"""MQTT telemetry: the station's state, trial events and live η for the lab's dashboards.

- `config`: the `[mqtt]` settings (broker, TLS, credentials, backlog, η rate, backoff).
- `publisher`: `Telemetry`, non-blocking `publish_*` for the daemon and the `run()` task.
- `outbox`: the bounded FIFO that waits for the broker (oldest dropped, counted).
- `decimate`: thins η to the configured rate.
- `events`: `FanOutPublisher`, the daemon's events to ZeroMQ PUB and MQTT at once.
"""

from labd.telemetry.config import MqttConfig, MqttTls
from labd.telemetry.publisher import Telemetry, TelemetryStats, Topics

__all__ = ["MqttConfig", "MqttTls", "Telemetry", "TelemetryStats", "Topics"]
