"""GenICam node-map access behind a tiny interface, and the camera's configuration sequence.

The IDS peak node map (`ids_peak.NodeMap`) is reached only through `NodeAccess`, six calls wide,
so the sequence that sets a camera up can run against a recorded node map in tests exactly as it
runs against the U3-3160CP in the lab. The sequence (`configure_nodes`):

1. load the Default user set, so nothing left from another program survives;
2. PixelFormat Mono8;
3. the ROI (validated against the sensor's size and increments before anything is written):
   offsets to their minimum first, then Width and Height, then the offsets;
4. ExposureTime (µs), after lowering the frame rate if the current one caps the exposure;
5. AcquisitionFrameRate (Hz): if the camera cannot reach it at this ROI and exposure the error
   names the maximum it can reach;
6. the trigger (free run, software or a hardware line on ExposureStart).

GenICam units are the camera's: µs for ExposureTime, Hz for AcquisitionFrameRate, px for the ROI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

from drivers.ids.config import CameraConfig, Roi, TriggerMode
from drivers.ids.source import CameraError, CameraSettings, FrameRateUnreachableError

NodeValue = int | float | str | bool


@dataclass(frozen=True, slots=True)
class NodeLimits:
    """A numeric node's range and step (None: any value in range)."""

    minimum: float
    maximum: float
    increment: float | None = None


class NodeAccess(Protocol):
    """What the driver needs from a GenICam node map."""

    def has(self, name: str) -> bool:
        """True if the node exists and is available now."""
        ...

    def value(self, name: str) -> NodeValue:
        """A node's value; an enumeration's symbolic value."""
        ...

    def set(self, name: str, value: NodeValue) -> None:
        """Write a node; an enumeration takes its symbolic value."""
        ...

    def limits(self, name: str) -> NodeLimits:
        """A numeric node's minimum, maximum and increment as they stand now."""
        ...

    def entries(self, name: str) -> tuple[str, ...]:
        """An enumeration's available symbolic values."""
        ...

    def execute(self, name: str) -> None:
        """Run a command node and wait until it is done."""
        ...


class CameraConfigError(CameraError, ValueError):
    """A requested setting the camera cannot take; the message names the field and its limits."""


def _check_step(field: str, value: int, limits: NodeLimits) -> None:
    low, high = int(limits.minimum), int(limits.maximum)
    step = int(limits.increment or 1)
    if not low <= value <= high:
        raise CameraConfigError(f"{field} = {value} px is outside the camera's {low}…{high} px")
    if (value - low) % step:
        below = value - (value - low) % step
        nearest = f"{below} or {below + step}" if below + step <= high else f"{below}"
        raise CameraConfigError(f"{field} = {value} px is not on the camera's {step} px step "
                                f"from {low} px (nearest: {nearest})")


def _sensor_size(nodes: NodeAccess) -> tuple[int, int]:
    """Full sensor width and height (px): WidthMax/HeightMax, else Width/Height at zero offset."""
    if nodes.has("WidthMax") and nodes.has("HeightMax"):
        return int(nodes.value("WidthMax")), int(nodes.value("HeightMax"))
    return int(nodes.limits("Width").maximum), int(nodes.limits("Height").maximum)


def validate_roi(nodes: NodeAccess, roi: Roi) -> None:
    """Check `roi` against the sensor size and the nodes' increments, reading only."""
    sensor_w, sensor_h = _sensor_size(nodes)
    for field, node, size, sensor in (("roi.width", "Width", roi.width, sensor_w),
                                      ("roi.height", "Height", roi.height, sensor_h)):
        limits = nodes.limits(node)
        _check_step(field, size, NodeLimits(limits.minimum, sensor, limits.increment))
    for field, node, offset, size, sensor in (("roi.x", "OffsetX", roi.x, roi.width, sensor_w),
                                              ("roi.y", "OffsetY", roi.y, roi.height, sensor_h)):
        step = int(nodes.limits(node).increment or 1)
        if offset + size > sensor:
            raise CameraConfigError(f"{field} = {offset} px puts the ROI past the sensor edge: "
                                    f"{offset} + {size} > {sensor} px")
        if offset % step:
            raise CameraConfigError(f"{field} = {offset} px is not on the camera's {step} px "
                                    f"step (nearest: {offset - offset % step})")


