"""The life cycle the emulator's two TCP endpoints share: listen, accept, serve, stop.

One thread accepts; each connection is served in a thread of its own. Subclasses say what an
accepted connection becomes (`_admit`), how it is served (`_serve`) and how every connection is
cut (`_disconnect_all`). Fault injection common to both: `refuse(n)` closes the next n
connections as soon as they are accepted, as a controller that is not listening yet would.
"""

from __future__ import annotations

import contextlib
import socket
import threading
from abc import ABC, abstractmethod


class Listener(ABC):
    def __init__(self, name: str, host: str, port: int) -> None:
        self._name = name
        self._listener = socket.create_server((host, port))
        self.address: tuple[str, int] = self._listener.getsockname()[:2]
        self._running = False
        self._threads: list[threading.Thread] = []
        self._refusals = 0
        self._refusal_lock = threading.Lock()

    def start(self) -> None:
        self._running = True
        thread = threading.Thread(target=self._accept_loop, name=f"{self._name}-accept",
                                  daemon=True)
        thread.start()
        self._threads.append(thread)

    def stop(self) -> None:
        self._running = False
        with contextlib.suppress(OSError):  # on Linux, shutdown wakes the blocked accept()
            self._listener.shutdown(socket.SHUT_RDWR)
        self._listener.close()
        self._disconnect_all()
        for thread in self._threads:
            thread.join(timeout=1.0)

    def refuse(self, count: int) -> None:
        with self._refusal_lock:
            self._refusals += count

    def _accept_loop(self) -> None:
        while self._running:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            with self._refusal_lock:
                refused = self._refusals > 0
                self._refusals -= refused
            if refused:
                client.close()
                continue
            self._admit(client)
            thread = threading.Thread(target=self._serve, args=(client,),
                                      name=f"{self._name}-client", daemon=True)
            thread.start()
            self._threads = [t for t in self._threads if t.is_alive()] + [thread]

    @abstractmethod
    def _admit(self, client: socket.socket) -> None:
        """Take an accepted connection on (before its thread starts)."""

    @abstractmethod
    def _serve(self, client: socket.socket) -> None:
        """Serve one connection until it or the server closes (its own thread)."""

    @abstractmethod
    def _disconnect_all(self) -> None:
        """Cut every connection."""
