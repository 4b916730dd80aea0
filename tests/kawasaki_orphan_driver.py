"""A driver process for tests/test_kawasaki_orphan.py: a `Robot` over `ProcessKrnx` (the RT child)
against a `labd emulator` running elsewhere, streaming a long recipe until it is killed.

    python -m tests.kawasaki_orphan_driver HOST COMMAND_PORT RTC_PORT

Prints one JSON line, {"rt_child": pid}, once the stream is well under way, then keeps going.
"""

from __future__ import annotations

import asyncio
import functools
import json
import sys

from drivers.kawasaki.command_client import CommandClient
from drivers.kawasaki.emulator_client import EmulatorKrnx
from drivers.kawasaki.robot import Robot
from drivers.kawasaki.rt_process import ProcessKrnx
from tests.kawasaki_helpers import cycloid

ANNOUNCE_AFTER = 50  # samples


async def main(host: str, command_port: int, rtc_port: int) -> None:
    krnx = ProcessKrnx(functools.partial(EmulatorKrnx, host, rtc_port))
    async with Robot(CommandClient(host, command_port), krnx) as robot:
        start = await robot.pose()
        async for feedback in robot.run(cycloid(0.05, 20.0), start):
            if feedback.sent == ANNOUNCE_AFTER:
                process = krnx._process
                assert process is not None
                print(json.dumps({"rt_child": process.pid}), flush=True)


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3])))
