"""The IDS U3-3160CP (or any GenTL camera IDS peak opens) as a frame source.

The camera side has two small seams, so that everything but the vendor calls is tested without a
camera: `NodeAccess` (node map, `drivers.ids.nodemap`) and `PeakDevice`, an opened camera that
can start and stop its data stream and hand out `RawBuffer`s. `open_peak_device` is the real one.

Acquisition runs in the frame source's thread: wait for a finished buffer, copy the pixels out,
re-queue the buffer at once (so the driver never runs out: that is what NumUnderruns counts), and
pass the copy on. Every `clock_latch_period_s` the device clock is latched and the reading fitted
to the host clock (`ClockMap`); a frame's host time is its device timestamp mapped through it.
A camera without latch nodes is mapped from the arrival times instead (each frame was exposed
within a frame period before it arrived), which is coarser, and is logged as such in `clock_source`.
With the software trigger the thread fires TriggerSoftware at the frame rate on the monotonic clock.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from drivers.ids.clock import ClockMap, Latch
from drivers.ids.config import CameraConfig, TriggerMode
from drivers.ids.nodemap import LatchNodes, NodeAccess, PeakNodeMap, configure_nodes, probe_latch
from drivers.ids.source import CameraSettings, Emit, Frame, FrameSource, NoCameraError

WAIT_SLICE_MS = 100
"""Longest single wait for a buffer, so that a stop is seen promptly even with no frames."""


@dataclass(frozen=True, slots=True)
class RawBuffer:
    """A finished buffer, already copied out and re-queued: FrameID, device timestamp (ns),
    whether it was filled completely, and its Mono8 pixels."""

    frame_id: int
    timestamp_ns: int
    incomplete: bool
    image: NDArray[np.uint8]


class PeakStream(Protocol):
    """A running data stream."""

    def wait(self, timeout_ms: int) -> RawBuffer | None:
        """The next finished buffer, or None after `timeout_ms` or when woken by `abort_wait`."""
        ...

    def underruns(self) -> int:
        """Frames the driver discarded for want of a queued buffer since the stream opened."""
        ...

    def abort_wait(self) -> None:
        """Wake a pending `wait`."""
        ...


class PeakDevice(Protocol):
    """An opened camera: its remote node map and its first data stream."""

    nodes: NodeAccess

    def start(self, buffer_count: int) -> PeakStream:
        """Announce and queue `buffer_count` buffers, lock the transport parameters and start."""
        ...

    def stop(self) -> None:
        """Stop acquisition, flush and revoke the buffers, unlock the transport parameters."""
        ...

    def close(self) -> None:
        """Release the device and the library."""
        ...


def _gentl_path_hint() -> str:
    value = os.environ.get("GENICAM_GENTL64_PATH")
    if value is None:
        return "GENICAM_GENTL64_PATH is not set"
    return f"GENICAM_GENTL64_PATH={value!r} holds no usable producer (.cti)"


class _IdsStream:
    def __init__(self, peak: Any, ipl: Any, datastream: Any) -> None:
        self._peak, self._ipl, self._stream = peak, ipl, datastream

    def wait(self, timeout_ms: int) -> RawBuffer | None:
        try:
            buffer = self._stream.WaitForFinishedBuffer(timeout_ms)
        except (self._peak.TimeoutException, self._peak.AbortedException):
            return None
        try:
            pixels = self._ipl.BufferToImage(buffer).get_numpy_2D().copy()
            return RawBuffer(int(buffer.FrameID()), int(buffer.Timestamp_ns()),
                             bool(buffer.IsIncomplete()), pixels)
        finally:
            self._stream.QueueBuffer(buffer)

    def underruns(self) -> int:
        return int(self._stream.NumUnderruns())

    def abort_wait(self) -> None:
        self._stream.KillWait()


class IdsPeakDevice:
    """A camera opened through the `ids_peak` library (control access)."""

    def __init__(self, serial: str | None) -> None:
        from ids_peak import ids_peak, ids_peak_ipl_extension

        self._peak, self._ipl = ids_peak, ids_peak_ipl_extension
        ids_peak.Library.Initialize()
        try:
            self._device = self._open(serial)
            remote = self._device.RemoteDevice().NodeMaps()[0]
            self.nodes: NodeAccess = PeakNodeMap(remote)
            streams = self._device.DataStreams()
            if not streams:
                raise NoCameraError(f"camera {self._device.SerialNumber()} has no data stream")
            self._datastream = streams[0].OpenDataStream()
        except BaseException:
            ids_peak.Library.Close()
            raise
        self._buffers: list[Any] = []

    def _open(self, serial: str | None) -> Any:
        peak = self._peak
        manager = peak.DeviceManager.Instance()
        try:
            manager.Update()
        except peak.NotFoundException as exc:
            raise NoCameraError(f"no GenTL producer: {_gentl_path_hint()}. Install IDS peak and "
                                f"point GENICAM_GENTL64_PATH at its .cti folder ({exc})") from None
        if not manager.Systems():
            raise NoCameraError(f"no GenTL producer: {_gentl_path_hint()}. Install IDS peak and "
                                "point GENICAM_GENTL64_PATH at its .cti folder")
        devices = list(manager.Devices())
        if not devices:
            raise NoCameraError("no camera found: check the USB3 cable and power, and that no "
                                "other program (IDS peak Cockpit) holds the camera")
        if serial is not None:
            matching = [d for d in devices if d.SerialNumber() == serial]
            if not matching:
                found = ", ".join(d.SerialNumber() for d in devices)
                raise NoCameraError(f"no camera with serial {serial} (found: {found})")
            devices = matching
        openable = [d for d in devices if d.IsOpenable(peak.DeviceAccessType_Control)]
        if not openable:
            raise NoCameraError(f"camera {devices[0].SerialNumber()} is in use by another "
                                "program")
        return openable[0].OpenDevice(peak.DeviceAccessType_Control)

    def start(self, buffer_count: int) -> PeakStream:
        stream = self._datastream
        payload = int(self.nodes.value("PayloadSize"))
        count = max(buffer_count, int(stream.NumBuffersAnnouncedMinRequired()))
        self._buffers = [stream.AllocAndAnnounceBuffer(payload) for _ in range(count)]
        for buffer in self._buffers:
            stream.QueueBuffer(buffer)
        self.nodes.set("TLParamsLocked", 1)
        stream.FlushPendingKillWaits()  # a wake-up left from the last stop must not end this run
        stream.StartAcquisition()
        self.nodes.execute("AcquisitionStart")
        return _IdsStream(self._peak, self._ipl, stream)

    def stop(self) -> None:
        peak, stream = self._peak, self._datastream
        try:
            self.nodes.execute("AcquisitionStop")
        finally:
            stream.KillWait()
            if stream.IsGrabbing():
                stream.StopAcquisition(peak.AcquisitionStopMode_Default)
            stream.Flush(peak.DataStreamFlushMode_DiscardAll)
            for buffer in self._buffers:
                stream.RevokeBuffer(buffer)
            self._buffers = []
            self.nodes.set("TLParamsLocked", 0)

    def close(self) -> None:
        self._datastream = None
        self._device = None
        self._peak.Library.Close()


def open_peak_device(serial: str | None) -> PeakDevice:
    """Open the first camera, or the one with `serial`; NoCameraError says why none opened."""
    return IdsPeakDevice(serial)


class PeakCamera(FrameSource):
    """The IDS camera through the frame-source interface. `open_device` is for tests."""

    def __init__(self, config: CameraConfig, *,
                 open_device: Callable[[str | None], PeakDevice] = open_peak_device,
                 clock: Callable[[], int] = time.monotonic_ns) -> None:
        super().__init__(config)
        self._open_device = open_device
        self._clock = clock
        self._device: PeakDevice | None = None
        self._stream: PeakStream | None = None
        self._latch: LatchNodes | None = None
        self.clock_map = ClockMap()
        self.clock_source = "none"

    def _open(self) -> None:
        self._device = self._open_device(self.config.serial)
        self._latch = probe_latch(self._device.nodes)
        self.clock_source = "timestamp latch" if self._latch else "arrival time"

    def _apply(self, config: CameraConfig) -> CameraSettings:
        assert self._device is not None
        return configure_nodes(self._device.nodes, config)

    def _begin(self) -> None:
        assert self._device is not None
        self.clock_map = ClockMap()
        if self._latch is not None:
            self._take_latch()
        self._stream = self._device.start(self.config.buffer_count)

    def _take_latch(self) -> None:
        assert self._device is not None and self._latch is not None
        before = self._clock()
        device_ns = self._latch.read(self._device.nodes)
        self.clock_map.add(Latch(device_ns, before, self._clock()))

    def _produce(self, emit: Emit, stopping: threading.Event) -> None:
        assert self._device is not None and self._stream is not None
        config, stream = self.config, self._stream
        period_ns = round(1e9 / config.frame_rate)
        latch_every_ns = round(config.clock_latch_period_s * 1e9)
        next_latch = self._clock() + latch_every_ns
        next_trigger = self._clock()
        while not stopping.is_set():
            now = self._clock()
            if self._latch is not None and now >= next_latch:
                self._take_latch()
                next_latch = now + latch_every_ns
            if config.trigger is TriggerMode.SOFTWARE:
                if stopping.wait(max(0, next_trigger - self._clock()) * 1e-9):
                    return
                self._device.nodes.execute("TriggerSoftware")
                next_trigger += period_ns
            raw = stream.wait(WAIT_SLICE_MS)
            if raw is None:
                continue
            received = self._clock()
            if self._latch is None:
                # Exposed at most about one frame period before it arrived.
                self.clock_map.add(Latch(raw.timestamp_ns, received - period_ns, received))
            emit(Frame(frame_id=raw.frame_id, device_time_ns=raw.timestamp_ns,
                       host_time_ns=self.clock_map.to_host(raw.timestamp_ns), image=raw.image,
                       roi=self.settings.roi if self.settings else config.roi,
                       received_ns=received, incomplete=raw.incomplete,
                       underruns=stream.underruns()))

    def _interrupt(self) -> None:
        if self._stream is not None:
            self._stream.abort_wait()

    def _end(self) -> None:
        self._stream = None
        if self._device is not None:
            self._device.stop()

    def _close(self) -> None:
        device, self._device = self._device, None
        if device is not None:
            device.close()

