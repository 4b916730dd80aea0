"""Seed Table 1 and the per-trial figures of Fig. 4 for predictions against a dataset's η, with
`plans.validation` (the same figures `labd dataset info` and `labd results` give).

numpy only, so `labd model evaluate` runs where torch is not installed.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from plans.learning.dataset import Dataset
from plans.validation import METRICS, UNITS, Figure, masked_metrics, table1

ABS_P2P = "abs_p2p_ratio"
"""Mean |P2P| (%): the issue's target is on it, and signed P2P errors cancel in a mean."""


def trial_figures(data: Dataset, indices: NDArray[np.int64],
                  predicted: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """MAE, RMSE, max error (m) and P2P (%) per trial over its valid samples; `predicted` is
    (len(indices), T). A trial with no valid or all-zero η gets NaN."""
    valid = np.arange(data.acc.shape[1])[None, :] < data.n_valid[indices, None]
    return masked_metrics(data.eta[indices], predicted, data.mask[indices] & valid)


def table(figures: Mapping[str, NDArray[np.float64]]) -> dict[str, Figure]:
    """Seed Table 1 (mean ± std in mm and %), and the same of |P2P|."""
    out = table1(figures)
    out[ABS_P2P] = table1({"p2p_ratio": np.abs(figures["p2p_ratio"])})["p2p_ratio"]
    return out


def format_tables(tables: Mapping[str, Mapping[str, Figure]]) -> str:
    """Table 1 with one column per model: mean ± std, errors in mm, P2P in %."""
    names = list(tables)
    width = max(18, *(len(n) + 2 for n in names))
    lines = [f"{'metric':<14}" + "".join(f"{n:>{width}}" for n in names) + "  unit"]
    for figure in (*METRICS, ABS_P2P):
        cells = "".join(f"{tables[n][figure]['mean']:.3f} ± {tables[n][figure]['std']:.3f}"
                        .rjust(width) for n in names)
        unit = UNITS.get(figure, "%")
        lines.append(f"{figure:<14}{cells}  {unit}")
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
                                 model, *(f"{figures[f][row]:.6g}" for f in METRICS)])
