"""Vision: the free surface from camera frames, camera calibration and the optics' MTF."""

from labd.vision.calibration import CalibrationError, CameraCalibration, calibrate_camera
from labd.vision.config import MeasuredRegion, QualityLimits, SubpixelTuning, VisionConfig
from labd.vision.extractor import SurfaceExtractor
from labd.vision.fit import SurfaceFit
from labd.vision.frames import FrameError

__all__ = [
    "CalibrationError",
    "CameraCalibration",
    "FrameError",
    "MeasuredRegion",
    "QualityLimits",
    "SubpixelTuning",
    "SurfaceExtractor",
    "SurfaceFit",
    "VisionConfig",
    "calibrate_camera",
]
