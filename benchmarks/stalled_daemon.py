"""`labd run` on a host that takes the daemon's core away now and then: the emulated controller's
tick thread is held `STALLED_DAEMON_MS` every `STALLED_DAEMON_EVERY_S` (environment), through
`Emulator.inject_host_stall`. The synthetic camera then waits for the emulated motion, as it
does when a loaded VM holds the daemon. Started by `bench_closed_loop.py --host-stall MS,EVERY_S`.
"""

from __future__ import annotations

import os
import sys
import threading
import time

from drivers.kawasaki.emulator import Emulator

_start = Emulator.start


def _start_held_now_and_then(self: Emulator) -> Emulator:
    """`Emulator.start`, then a thread that holds the tick thread periodically."""
    emulator = _start(self)
    stall_s = float(os.environ["STALLED_DAEMON_MS"]) / 1e3
    every_s = float(os.environ["STALLED_DAEMON_EVERY_S"])

    def stalls() -> None:
        while True:
            time.sleep(every_s)
            emulator.inject_host_stall(stall_s)

    threading.Thread(target=stalls, name="host-stalls", daemon=True).start()
    return emulator


if __name__ == "__main__":
    Emulator.start = _start_held_now_and_then  # type: ignore[method-assign]
    from labd.cli import main

    sys.argv = ["labd", "run"]
    sys.exit(main())
