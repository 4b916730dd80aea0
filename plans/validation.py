"""Seed Table 1 over a set of trials: per-trial metrics on masked series, then mean ± std.

`plans.metrics` compares two whole series; recorded trials have holes (dropped frames, refused
fits) and padding, so `masked_metrics` compares only the valid samples of each row. `table1`
then summarises a set of trials the way the seed's Table 1 does (mean and standard deviation over
trials), in mm and %, with the seed's own figures in `SEED_TABLE1` to put beside them.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray
from typing_extensions import TypedDict  # pydantic needs it for TypedDict fields on 3.11

FloatArray = NDArray[np.float64]

METRICS: Final = ("mae", "rmse", "max_error", "p2p_ratio")
"""The seed's four figures, by the names `plans.metrics.compare` gives them."""

UNITS: Final = {"mae": "mm", "rmse": "mm", "max_error": "mm", "p2p_ratio": "%"}

SEED_TABLE1: Final = {"mae": (1.0, 1.5), "rmse": (1.4, 1.8), "max_error": (4.2, 4.2),
                      "p2p_ratio": (6.1, 10.1)}
"""Seed Table 1, the analytic model against the flask: (mean, std) in mm, and % for P2P."""

SEED_ETA_MEAN_MM: Final = {"train": 2.19, "validation": 1.85}
"""Mean |η| (mm) of the seed's training and validation sets (§4.1, §4.2)."""


def masked_metrics(measured: ArrayLike, predicted: ArrayLike,
                   mask: ArrayLike) -> dict[str, FloatArray]:
    """MAE, RMSE, max error (m) and P2P ratio (%) of each row, over its `mask`ed samples.

    Rows are trials (last axis time). A row with no valid sample, or whose valid measured
    samples are all zero (P2P undefined), gets NaN for the figures it cannot have.
    """
    m = np.atleast_2d(np.asarray(measured, dtype=np.float64))
    p = np.atleast_2d(np.asarray(predicted, dtype=np.float64))
    keep = np.atleast_2d(np.asarray(mask, dtype=bool))
    if not (m.shape == p.shape == keep.shape):
        raise ValueError(f"measured, predicted and mask differ in shape: {m.shape}, {p.shape}, "
                         f"{keep.shape}")
    count = keep.sum(axis=-1)
    error = np.where(keep, np.abs(p - m), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mae = error.sum(axis=-1) / count
        rmse = np.sqrt((error**2).sum(axis=-1) / count)
        max_error = np.where(count > 0, error.max(axis=-1, initial=0.0), np.nan)
        peak_m = np.where(keep, np.abs(m), 0.0).max(axis=-1, initial=0.0)
        peak_p = np.where(keep, np.abs(p), 0.0).max(axis=-1, initial=0.0)
        p2p = np.where(peak_m > 0, 100.0 * (peak_p - peak_m) / peak_m, np.nan)
    return {"mae": mae, "rmse": rmse, "max_error": max_error, "p2p_ratio": p2p}


class Figure(TypedDict):
    mean: float
    std: float
    n: int


def table1(per_trial: Mapping[str, Iterable[float | None]]) -> dict[str, Figure]:
    """Mean ± std over trials of each metric, in mm (errors given in m) and % (P2P).

    Missing values (None, NaN) are left out of that metric's figure; `n` says how many counted.
    The std is the sample standard deviation (ddof = 1), 0 for a single trial.
    """
    out: dict[str, Figure] = {}
    for name in METRICS:
        values = np.array([np.nan if v is None else v for v in per_trial.get(name, [])],
                          dtype=np.float64)
        values = values[np.isfinite(values)]
        scale = 1e3 if UNITS[name] == "mm" else 1.0
        out[name] = Figure(
            mean=float(values.mean() * scale) if values.size else float("nan"),
            std=float(values.std(ddof=1) * scale) if values.size > 1 else 0.0,
            n=int(values.size))
    return out
