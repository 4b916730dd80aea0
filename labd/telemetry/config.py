"""The `[mqtt]` section: where telemetry goes, how it authenticates, how much it buffers.

Off by default, so `labd` runs on a machine without a broker. Every combination that cannot work
(a client certificate without its key, a password without a user name, TLS files while TLS is
off) is refused here, naming the keys, rather than failing later at the first connection.
"""

from __future__ import annotations

import ssl

from pydantic import BaseModel, ConfigDict, Field, FilePath, SecretStr, model_validator

PLAIN_PORT = 1883
TLS_PORT = 8883


class MqttTls(BaseModel):
    """TLS to the broker. `ca_file` None trusts the system's CAs; `cert_file` + `key_file` add a
    client certificate; `insecure` skips the host-name check (the chain is still verified)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = False
    ca_file: FilePath | None = Field(default=None, description="PEM CA bundle for the broker")
    cert_file: FilePath | None = Field(default=None, description="PEM client certificate")
    key_file: FilePath | None = Field(default=None, description="PEM key of cert_file")
    insecure: bool = Field(default=False,
                           description="accept a broker certificate for another host name")

    @model_validator(mode="after")
    def _consistent(self) -> MqttTls:
        if (self.cert_file is None) != (self.key_file is None):
            raise ValueError("mqtt.tls.cert_file and mqtt.tls.key_file go together: "
                             "a client certificate needs its key")
        if not self.enabled:
            given = [name for name in ("ca_file", "cert_file", "key_file")
                     if getattr(self, name) is not None]
            if self.insecure:
                given.append("insecure")
            if given:
                raise ValueError(f"mqtt.tls.{', mqtt.tls.'.join(given)} set but "
                                 "mqtt.tls.enabled is false")
        return self

    def context(self) -> ssl.SSLContext | None:
        """The client's SSL context (reads the files: a bad PEM raises `ssl.SSLError` here)."""
        if not self.enabled:
            return None
        context = ssl.create_default_context(
            cafile=str(self.ca_file) if self.ca_file is not None else None)
        if self.cert_file is not None and self.key_file is not None:
            context.load_cert_chain(str(self.cert_file), str(self.key_file))
        context.check_hostname = not self.insecure
        return context


class MqttConfig(BaseModel):
    """Telemetry to an MQTT broker (topics `labd/<station>/state|trial|eta`)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = Field(default=False, description="publish telemetry at all")
    host: str = Field(default="localhost", min_length=1, description="broker host name or IP")
    port: int | None = Field(default=None, ge=1, le=65535,
                             description=f"broker port; None: {PLAIN_PORT}, or {TLS_PORT} "
                                         "with TLS")
    client_id: str | None = Field(default=None, min_length=1, max_length=64,
                                  pattern=r"^[A-Za-z0-9_.-]+$",
                                  description="MQTT client identifier; None: labd-<station>")
    username: str | None = Field(default=None, min_length=1)
    password: SecretStr | None = None
    tls: MqttTls = MqttTls()
    keepalive_s: int = Field(default=30, ge=1, le=65535,
                             description="MQTT keepalive (s); the broker sends the last will "
                                         "about 1.5× this after the daemon dies")
    timeout_s: float = Field(default=10.0, gt=0, le=600, allow_inf_nan=False,
                             description="longest wait for CONNACK or PUBACK (s)")
    backlog: int = Field(default=10_000, ge=1, le=1_000_000,
                         description="trial and η messages kept while the broker is away; "
                                     "beyond it the oldest are dropped")
    eta_rate_hz: float = Field(default=10.0, gt=0, le=1000, allow_inf_nan=False,
                               description="most η samples published per second")
    reconnect_min_s: float = Field(default=0.5, gt=0, le=3600, allow_inf_nan=False,
                                   description="first wait before reconnecting (s)")
    reconnect_max_s: float = Field(default=30.0, gt=0, le=3600, allow_inf_nan=False,
                                   description="longest wait between reconnects (s)")

    @model_validator(mode="after")
    def _consistent(self) -> MqttConfig:
        if self.password is not None and self.username is None:
            raise ValueError("mqtt.password needs mqtt.username")
        if self.reconnect_min_s > self.reconnect_max_s:
            raise ValueError(f"mqtt.reconnect_min_s ({self.reconnect_min_s}) must not exceed "
                             f"mqtt.reconnect_max_s ({self.reconnect_max_s})")
        return self

    @property
    def broker_port(self) -> int:
        if self.port is not None:
            return self.port
        return TLS_PORT if self.tls.enabled else PLAIN_PORT

    def identifier(self, station: str) -> str:
        return self.client_id or f"labd-{station}"

