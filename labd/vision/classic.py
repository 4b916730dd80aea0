"""The seed's pipeline as written (thesis §1.1), kept as the reference and baseline.

ROI → Gaussian smoothing → Otsu threshold (liquid segmentation) → Canny edges of the mask →
every edge pixel into one least-squares line y = m·x + b. Nothing here is robust on purpose: the
threshold is one level for the whole ROI, so uneven backlight moves the edge, and every contour
(droplets included) enters the fit.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

SMOOTHING_KERNEL = (5, 5)
CANNY_THRESHOLDS = (50, 150)


def classic_edge_points(roi: NDArray[np.uint8]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Column and row (ROI px) of every Canny edge pixel of the Otsu-segmented, smoothed ROI."""
    smoothed = cv2.GaussianBlur(roi, SMOOTHING_KERNEL, 0)
    _, mask = cv2.threshold(smoothed, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    edges = cv2.Canny(mask, *CANNY_THRESHOLDS)
    rows, cols = np.nonzero(edges)
    return cols.astype(np.float64), rows.astype(np.float64)
