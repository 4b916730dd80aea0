"""Checking a frame at the boundary and cutting out the measured region."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from labd.vision.config import MeasuredRegion


class FrameError(ValueError):
    """A frame the pipeline cannot take at all (wrong type, dtype, shape, or ROI)."""


def crop(frame: object, roi: MeasuredRegion | None) -> NDArray[np.uint8]:
    """The ROI of a Mono8 frame as a view (no copy); the whole frame when `roi` is None."""
    if not isinstance(frame, np.ndarray):
        raise FrameError(f"frame must be a numpy array, got {type(frame).__name__}")
    if frame.dtype != np.uint8:
        raise FrameError(f"frame must be Mono8 (uint8), got dtype {frame.dtype}")
    if frame.ndim != 2:
        raise FrameError(f"frame must be 2-D (rows × columns), got shape {frame.shape}")
    height, width = frame.shape
    if height == 0 or width == 0:
        raise FrameError(f"frame is empty (shape {frame.shape})")
    if roi is None:
        return frame
    if roi.x + roi.width > width or roi.y + roi.height > height:
        raise FrameError(f"roi x={roi.x}, y={roi.y}, width={roi.width}, height={roi.height} "
                         f"reaches outside the {width}×{height} frame")
    return frame[roi.y:roi.y + roi.height, roi.x:roi.x + roi.width]
