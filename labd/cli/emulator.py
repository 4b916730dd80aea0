"""`labd emulator`: run the Kawasaki F60 controller emulator on its own, until interrupted."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

from drivers.kawasaki.emulator import Emulator, EmulatorConfig


def register(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser(
        "emulator", help="run the Kawasaki controller emulator (AS command channel + RTC)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to bind (default 127.0.0.1; keep it on loopback)")
    parser.add_argument("--command-port", type=int, default=0,
                        help="AS command channel TCP port (default 0: a free port)")
    parser.add_argument("--rtc-port", type=int, default=0,
                        help="RTC endpoint TCP port (default 0: a free port)")
    parser.add_argument("--drift-ppm", type=float, default=EmulatorConfig().drift_ppm,
                        help="controller clock rate error (ppm)")
    parser.add_argument("--cycle", type=float, default=EmulatorConfig().cycle,
                        help="RTC cycle (s)")
    parser.set_defaults(handler=emulator_command)


def emulator_command(args: argparse.Namespace) -> int:
    for name in ("command_port", "rtc_port"):
        port = getattr(args, name)
        if not 0 <= port < 65536:
            raise ValueError(f"--{name.replace('_', '-')} = {port} must be in 0…65535")
    config = EmulatorConfig(drift_ppm=args.drift_ppm, cycle=args.cycle)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with Emulator(config, host=args.host, command_port=args.command_port,
                  rtc_port=args.rtc_port) as emulator:
        # one JSON line on stdout so a parent process can find the bound ports
        print(json.dumps({"command": list(emulator.command_address),
                          "rtc": list(emulator.rtc_address)}), flush=True)
        stop.wait()
    print("emulator stopped", file=sys.stderr)
    return 0
