"""The seed's pipeline as written (thesis §1.1), kept as the reference and baseline.

ROI → Gaussian smoothing → Otsu threshold (liquid segmentation) → Canny edges of the mask →
every edge pixel into one least-squares line y = m·x + b. Nothing here is robust on purpose: the
threshold is one level for the whole ROI, so uneven backlight moves the edge, and every contour
(droplets included) enters the fit.

The seed ran it on an ROI inside the flask's walls (its Fig. 3). A frame that shows the walls
would give the fit their vertical edges, so the interior is found first (`interior_columns`):
the walls are dark from top to bottom, while every column inside has lit air above the liquid.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

SMOOTHING_KERNEL = (5, 5)
CANNY_THRESHOLDS = (50, 150)


WALL_INSET_PX = 4
"""Columns dropped inside each wall: the smoothing kernel's reach plus the wall's blurred edge."""


def interior_columns(smoothed: NDArray[np.uint8], level: float) -> slice:
    """The widest run of columns that hold lit air (some pixel above `level`, the Otsu level),
    inset by WALL_INSET_PX each side: the flask's inside, between its dark walls."""
    lit = smoothed.max(axis=0) > level
    best, start = (0, 0), None
    for column, is_lit in enumerate([*lit, False]):
        if is_lit and start is None:
            start = column
        elif not is_lit and start is not None:
            if column - start > best[1] - best[0]:
                best = (start, column)
            start = None
    first, end = best[0] + WALL_INSET_PX, best[1] - WALL_INSET_PX
    return slice(first, end) if end > first else slice(0, 0)


def classic_edge_points(roi: NDArray[np.uint8]) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                         int]:
    """Column and row (ROI px) of every Canny edge pixel of the Otsu-segmented, smoothed ROI
    between the flask's walls, and the number of columns between them."""
    smoothed = cv2.GaussianBlur(roi, SMOOTHING_KERNEL, 0)
    level, mask = cv2.threshold(smoothed, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    inside = interior_columns(smoothed, level)
    edges = cv2.Canny(mask[:, inside], *CANNY_THRESHOLDS)
    rows, cols = np.nonzero(edges)
    # Canny marks the interior's own first and last columns where the mask is cut off.
    keep = (cols > 0) & (cols < edges.shape[1] - 1)
    return ((cols[keep] + inside.start).astype(np.float64), rows[keep].astype(np.float64),
            max(inside.stop - inside.start, 0))