def apply_roi(nodes: NodeAccess, roi: Roi) -> Roi:
    """Write a validated `roi`: offsets to their minimum first, so that the new size fits, then
    the size, then the offsets. Returns it as read back from the camera."""
    for offset in ("OffsetX", "OffsetY"):
        nodes.set(offset, int(nodes.limits(offset).minimum))
    nodes.set("Width", roi.width)
    nodes.set("Height", roi.height)
    nodes.set("OffsetX", roi.x)
    nodes.set("OffsetY", roi.y)
    return Roi(x=int(nodes.value("OffsetX")), y=int(nodes.value("OffsetY")),
               width=int(nodes.value("Width")), height=int(nodes.value("Height")))


def _on_step(value: float, limits: NodeLimits) -> float:
    if not limits.increment:
        return value
    steps = math.floor((value - limits.minimum) / limits.increment + 1e-9)
    return limits.minimum + steps * limits.increment


def apply_exposure(nodes: NodeAccess, exposure_s: float) -> float:
    """Set ExposureTime to `exposure_s` (s); returns the applied exposure (s)."""
    if nodes.has("ExposureAuto"):
        nodes.set("ExposureAuto", "Off")
    wanted_us = exposure_s * 1e6
    limits = nodes.limits("ExposureTime")
    if wanted_us > limits.maximum and nodes.has("AcquisitionFrameRate"):
        # The current frame period caps the exposure; the rate is set again right after.
        nodes.set("AcquisitionFrameRate", nodes.limits("AcquisitionFrameRate").minimum)
        limits = nodes.limits("ExposureTime")
    if not limits.minimum <= wanted_us <= limits.maximum:
        raise CameraConfigError(
            f"exposure_s = {exposure_s:g} s is outside the camera's "
            f"{limits.minimum * 1e-6:g}…{limits.maximum * 1e-6:g} s")
    nodes.set("ExposureTime", _on_step(wanted_us, limits))
    return float(nodes.value("ExposureTime")) * 1e-6


def apply_frame_rate(nodes: NodeAccess, frame_rate: float, roi: Roi,
                     exposure_s: float) -> tuple[float, float]:
    """Set AcquisitionFrameRate (Hz); returns (applied, maximum reachable) in Hz."""
    if nodes.has("AcquisitionFrameRateEnable"):
        nodes.set("AcquisitionFrameRateEnable", True)
    limits = nodes.limits("AcquisitionFrameRate")
    if frame_rate > limits.maximum * (1 + 1e-9):
        raise FrameRateUnreachableError(frame_rate, limits.maximum, roi, exposure_s)
    if frame_rate < limits.minimum:
        raise CameraConfigError(f"frame_rate = {frame_rate:g} fps is below the camera's minimum "
                                f"{limits.minimum:g} fps")
    nodes.set("AcquisitionFrameRate", min(_on_step(frame_rate, limits), limits.maximum))
    return float(nodes.value("AcquisitionFrameRate")), float(limits.maximum)


def apply_trigger(nodes: NodeAccess, mode: TriggerMode, line: str) -> None:
    """Free run, or exposures started by software commands or by a rising edge on `line`."""
    selector = "ExposureStart" if "ExposureStart" in nodes.entries("TriggerSelector") \
        else "FrameStart"
    nodes.set("TriggerSelector", selector)
    if mode is TriggerMode.FREE_RUN:
        nodes.set("TriggerMode", "Off")
        return
    source = "Software" if mode is TriggerMode.SOFTWARE else line
    available = nodes.entries("TriggerSource")
    if source not in available:
        raise CameraConfigError(f"trigger source {source!r} is not available; the camera offers "
                                f"{', '.join(available)}")
    nodes.set("TriggerMode", "On")
    nodes.set("TriggerSource", source)
    if mode is TriggerMode.HARDWARE and nodes.has("TriggerActivation"):
        nodes.set("TriggerActivation", "RisingEdge")


