"""The IDS peak camera: the real library with no camera, and acquisition over a scripted stream."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_ids_fakes import DriftingClock, FakePeakDevice, RecordedNodeMap, ScriptedStream

from drivers.ids.config import CameraConfig, Roi, TriggerMode
from drivers.ids.peak import PeakCamera
from drivers.ids.source import Frame

ROOT = Path(__file__).resolve().parents[1]

OPEN_AND_REPORT = """
import asyncio
from drivers.ids.config import CameraConfig
from drivers.ids.peak import PeakCamera
from drivers.ids.source import NoCameraError

async def main():
    try:
        await PeakCamera(CameraConfig(driver="ids")).open()
    except NoCameraError as exc:
        print("NoCameraError:", exc)
        return 3
    return 0

raise SystemExit(asyncio.run(main()))
"""


def test_the_real_library_imports() -> None:
    from ids_peak import ids_peak, ids_peak_ipl_extension

    assert hasattr(ids_peak.DeviceManager, "Instance")
    assert callable(ids_peak_ipl_extension.BufferToImage)


@pytest.mark.parametrize("gentl_path", [None, "", "/nonexistent/cti"])
def test_no_gentl_producer_is_a_clear_error(gentl_path: str | None) -> None:
    # The library reads the variable when it scans for producers, so each case gets a fresh
    # process whose environment is set before ids_peak is initialised.
    env = {k: v for k, v in os.environ.items() if k != "GENICAM_GENTL64_PATH"}
    if gentl_path is not None:
        env["GENICAM_GENTL64_PATH"] = gentl_path
    result = subprocess.run([sys.executable, "-c", OPEN_AND_REPORT], cwd=ROOT, env=env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 3, result.stderr
    assert "NoCameraError: no GenTL producer" in result.stdout
    expected = "is not set" if gentl_path is None else f"GENICAM_GENTL64_PATH={gentl_path!r}"
    assert expected in result.stdout


def fake_camera(script: list[tuple[int, bool]], *, latch: str | None = "sfnc",
                underrun_at: dict[int, int] | None = None,
                **config: object) -> tuple[PeakCamera, FakePeakDevice]:
    clock = DriftingClock(ppm=60.0)
    nodes = RecordedNodeMap(device_clock=clock.now, latch=latch)
    roi = Roi(x=0, y=400, width=1920, height=400)
    stream = ScriptedStream(clock, script, roi.shape, underrun_at=underrun_at or {})
    device = FakePeakDevice(nodes, stream)
    camera = PeakCamera(CameraConfig(driver="ids", roi=roi, buffer_count=8, **config),
                        open_device=lambda serial: device)
    return camera, device


async def read(camera: PeakCamera, n: int) -> list[Frame]:
    async with camera:
        await camera.start()
        frames = [await camera.next_frame() for _ in range(n)]
        await camera.stop()
    return frames


async def test_frame_id_gaps_underruns_and_incomplete_buffers_are_counted() -> None:
    script = [(1, False), (2, False), (3, False), (5, False), (6, True), (9, False), (10, False)]
    camera, device = fake_camera(script, underrun_at={5: 2})
    frames = await read(camera, len(script))
    assert [f.frame_id for f in frames] == [1, 2, 3, 5, 6, 9, 10]
    assert [f.drops.missing for f in frames] == [0, 0, 0, 1, 0, 2, 0]
    assert frames[-1].drops.missing_total == 3
    assert [f.incomplete for f in frames] == [False] * 4 + [True] + [False] * 2
    assert frames[-1].drops.incomplete_total == 1
    assert [f.drops.underruns_total for f in frames] == [0] * 5 + [2, 2]
    assert all(np.all(f.image == f.frame_id) for f in frames)
    assert device.events == ["start 8", "stop", "close"]
    order = [name for name, _ in device.nodes.writes()]
    assert order.index("TLParamsLocked", 1) < order.index("AcquisitionStart")
    assert device.nodes.values["TLParamsLocked"] == 0


@pytest.mark.parametrize("latch", ["sfnc", "gev"])
async def test_frames_map_to_the_host_clock_through_the_latch(latch: str) -> None:
    camera, device = fake_camera([(k, False) for k in range(1, 40)], latch=latch,
                                 clock_latch_period_s=0.001)
    frames = await read(camera, 39)
    assert camera.clock_source == "timestamp latch"
    for frame in frames:
        exposed = device.stream.exposed_host_ns[frame.frame_id]
        assert abs(frame.host_time_ns - exposed) < 1_000_000
        assert frame.received_ns >= exposed


async def test_without_latch_nodes_arrival_times_bound_the_mapping() -> None:
    camera, device = fake_camera([(k, False) for k in range(1, 20)], latch=None)
    frames = await read(camera, 19)
    assert camera.clock_source == "arrival time"
    period = 1e9 / 180
    for frame in frames[1:]:
        exposed = device.stream.exposed_host_ns[frame.frame_id]
        assert abs(frame.host_time_ns - exposed) < period


async def test_software_trigger_fires_one_command_per_frame() -> None:
    camera, device = fake_camera([(k, False) for k in range(1, 6)],
                                 trigger=TriggerMode.SOFTWARE)
    await read(camera, 5)
    fired = [name for name, _ in device.nodes.writes() if name == "TriggerSoftware"]
    assert len(fired) >= 5
    assert device.nodes.values["TriggerSource"] == "Software"


async def test_a_refused_reconfiguration_leaves_the_camera_as_it_was() -> None:
    camera, device = fake_camera([])
    async with camera:
        before = dict(device.nodes.values)
        with pytest.raises(Exception, match=r"165\.30 fps"):
            await camera.configure(roi=Roi(x=0, y=0, width=1920, height=1200))
        assert camera.config.roi.height == 400
        for name in ("Width", "Height", "OffsetY", "ExposureTime", "AcquisitionFrameRate"):
            assert device.nodes.values[name] == before[name]


class _FakeDescriptor:
    def __init__(self, serial: str, openable: bool = True) -> None:
        self._serial, self._openable = serial, openable
        self.opened = False

    def SerialNumber(self) -> str:  # noqa: N802 - the ids_peak method names
        return self._serial

    def IsOpenable(self, access: int) -> bool:  # noqa: N802
        return self._openable

    def OpenDevice(self, access: int) -> object:  # noqa: N802
        self.opened = True
        raise _OpenedError(self._serial)


class _OpenedError(Exception):
    """Raised by the fake at the point the real library would return an opened device."""


def fake_ids_peak(monkeypatch: pytest.MonkeyPatch,
                  devices: list[_FakeDescriptor]) -> list[str]:
    """Install a stand-in `ids_peak` package listing `devices`; returns the library call log."""
    import types

    calls: list[str] = []

    class Library:
        @staticmethod
        def Initialize() -> None:  # noqa: N802
            calls.append("Initialize")

        @staticmethod
        def Close() -> None:  # noqa: N802
            calls.append("Close")

    class Manager:
        def Update(self) -> None:  # noqa: N802
            calls.append("Update")

        def Systems(self) -> list[str]:  # noqa: N802
            return ["u3v.cti"]

        def Devices(self) -> list[_FakeDescriptor]:  # noqa: N802
            return devices

    peak = types.SimpleNamespace(
        Library=Library, DeviceManager=types.SimpleNamespace(Instance=Manager),
        NotFoundException=LookupError, DeviceAccessType_Control=1)
    package = types.ModuleType("ids_peak")
    package.ids_peak = peak  # type: ignore[attr-defined]
    package.ids_peak_ipl_extension = types.SimpleNamespace()  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "ids_peak", package)
    return calls


@pytest.mark.parametrize(("devices", "serial", "message"), [
    ([], None, "no camera found: check the USB3 cable"),
    ([_FakeDescriptor("4104"), _FakeDescriptor("4200")], "9999",
     "no camera with serial 9999 (found: 4104, 4200)"),
    ([_FakeDescriptor("4104", openable=False)], None, "camera 4104 is in use by another program"),
])
def test_opening_explains_why_no_camera_opened(monkeypatch: pytest.MonkeyPatch,
                                               devices: list[_FakeDescriptor], serial: str | None,
                                               message: str) -> None:
    from drivers.ids.peak import IdsPeakDevice
    from drivers.ids.source import NoCameraError

    calls = fake_ids_peak(monkeypatch, devices)
    with pytest.raises(NoCameraError, match=re.escape(message)):
        IdsPeakDevice(serial)
    assert calls == ["Initialize", "Update", "Close"]  # the library is released again


def test_the_configured_serial_is_the_camera_opened(monkeypatch: pytest.MonkeyPatch) -> None:
    from drivers.ids.peak import IdsPeakDevice

    devices = [_FakeDescriptor("4104"), _FakeDescriptor("4200")]
    fake_ids_peak(monkeypatch, devices)
    with pytest.raises(_OpenedError, match="4200"):
        IdsPeakDevice("4200")
    assert [d.opened for d in devices] == [False, True]
    with pytest.raises(_OpenedError, match="4104"):
        IdsPeakDevice(None)  # no serial: the first camera
