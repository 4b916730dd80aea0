"""systemd's notify protocol (sd_notify), spoken directly over the datagram socket.

With `Type=notify` systemd waits for READY=1; with `WatchdogSec=` it restarts the service when
WATCHDOG=1 stops arriving. The pings come from a task on the daemon's event loop, so a loop that is
stuck (a blocking call, a deadlock) stops pinging and systemd restarts it. Without
`NOTIFY_SOCKET` (a shell, the tests' plain runs) every call is a no-op.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
from collections.abc import Mapping


class Notifier:
    """Sends sd_notify messages to `$NOTIFY_SOCKET`, if set."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        # '@' names a socket in the abstract namespace, spelled with a leading NUL byte.
        self._address = "\0" + address[1:] if address.startswith("@") else address
        self._socket: socket.socket | None = None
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

    def notify(self, **fields: str | int) -> None:
        """Send `KEY=value` lines, e.g. notify(READY=1, STATUS="running")."""
        if self._socket is None:
            return
        message = "\n".join(f"{key}={value}" for key, value in fields.items())
        # systemd may be gone already (during shutdown); there is nothing useful to do then.
        with contextlib.suppress(OSError):
            self._socket.sendto(message.encode(), self._address)

    def ready(self, status: str = "running") -> None:
        self.notify(READY=1, STATUS=status, MAINPID=os.getpid())

    def stopping(self, status: str = "stopping") -> None:
        self.notify(STOPPING=1, STATUS=status)

    def status(self, text: str) -> None:
        self.notify(STATUS=text)

    async def watchdog(self) -> None:
        """Ping WATCHDOG=1 at half the configured interval, from the event loop, forever."""
        if self.watchdog_interval_s is None or self._socket is None:
            return
        while True:
            self.notify(WATCHDOG=1)
            await asyncio.sleep(self.watchdog_interval_s)

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None
