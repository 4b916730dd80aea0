"""Issue 12 item 9: the RT child must not outlive its parent.

`labd emulator` runs as a process of its own; a driver process streams to it through the RT
child (`ProcessKrnx`). The driver is killed with SIGKILL mid-motion: the child must see it (the
lifeline pipe closes), stop the stream at its next cycle and hold the robot program, so the
emulator reports the program held, the RTC switch off and no error (a heartbeat timeout would
show error 6003), and the child exits.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from drivers.kawasaki.command_client import CommandClient, ControllerStatus
from drivers.kawasaki.emulator import Emulator
from drivers.kawasaki.emulator_client import EmulatorKrnx
from drivers.kawasaki.faults import KrnxError
from drivers.kawasaki.robot import Robot
from drivers.kawasaki.rt_process import ProcessKrnx
from tests.kawasaki_helpers import cycloid

REPO = Path(__file__).resolve().parent.parent
STARTUP_TIMEOUT = 60.0  # s for a fresh interpreter to start and report, on a loaded machine
pytestmark = pytest.mark.slow


def _spawn(*args: str) -> subprocess.Popen[str]:
    """`python ARGS` with stdout on a pipe (read by `_json_line`, then drained) and stderr in a
    temporary file, so that neither can fill up and block the process."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, *args], stdout=subprocess.PIPE,
                            stderr=tempfile.TemporaryFile(), text=True, env=env, cwd=REPO)


def _drain(fd: int) -> None:
    with contextlib.suppress(OSError):
        while os.read(fd, 65536):
            pass


def _json_line(process: subprocess.Popen[str], what: str) -> dict[str, object]:
    """The first JSON object line on `process`'s stdout (log lines may come before it), read
    from the pipe's descriptor so that a deadline applies: a silent process fails the test."""
    assert process.stdout is not None
    fd, pending = process.stdout.fileno(), b""
    deadline = time.monotonic() + STARTUP_TIMEOUT
    while time.monotonic() < deadline:
        if not select.select([fd], [], [], deadline - time.monotonic())[0]:
            break
        data = os.read(fd, 65536)
        if not data:  # EOF: the process exited
            break
        pending += data
        *lines, pending = pending.split(b"\n")
        for line in lines:
            if line.startswith(b"{"):
                threading.Thread(target=_drain, args=(fd,), daemon=True).start()
                return json.loads(line)  # type: ignore[no-any-return]
    process.kill()
    process.wait(10)
    raise AssertionError(f"{what} did not report within {STARTUP_TIMEOUT} s"
                         f" (rc {process.returncode})")


def _gone(pid: int) -> bool:
    """No such process, or a zombie nobody reaped (it runs nothing any more)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


@pytest.fixture
def emulator() -> Iterator[tuple[str, int, int]]:
    process = _spawn("-m", "labd", "emulator")
    try:
        ports = _json_line(process, "labd emulator")
        host, command_port = ports["command"]  # type: ignore[misc]
        _, rtc_port = ports["rtc"]  # type: ignore[misc]
        yield str(host), int(command_port), int(rtc_port)
    finally:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(10)


async def _wait_until_held(host: str, port: int) -> ControllerStatus:
    async with CommandClient(host, port) as command:
        async with asyncio.timeout(20):
            while not (status := await command.status()).held:
                await asyncio.sleep(0.02)
        return status


def test_kill_9_of_the_driver_mid_motion_stops_the_stream_and_holds_the_arm(
        emulator: tuple[str, int, int]) -> None:
    host, command_port, rtc_port = emulator
    driver = _spawn("-m", "tests.kawasaki_orphan_driver", host, str(command_port), str(rtc_port))
    try:
        child = int(_json_line(driver, "the driver process")["rt_child"])  # type: ignore[arg-type]
        driver.send_signal(signal.SIGKILL)
        driver.wait(10)
        status = asyncio.run(_wait_until_held(host, command_port))
        assert status.held and not status.rtc and status.error_code == 0, status
        assert status.program == "rb_rtc1"  # held mid-program, not run to its end
        deadline_polls = 500
        while not _gone(child) and deadline_polls:
            deadline_polls -= 1
            asyncio.run(asyncio.sleep(0.02))
        assert _gone(child), f"the RT child {child} outlived its parent"
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait(10)


async def test_the_rt_child_stops_at_its_next_cycle_when_its_lifeline_closes() -> None:
    """The same, in one process, to count: closing the parent's end of the lifeline (what the
    kernel does when the parent dies) stops the stream within a cycle, and the program is held."""
    with Emulator() as emulator:
        krnx = ProcessKrnx(functools.partial(EmulatorKrnx, *emulator.rtc_address), timeout=1.0)
        robot = Robot(CommandClient(*emulator.command_address), krnx)
        async with robot:
            start = await robot.pose()
            at_close = None
            with pytest.raises(KrnxError, match="the RT process died"):
                async for feedback in robot.run(cycloid(0.05, 10.0), start):
                    if feedback.sent == 50:
                        assert krnx._lifeline is not None
                        krnx._lifeline.close()
                        at_close = len(emulator.received_samples())
            assert at_close is not None
            # at most the sample of the cycle under way when the EOF arrived, and one in flight
            assert len(emulator.received_samples()) - at_close <= 2
            assert emulator.model.held and not emulator.model.rtc_switch
