"""A node map and data stream that behave like an IDS U3-3160CP, for tests without a camera,
and tests that the fake enforces what GenApi enforces.

The node table holds the U3-3160CP's GenICam features as its datasheet gives them (PYTHON 2000
sensor, 1920×1200, about 165 fps at full frame, global shutter with exposure and readout
overlapped) with representative increments. It is a model, not a dump from a real camera. It
enforces what GenApi enforces: ranges, increments, enumeration entries, and the transport-layer
lock on the image size while TLParamsLocked = 1. Every write and command is recorded in `log`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from drivers.ids.nodemap import NodeLimits, NodeValue
from drivers.ids.peak import RawBuffer

SENSOR_W, SENSOR_H = 1920, 1200
ROW_TIME_S = 1.0 / (165.3 * (SENSOR_H + 16))
"""Sensor row readout time (s), from 165.3 fps at 1200 rows plus 16 overhead rows."""


class NodeError(Exception):
    """What GenApi raises on a bad write (range, increment, access)."""


@dataclass
class RecordedNodeMap:
    """The fake node map. `device_clock()` gives the camera clock (ns) for the timestamp latch;
    `latch` picks which latch nodes exist: "sfnc", "gev" or None."""

    device_clock: Callable[[], int] = time.monotonic_ns
    latch: str | None = "sfnc"
    log: list[tuple[str, str, NodeValue | None]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.values: dict[str, NodeValue] = {}
        self._latched = 0
        self._load_default()
        self.log.clear()

    def _load_default(self) -> None:
        self.values.update({
            "UserSetSelector": "Default", "PixelFormat": "Mono12", "Width": SENSOR_W,
            "Height": SENSOR_H, "OffsetX": 0, "OffsetY": 0, "ExposureTime": 10_000.0,
            "AcquisitionFrameRate": 60.0, "TriggerSelector": "ExposureStart",
            "TriggerMode": "Off", "TriggerSource": "Software", "TriggerActivation": "RisingEdge",
            "TLParamsLocked": 0, "WidthMax": SENSOR_W, "HeightMax": SENSOR_H,
        })

    enumerations: ClassVar[dict[str, tuple[str, ...]]] = {
        "UserSetSelector": ("Default", "UserSet0", "UserSet1"),
        "PixelFormat": ("Mono8", "Mono10", "Mono12"),
        "TriggerSelector": ("ExposureStart", "ExposureEnd"),
        "TriggerMode": ("Off", "On"),
        "TriggerSource": ("Software", "Line0", "Line2", "Line3"),
        "TriggerActivation": ("RisingEdge", "FallingEdge"),
    }
    commands: ClassVar[frozenset[str]] = frozenset(
        {"UserSetLoad", "AcquisitionStart", "AcquisitionStop", "TriggerSoftware"})
    locked_when_streaming: ClassVar[frozenset[str]] = frozenset(
        {"Width", "Height", "PixelFormat", "OffsetX", "OffsetY"})

    def _names(self) -> set[str]:
        names = set(self.values) | set(self.commands) | {"PayloadSize"}
        if self.latch == "sfnc":
            names |= {"TimestampLatch", "TimestampLatchValue"}
        elif self.latch == "gev":
            names |= {"GevTimestampControlLatch", "GevTimestampValue",
                      "GevTimestampTickFrequency"}
        return names

    def has(self, name: str) -> bool:
        return name in self._names()

    def _require(self, name: str) -> None:
        if not self.has(name):
            raise NodeError(f"node {name} not found")

    def value(self, name: str) -> NodeValue:
        self._require(name)
        if name == "PayloadSize":
            return int(self.values["Width"]) * int(self.values["Height"])
        if name == "TimestampLatchValue":
            return self._latched
        if name == "GevTimestampValue":
            return self._latched // 8  # 125 MHz ticks
        if name == "GevTimestampTickFrequency":
            return 125_000_000
        return self.values[name]

    def limits(self, name: str) -> NodeLimits:
        v = self.values
        width, height = int(v["Width"]), int(v["Height"])
        exposure_us, rate = float(v["ExposureTime"]), float(v["AcquisitionFrameRate"])
        table = {
            "Width": NodeLimits(256, SENSOR_W - int(v["OffsetX"]), 16),
            "Height": NodeLimits(2, SENSOR_H - int(v["OffsetY"]), 2),
            "OffsetX": NodeLimits(0, SENSOR_W - width, 16),
            "OffsetY": NodeLimits(0, SENSOR_H - height, 2),
            "ExposureTime": NodeLimits(28.0, 1e6 / rate - 30.0, None),
            "AcquisitionFrameRate": NodeLimits(
                1.0, min(1.0 / (ROW_TIME_S * (height + 16)), 1e6 / (exposure_us + 30.0)), None),
        }
        if name not in table:
            raise NodeError(f"node {name} is not numeric")
        return table[name]

    def entries(self, name: str) -> tuple[str, ...]:
        return self.enumerations.get(name, ())

    def set(self, name: str, value: NodeValue) -> None:
        self._require(name)
        if self.values.get("TLParamsLocked") == 1 and name in self.locked_when_streaming:
            raise NodeError(f"{name} is not writeable while TLParamsLocked = 1")
        if name in self.enumerations:
            if value not in self.enumerations[name]:
                raise NodeError(f"{name} has no entry {value!r}")
        elif name in ("Width", "Height", "OffsetX", "OffsetY", "ExposureTime",
                      "AcquisitionFrameRate"):
            limits = self.limits(name)
            if not limits.minimum <= float(value) <= limits.maximum * (1 + 1e-12):
                raise NodeError(f"{name} = {value} is out of range "
                                f"[{limits.minimum}, {limits.maximum}]")
            if limits.increment and not math.isclose(
                    (float(value) - limits.minimum) % limits.increment, 0.0, abs_tol=1e-9):
                raise NodeError(f"{name} = {value} is not on increment {limits.increment}")
        self.log.append(("set", name, value))
        self.values[name] = value

    def execute(self, name: str) -> None:
        self._require(name)
        if name in ("TimestampLatch", "GevTimestampControlLatch"):
            self._latched = self.device_clock()
        elif name == "UserSetLoad":
            self._load_default()
        self.log.append(("execute", name, None))

    def writes(self) -> list[tuple[str, NodeValue | None]]:
        """The log without the kind: [(name, value)], commands with value None."""
        return [(name, value) for _, name, value in self.log]


class DriftingClock:
    """A device clock (ns) that read `offset_ns` at host time `origin_ns` and runs `ppm` fast."""

    def __init__(self, offset_ns: int = 987_654_321_000, ppm: float = 60.0) -> None:
        self.origin_ns = time.monotonic_ns()
        self.offset_ns = offset_ns
        self.rate = 1 + ppm * 1e-6

    def at(self, host_ns: int) -> int:
        return self.offset_ns + round((host_ns - self.origin_ns) * self.rate)

    def now(self) -> int:
        return self.at(time.monotonic_ns())


@dataclass
class ScriptedStream:
    """A data stream that delivers `script` [(frame_id, incomplete)] one per `wait`, each exposed
    `latency_ns` before delivery, then times out. `underrun_at` maps a script index to the
    underrun count reported from there on."""

    clock: DriftingClock
    script: list[tuple[int, bool]]
    shape: tuple[int, int]
    latency_ns: int = 1_000_000
    underrun_at: dict[int, int] = field(default_factory=dict)
    exposed_host_ns: dict[int, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._next = 0
        self._underruns = 0

    def wait(self, timeout_ms: int) -> RawBuffer | None:
        if self._next >= len(self.script):
            time.sleep(timeout_ms * 1e-3 / 10)
            return None
        index, self._next = self._next, self._next + 1
        self._underruns = self.underrun_at.get(index, self._underruns)
        frame_id, incomplete = self.script[index]
        host = time.monotonic_ns() - self.latency_ns
        self.exposed_host_ns[frame_id] = host
        device = self.clock.at(host)
        image = np.full(self.shape, frame_id % 256, dtype=np.uint8)
        return RawBuffer(frame_id, device, incomplete, image)

    def underruns(self) -> int:
        return self._underruns

    def abort_wait(self) -> None:
        pass


@dataclass
class FakePeakDevice:
    """A `PeakDevice` over the fake node map and a scripted stream."""

    nodes: RecordedNodeMap
    stream: ScriptedStream
    events: list[str] = field(default_factory=list)

    def start(self, buffer_count: int) -> ScriptedStream:
        self.events.append(f"start {buffer_count}")
        self.nodes.set("TLParamsLocked", 1)
        self.nodes.execute("AcquisitionStart")
        return self.stream

    def stop(self) -> None:
        self.nodes.execute("AcquisitionStop")
        self.nodes.set("TLParamsLocked", 0)
        self.events.append("stop")

    def close(self) -> None:
        self.events.append("close")


def test_fake_enforces_ranges_increments_and_the_stream_lock() -> None:
    import pytest

    nodes = RecordedNodeMap()
    with pytest.raises(NodeError, match="increment"):
        nodes.set("Width", 1000)
    with pytest.raises(NodeError, match="out of range"):
        nodes.set("OffsetX", 16)  # the full-width ROI leaves no room to move
    with pytest.raises(NodeError, match="no entry"):
        nodes.set("PixelFormat", "RGB8")
    nodes.set("TLParamsLocked", 1)
    with pytest.raises(NodeError, match="TLParamsLocked"):
        nodes.set("Height", 400)
    # Full frame at a 2 ms exposure: the readout limits the rate to about 165 fps.
    nodes.set("ExposureTime", 2000.0)
    assert nodes.limits("AcquisitionFrameRate").maximum == pytest.approx(165.3, abs=0.1)
