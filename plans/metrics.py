"""Validation metrics between a measured and a predicted wave-height series (seed Table 1).

All take arrays in metres with time on the last axis; leading axes are a batch and are kept.
`p2p_ratio` is a percentage.
"""

from __future__ import annotations

from typing import TypedDict

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plans.models.modal_filter import as_signal


class Comparison(TypedDict):
    """The seed's four figures: errors in m, the peak ratio in percent."""

    mae: float | NDArray[np.float64]
    rmse: float | NDArray[np.float64]
    max_error: float | NDArray[np.float64]
    p2p_ratio: float | NDArray[np.float64]


def _pair(measured: ArrayLike, predicted: ArrayLike) -> tuple[NDArray[np.float64], ...]:
    m = as_signal(measured, "measured")
    p = as_signal(predicted, "predicted")
    if m.shape != p.shape:
        raise ValueError(f"measured and predicted differ in shape: {m.shape} vs {p.shape}")
    return m, p


def _scalar(x: NDArray[np.float64]) -> float | NDArray[np.float64]:
    return float(x) if x.ndim == 0 else x


def mae(measured: ArrayLike, predicted: ArrayLike) -> float | NDArray[np.float64]:
    """Mean absolute error (m)."""
    m, p = _pair(measured, predicted)
    return _scalar(np.mean(np.abs(p - m), axis=-1))


def rmse(measured: ArrayLike, predicted: ArrayLike) -> float | NDArray[np.float64]:
    """Root-mean-square error (m)."""
    m, p = _pair(measured, predicted)
    return _scalar(np.sqrt(np.mean((p - m) ** 2, axis=-1)))


def max_error(measured: ArrayLike, predicted: ArrayLike) -> float | NDArray[np.float64]:
    """Largest absolute error over the series (m)."""
    m, p = _pair(measured, predicted)
    return _scalar(np.max(np.abs(p - m), axis=-1))


def p2p_ratio(measured: ArrayLike, predicted: ArrayLike) -> float | NDArray[np.float64]:
    """Percentage difference of the peak |η|: 100·(peak_predicted − peak_measured)/peak_measured.

    Positive when the model overestimates the peak. A measured series that is identically zero
    has no defined ratio and raises.
    """
    m, p = _pair(measured, predicted)
    peak_m = np.max(np.abs(m), axis=-1)
    if np.any(peak_m == 0):
        raise ValueError("p2p_ratio is undefined where the measured series is identically zero")
    return _scalar(100.0 * (np.max(np.abs(p), axis=-1) - peak_m) / peak_m)


def compare(measured: ArrayLike, predicted: ArrayLike) -> Comparison:
    """All four metrics of seed Table 1 for a measured and a predicted series."""
    return Comparison(
        mae=mae(measured, predicted),
        rmse=rmse(measured, predicted),
        max_error=max_error(measured, predicted),
        p2p_ratio=p2p_ratio(measured, predicted),
    )
