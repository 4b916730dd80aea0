"""Cameras behind one async frame-source interface (`drivers.ids.source`): the IDS peak camera,
a recording played back, and the digital twin's synthetic camera. `make_source` builds the one a
`CameraConfig` names."""

from __future__ import annotations

from drivers.ids.config import CameraConfig, ReplayConfig, Roi, SyntheticConfig, TriggerMode
from drivers.ids.peak import PeakCamera
from drivers.ids.replay import ReplayCamera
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
from drivers.ids.synthetic import EtaAt, SyntheticCamera


def make_source(config: CameraConfig, *, eta_at: EtaAt | None = None,
                tank_length_m: float | None = None) -> FrameSource:
    """The frame source `config.driver` names. The synthetic camera needs the twin's `eta_at`
    and the flask's `tank_length_m` (m)."""
    if config.driver == "ids":
        return PeakCamera(config)
    if config.driver == "replay":
        return ReplayCamera(config)
    if eta_at is None or tank_length_m is None:
        raise ValueError("the synthetic camera needs eta_at (the twin's η) and tank_length_m")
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
