"""systemd's notify protocol (sd_notify), spoken directly over the datagram socket.

With `Type=notify` systemd waits for READY=1; with `WatchdogSec=` it restarts the service when
WATCHDOG=1 stops arriving. The pings come from a task on the daemon's event loop, so a loop that is
stuck (a blocking call, a deadlock) stops pinging and systemd restarts it. Without
`NOTIFY_SOCKET` (a shell, the tests' plain runs) every call is a no-op.
"""

from __future__ import annotations

import asyncio
import os
import socket
from collections.abc import Callable, Mapping
from typing import Any

STATE_SEND_WAIT_S = 1.0
"""How long READY and STOPPING may wait for room in the notify socket's queue (s)."""


class Notifier:
    """Sends sd_notify messages to `$NOTIFY_SOCKET`, if set."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        # '@' names a socket in the abstract namespace, spelled with a leading NUL byte.
        self._address = "\0" + address[1:] if address.startswith("@") else address
        self._socket: socket.socket | None = None
        self.dropped = 0  # messages not sent because the reader's queue was full
        if self._address:
            self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        watchdog_for_us = usec.isdigit() and (not pid or pid == str(os.getpid()))
        self.watchdog_interval_s: float | None = (
            int(usec) / 1e6 / 2 if watchdog_for_us and int(usec) > 0 else None
        )

    @property
    def enabled(self) -> bool:
        return self._socket is not None

    def notify(self, *, wait_s: float = STATE_SEND_WAIT_S, **fields: str | int) -> None:
        """Send `KEY=value` lines, e.g. notify(READY=1, STATUS="running").

        A reader that falls behind fills its queue (net.unix.max_dgram_qlen, often 10 datagrams);
        the send then waits at most `wait_s` and the message is dropped (and counted), so the
        event loop is never frozen by it."""
        if self._socket is None:
            return
        message = "\n".join(f"{key}={value}" for key, value in fields.items())
        self._socket.settimeout(wait_s)
        try:
            self._socket.sendto(message.encode(), self._address)
        except (BlockingIOError, TimeoutError):
            self.dropped += 1
        except OSError:
            pass  # systemd may be gone already (during shutdown): nothing useful to do then

    def ready(self, status: str = "running") -> None:
        self.notify(READY=1, STATUS=status, MAINPID=os.getpid())

    def stopping(self, status: str = "stopping") -> None:
        self.notify(STOPPING=1, STATUS=status)

    async def watchdog(self) -> None:
        """Ping WATCHDOG=1 at half the configured interval, from the event loop, forever."""
        if self.watchdog_interval_s is None or self._socket is None:
            return
        while True:
            self.notify(wait_s=0.0, WATCHDOG=1)  # a missed ping is made good by the next one
            await asyncio.sleep(self.watchdog_interval_s)

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None


def status_line(topic: str, body: Mapping[str, Any]) -> str | None:
    """What `systemctl status labd` shows for a daemon event (None: no change)."""
    if topic == "state":
        reason = body.get("reason")
        return f"{body['state']}: {reason}" if reason else str(body["state"])
    if topic == "trial.started":
        return f"running trial {body['item_id']}: {body['recipe']}"
    if topic == "trial.finished":
        return f"trial {body['item_id']} {body['status']}"
    return None


def reporting(notifier: Notifier,
              publish: Callable[[str, Mapping[str, Any]], None]
              ) -> Callable[[str, Mapping[str, Any]], None]:
    """`publish`, also mirroring the run's state and trials into STATUS=."""
    def publish_and_report(topic: str, body: Mapping[str, Any]) -> None:
        publish(topic, body)
        if (line := status_line(str(topic), body)) is not None:
            notifier.notify(wait_s=0.0, STATUS=line)
    return publish_and_report
