"""Cameras behind one async frame-source interface (`drivers.ids.source`): the IDS peak camera,
a recording played back, and the digital twin's synthetic camera. `make_source` builds the one a
`CameraConfig` names."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from drivers.ids.config import CameraConfig, ReplayConfig, Roi, SyntheticConfig, TriggerMode
from drivers.ids.source import (
    CameraError,
    CameraSettings,
    DropReport,
    EndOfStreamError,
    Frame,
    FrameRateUnreachableError,
    FrameSource,
    FrameTimeoutError,
    FrameTruth,
    NoCameraError,
)

if TYPE_CHECKING:
    from drivers.ids.peak import PeakCamera
    from drivers.ids.replay import ReplayCamera
    from drivers.ids.synthetic import EtaAt, SyntheticCamera

# The cameras are imported when first used: the synthetic one brings the twin's renderer and
# scipy, the IDS one the vendor's library, and `labd status` needs only the config models.
_CAMERA_MODULES = {"PeakCamera": "drivers.ids.peak", "ReplayCamera": "drivers.ids.replay",
                   "SyntheticCamera": "drivers.ids.synthetic"}


def __getattr__(name: str) -> Any:
    if name in _CAMERA_MODULES:
        return getattr(importlib.import_module(_CAMERA_MODULES[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_source(config: CameraConfig, *, eta_at: EtaAt | None = None,
                tank_length_m: float | None = None) -> FrameSource:
    """The frame source `config.driver` names. The synthetic camera needs the twin's `eta_at`
    and the flask's `tank_length_m` (m)."""
    if config.driver == "ids":
        from drivers.ids.peak import PeakCamera
        return PeakCamera(config)
    if config.driver == "replay":
        from drivers.ids.replay import ReplayCamera
        return ReplayCamera(config)
    if eta_at is None or tank_length_m is None:
        raise ValueError("the synthetic camera needs eta_at (the twin's η) and tank_length_m")
    from drivers.ids.synthetic import SyntheticCamera
    return SyntheticCamera(config, eta_at, tank_length_m=tank_length_m)


__all__ = [
    "CameraConfig",
    "CameraError",
    "CameraSettings",
    "DropReport",
    "EndOfStreamError",
    "Frame",
    "FrameRateUnreachableError",
    "FrameSource",
    "FrameTimeoutError",
    "FrameTruth",
    "NoCameraError",
    "PeakCamera",
    "ReplayCamera",
    "ReplayConfig",
    "Roi",
    "SyntheticCamera",
    "SyntheticConfig",
    "TriggerMode",
    "make_source",
]