def configure_nodes(nodes: NodeAccess, config: CameraConfig) -> CameraSettings:
    """The whole configuration sequence (module docstring). Returns what the camera applied."""
    validate_roi(nodes, config.roi)
    if nodes.has("TLParamsLocked"):
        nodes.set("TLParamsLocked", 0)
    if "Default" in nodes.entries("UserSetSelector"):
        nodes.set("UserSetSelector", "Default")
        nodes.execute("UserSetLoad")
    formats = nodes.entries("PixelFormat")
    if "Mono8" not in formats:
        raise CameraConfigError(f"the camera offers no Mono8 pixel format (it has "
                                f"{', '.join(formats)})")
    nodes.set("PixelFormat", "Mono8")
    roi = apply_roi(nodes, config.roi)
    exposure_s = apply_exposure(nodes, config.exposure_s)
    rate, max_rate = apply_frame_rate(nodes, config.frame_rate, roi, exposure_s)
    apply_trigger(nodes, config.trigger, config.trigger_line)
    return CameraSettings(roi=roi, exposure_s=exposure_s, frame_rate=rate,
                          trigger=config.trigger, max_frame_rate=max_rate)


@dataclass(frozen=True, slots=True)
class LatchNodes:
    """The nodes that latch and read the device clock; `ns_per_tick` converts the reading."""

    command: str
    value: str
    ns_per_tick: float = 1.0

    def read(self, nodes: NodeAccess) -> int:
        """Latch the device clock and return its reading in ns."""
        nodes.execute(self.command)
        return round(float(nodes.value(self.value)) * self.ns_per_tick)


def probe_latch(nodes: NodeAccess) -> LatchNodes | None:
    """The timestamp-latch nodes this camera has: SFNC's (ns), or one of the older pairs in ticks
    of their tick frequency (1 GHz when the camera does not say); None when there are none."""
    if nodes.has("TimestampLatch") and nodes.has("TimestampLatchValue"):
        return LatchNodes("TimestampLatch", "TimestampLatchValue")
    for prefix in ("Gev", ""):
        command, value = f"{prefix}TimestampControlLatch", f"{prefix}TimestampValue"
        if nodes.has(command) and nodes.has(value):
            ticks_per_s = 1e9
            if nodes.has(frequency := f"{prefix}TimestampTickFrequency"):
                ticks_per_s = float(nodes.value(frequency))
            return LatchNodes(command, value, 1e9 / ticks_per_s)
    return None


class PeakNodeMap:
    """`NodeAccess` over a real `ids_peak.NodeMap` (the remote device's first node map)."""

    def __init__(self, nodemap: Any) -> None:
        from ids_peak import ids_peak

        self._peak = ids_peak
        self._map = nodemap

    def _node(self, name: str) -> Any:
        try:
            return self._map.FindNode(name)
        except self._peak.NotFoundException:
            raise CameraError(f"the camera has no node {name!r}") from None

    def has(self, name: str) -> bool:
        if not self._map.HasNode(name):
            return False
        status = self._map.FindNode(name).AccessStatus()
        return status not in (self._peak.NodeAccessStatus_NotAvailable,
                              self._peak.NodeAccessStatus_NotImplemented)

    def value(self, name: str) -> NodeValue:
        node = self._node(name)
        if isinstance(node, self._peak.EnumerationNode):
            return str(node.CurrentEntry().SymbolicValue())
        return node.Value()  # type: ignore[no-any-return]

    def set(self, name: str, value: NodeValue) -> None:
        node = self._node(name)
        if isinstance(node, self._peak.EnumerationNode):
            node.SetCurrentEntry(str(value))
        else:
            node.SetValue(value)

    def limits(self, name: str) -> NodeLimits:
        node = self._node(name)
        increment = None
        if node.IncrementType() != self._peak.NodeIncrementType_NoIncrement:
            increment = float(node.Increment())
        return NodeLimits(float(node.Minimum()), float(node.Maximum()), increment)

    def entries(self, name: str) -> tuple[str, ...]:
        if not self.has(name):
            return ()
        node = self._node(name)
        return tuple(str(e.SymbolicValue()) for e in node.AvailableEntries())

    def execute(self, name: str) -> None:
        node = self._node(name)
        node.Execute()
        node.WaitUntilDone()
