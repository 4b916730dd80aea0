"""Photometric checks that reject a frame before any edge is looked for."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from labd.vision.config import QualityLimits

_SAMPLE_STRIDE = 8  # a sparse grid is enough to judge exposure, and costs ~1 % of the frame
_BRIGHT_QUANTILE = 0.95


def exposure_problem(roi: NDArray[np.uint8], limits: QualityLimits) -> str | None:
    """Why the ROI's exposure rules out a measurement ('dark …', 'saturated …'), or None."""
    sample = roi[::_SAMPLE_STRIDE, ::_SAMPLE_STRIDE].ravel()
    if sample.size == 0:
        sample = roi.ravel()
    rank = min(int(_BRIGHT_QUANTILE * sample.size), sample.size - 1)
    bright = float(np.partition(sample, rank)[rank])
    if bright < limits.min_bright_dn:
        return (f"dark: 95th-percentile level {bright:.0f} DN is below "
                f"min_bright_dn = {limits.min_bright_dn:.0f}")
    saturated = np.count_nonzero(sample == 255) / sample.size
    if saturated > limits.max_saturated_fraction:
        return (f"saturated: {saturated:.1%} of pixels at 255 exceeds "
                f"max_saturated_fraction = {limits.max_saturated_fraction:.1%}")
    return None
