"""`labd emulator` as its own process: it reports its ports, serves, and stops on SIGINT."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest

from drivers.kawasaki.command_client import CommandClient
from drivers.kawasaki.emulator_client import EmulatorKrnx
from labd.cli import main


async def test_labd_emulator_runs_alone_and_stops_on_sigint() -> None:
    process = subprocess.Popen([sys.executable, "-m", "labd", "emulator", "--drift-ppm", "5"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None
        for line in process.stdout:  # structlog lines may come first
            if line.startswith("{"):
                ports = json.loads(line)
                break
        else:
            pytest.fail(f"no port line; stderr: {process.stderr.read() if process.stderr else ''}")
        async with CommandClient(*ports["command"], heartbeat_interval=0) as client:
            status = await client.status()
            assert status.mode == "REPEAT" and not status.rtc
        krnx = EmulatorKrnx(*ports["rtc"])
        krnx.open()
        assert krnx.get_rtc_switch(0) is False and krnx.get_cur_error_info(0) == 0
        krnx.close()
    finally:
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=10) == 0


def test_bad_port_is_refused_with_its_name(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["emulator", "--rtc-port", "70000"]) == 2
    assert "--rtc-port = 70000" in capsys.readouterr().err
