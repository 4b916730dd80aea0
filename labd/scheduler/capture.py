"""One trial's view of the camera: frames and their η go to the recording and are kept for the
trial's metrics, with what the camera lost on the way and how late the frames were measured."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from drivers.ids.source import DropReport, Frame
from labd.recorder.modes import Band, FrameSelector, ImageRecording
from labd.recorder.topics import SurfaceEta
from labd.recorder.trial import TrialRecording
from labd.scheduler.frames import FramePump
from labd.vision.fit import SurfaceFit

_ETA_FIELDS = frozenset(SurfaceEta.model_fields) - {"frame_id"}


def surface_message(frame_id: int, fit: SurfaceFit) -> SurfaceEta:
    """The `/slosh/eta` message for one frame's fit (unmeasured numbers left out)."""
    values = {k: v for k, v in fit.as_dict().items() if k in _ETA_FIELDS and v is not None}
    return SurfaceEta.model_validate({"frame_id": frame_id, **values})


def _percentiles_ms(seconds: list[float]) -> dict[str, float] | None:
    if not seconds:
        return None
    p50, p99 = np.percentile(seconds, [50, 99])
    return {"p50": round(float(p50) * 1e3, 3), "p99": round(float(p99) * 1e3, 3),
            "max": round(max(seconds) * 1e3, 3)}


@dataclass
class CameraFigures:
    """What a trial's frames went through, for `details["camera"]`: frames lost (gaps in the
    frame ids) and why, the longest hole, and per frame the vision's time and the latency from
    exposure to measured η. Times in s (the summary in ms)."""

    lost: int = 0
    longest_hole_frames: int = 0
    longest_gap_s: float = 0.0
    vision_s: list[float] = field(default_factory=list)
    vision_cpu_s: list[float] = field(default_factory=list)
    latency_s: list[float] = field(default_factory=list)
    _first: DropReport | None = None
    _last: DropReport | None = None
    _last_time_ns: int | None = None

    def add(self, frame: Frame, measured_ns: int, pump: FramePump | None) -> None:
        """One frame, fanned out at host monotonic `measured_ns` by `pump`."""
        report = frame.drops
        if self._first is None:
            self._first = report
        self._last = report
        self.lost += report.missing
        self.longest_hole_frames = max(self.longest_hole_frames, report.missing)
        if self._last_time_ns is not None:
            self.longest_gap_s = max(self.longest_gap_s,
                                     (frame.host_time_ns - self._last_time_ns) / 1e9)
        self._last_time_ns = frame.host_time_ns
        self.latency_s.append((measured_ns - frame.host_time_ns) / 1e9)
        if pump is not None:
            self.vision_s.append(pump.last_vision_s)
            self.vision_cpu_s.append(pump.last_vision_cpu_s)

    def summary(self) -> dict[str, Any]:
        """JSON-ready: `lost` frames, of them `underruns` (the driver had no free buffer) and
        `overflows` (the daemon fell behind the camera's queue), the rest lost on the way;
        the longest hole (frames) and gap between frames (s); p50/p99/max (ms) of the vision's
        wall and CPU time per frame and of the exposure-to-η latency."""
        first, last = self._first, self._last
        counted = first is not None and last is not None
        return {
            "lost": self.lost,
            "underruns": (last.underruns_total - first.underruns_total) if counted else 0,
            "overflows": (last.overflow_total - first.overflow_total) if counted else 0,
            "longest_hole_frames": self.longest_hole_frames,
            "longest_gap_s": round(self.longest_gap_s, 6),
            "vision_ms": _percentiles_ms(self.vision_s),
            "vision_cpu_ms": _percentiles_ms(self.vision_cpu_s),
            "latency_ms": _percentiles_ms(self.latency_s),
        }


@dataclass
class TrialCapture:
    """A frame listener for the open trial. Times are host monotonic ns, η in m. `selector`
    decides what of each image is stored (the recording mode); η is recorded for every frame.
    `pump`, when given, is the frame pump calling it, whose vision times go into `camera`."""

    recording: TrialRecording
    selector: FrameSelector = field(default_factory=lambda: FrameSelector(ImageRecording()))
    pump: FramePump | None = None
    frames: int = 0
    drops: int = 0
    incomplete: int = 0
    camera: CameraFigures = field(default_factory=CameraFigures)
    times_ns: list[int] = field(default_factory=list)
    eta_m: list[float] = field(default_factory=list)
    truth_times_ns: list[int] = field(default_factory=list)
    truth_m: list[float] = field(default_factory=list)

    def __call__(self, frame: Frame, fit: SurfaceFit) -> None:
        self.camera.add(frame, time.monotonic_ns(), self.pump)
        t = frame.host_time_ns
        kept = self.selector.select(frame.image, fit.ok, fit.image_slope, fit.intercept_px)
        if isinstance(kept, Band):
            self.recording.band(t, frame.frame_id, kept, frame.image.shape)
        elif kept is not None:
            self.recording.image(t, frame.frame_id, kept)
        self.recording.eta(t, surface_message(frame.frame_id, fit))
        self.frames += 1
        self.drops += frame.drops.missing
        self.incomplete += int(frame.incomplete)
        if fit.ok:
            self.times_ns.append(t)
            self.eta_m.append(fit.eta_m)
        if frame.truth is not None:
            self.truth_times_ns.append(t)
            self.truth_m.append(frame.truth.eta_m)

    def measured(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """The trusted measurements: host times (ns) and η (m)."""
        return np.asarray(self.times_ns, dtype=np.int64), np.asarray(self.eta_m)
