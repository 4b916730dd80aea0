"""One trial's view of the camera: frames and their η go to the recording and are kept for the
trial's metrics."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from drivers.ids.source import Frame
from labd.recorder.modes import Band, FrameSelector, ImageRecording
from labd.recorder.topics import SurfaceEta
from labd.recorder.trial import TrialRecording
from labd.vision.fit import SurfaceFit

_ETA_FIELDS = frozenset(SurfaceEta.model_fields) - {"frame_id"}


def surface_message(frame_id: int, fit: SurfaceFit) -> SurfaceEta:
    """The `/slosh/eta` message for one frame's fit (unmeasured numbers left out)."""
    values = {k: v for k, v in fit.as_dict().items() if k in _ETA_FIELDS and v is not None}
    return SurfaceEta.model_validate({"frame_id": frame_id, **values})


@dataclass
class TrialCapture:
    """A frame listener for the open trial. Times are host monotonic ns, η in m. `selector`
    decides what of each image is stored (the recording mode); η is recorded for every frame."""

    recording: TrialRecording
    selector: FrameSelector = field(default_factory=lambda: FrameSelector(ImageRecording()))
    frames: int = 0
    drops: int = 0
    incomplete: int = 0
    times_ns: list[int] = field(default_factory=list)
    eta_m: list[float] = field(default_factory=list)
    truth_times_ns: list[int] = field(default_factory=list)
    truth_m: list[float] = field(default_factory=list)

    def __call__(self, frame: Frame, fit: SurfaceFit) -> None:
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
