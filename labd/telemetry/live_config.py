"""The `live` table of the config: the Foxglove WebSocket live view."""

from __future__ import annotations

import ipaddress

from pydantic import BaseModel, ConfigDict, Field, model_validator


class LiveConfig(BaseModel):
    """Serve the trial topics live over the Foxglove WebSocket protocol (read-only)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = Field(default=False, description="start the live view with the daemon")
    host: str = Field(default="127.0.0.1", min_length=1,
                      description="address to bind; loopback unless allow_remote")
    port: int = Field(default=8765, ge=0, le=65535, description="TCP port (0: any free port)")
    allow_remote: bool = Field(default=False,
                               description="allow a non-loopback host (the view is read-only "
                                           "but unauthenticated: anyone who reaches it sees it)")
    image_rate_hz: float = Field(default=10.0, gt=0, le=1000, allow_inf_nan=False,
                                 description="camera frames sent per second (decimated)")
    backlog_messages: int = Field(default=4096, ge=16, le=1_000_000,
                                  description="messages waiting to be sent before the oldest "
                                              "is dropped (the recorder is never held up)")

    @model_validator(mode="after")
    def _loopback_unless_told(self) -> LiveConfig:
        if not self.allow_remote and not _is_loopback(self.host):
            raise ValueError(f"live.host {self.host!r} is not loopback; set live.allow_remote "
                             "= true to serve it beyond this machine")
        return self


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name could resolve anywhere
