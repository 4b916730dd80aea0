"""Seed Table 1 and the per-trial figures of Fig. 4 for predictions against a dataset's η.

numpy only, so `labd model evaluate` runs where torch is not installed.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from plans.learning.dataset import Dataset
from plans.metrics import compare

FIGURES = ("mae", "rmse", "max_error", "p2p_ratio")


def trial_figures(data: Dataset, indices: NDArray[np.int64],
                  predicted: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """MAE, RMSE, max error (m) and P2P (%) per trial over its valid samples; `predicted` is
    (len(indices), T). Trials with no valid or all-zero η give NaN."""
    out = {name: np.full(indices.size, np.nan) for name in FIGURES}
    for row, i in enumerate(indices):
        valid = data.mask[i, : data.n_valid[i]]
        measured = data.eta[i, : data.n_valid[i]][valid]
        if not measured.size or not np.any(measured):
            continue
        figures = compare(measured, predicted[row, : data.n_valid[i]][valid])
        for name in FIGURES:
            out[name][row] = float(figures[name])
    return out


def table(figures: Mapping[str, NDArray[np.float64]]) -> dict[str, tuple[float, float]]:
    """Mean and standard deviation of each figure (seed Table 1), and of |P2P|."""
    rows = {name: figures[name] for name in FIGURES}
    rows["abs_p2p_ratio"] = np.abs(figures["p2p_ratio"])
    return {name: (float(np.nanmean(v)), float(np.nanstd(v))) for name, v in rows.items()}


def format_tables(tables: Mapping[str, Mapping[str, tuple[float, float]]]) -> str:
    """Table 1 with one column per model: mean ± std, errors in mm, P2P in %."""
    names = list(tables)
    width = max(16, *(len(n) + 2 for n in names))
    lines = [f"{'metric':<14}" + "".join(f"{n:>{width}}" for n in names) + "  unit"]
    for figure, label, unit, scale in (("mae", "MAE", "mm", 1e3), ("rmse", "RMSE", "mm", 1e3),
                                       ("max_error", "Max error", "mm", 1e3),
                                       ("p2p_ratio", "P2P ratio", "%", 1.0),
                                       ("abs_p2p_ratio", "|P2P| ratio", "%", 1.0)):
        cells = []
        for name in names:
            mean, std = tables[name][figure]
            cells.append(f"{mean * scale:.3f} ± {std * scale:.3f}".rjust(width))
        lines.append(f"{label:<14}" + "".join(cells) + f"  {unit}")
    return "\n".join(lines)


def write_trial_csv(path: Path, data: Dataset, indices: NDArray[np.int64],
                    per_model: Iterable[tuple[str, Mapping[str, NDArray[np.float64]]]]) -> None:
    """One row per trial and model: name, kind, family, split, model, then the four figures."""
    with path.open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["trial", "kind", "family", "split", "model", "mae_m", "rmse_m",
                         "max_error_m", "p2p_ratio_pct"])
        for model, figures in per_model:
            for row, i in enumerate(indices):
                writer.writerow([data.names[i], data.kinds[i], data.families[i], data.splits[i],
                                 model, *(f"{figures[f][row]:.6g}" for f in FIGURES)])
