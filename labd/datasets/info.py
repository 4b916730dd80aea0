"""`labd dataset info`: what a dataset file holds, and how the analytic model does on it.

Counts by split, family and kind, the quality flags, mean |η| over the valid samples of each
split (seed: 2.19 mm training, 1.85 mm validation), and seed Table 1 for the analytic model
(`eta_model` against `eta`, valid samples only) on each split.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from labd.datasets.reader import batches, header, open_dataset, trials
from plans.validation import SEED_ETA_MEAN_MM, SEED_TABLE1, UNITS, masked_metrics, table1

SPLITS = ("train", "validation")


def describe(path: str | Path) -> dict[str, Any]:
    """Everything `dataset info` prints, as JSON-ready values (η in mm)."""
    with open_dataset(path) as f:
        head = header(f)
        table = trials(f)
        split = table["split"]
        abs_sum = dict.fromkeys(SPLITS, 0.0)
        valid = dict.fromkeys(SPLITS, 0)
        metrics: dict[str, dict[str, list[float]]] = {s: {} for s in SPLITS}
        for where, block in batches(f, ("eta", "eta_model", "mask")):
            rows = split[where]
            figures = masked_metrics(block["eta"], block["eta_model"], block["mask"])
            for name in SPLITS:
                chosen = rows == name
                abs_sum[name] += float(np.abs(block["eta"][chosen]).astype(np.float64).sum())
                valid[name] += int(block["mask"][chosen].sum())
                for key, values in figures.items():
                    metrics[name].setdefault(key, []).extend(values[chosen].tolist())
        length = f["acc"].shape[1]
    splits = {}
    for name in SPLITS:
        chosen = split == name
        splits[name] = {
            "trials": int(chosen.sum()),
            "families": dict(Counter(table["family"][chosen].tolist())),
            "kinds": dict(sorted(Counter(table["kind"][chosen].tolist()).items())),
            "eta_mean_abs_mm": abs_sum[name] / valid[name] * 1e3 if valid[name] else None,
            "seed_eta_mean_abs_mm": SEED_ETA_MEAN_MM[name],
            "valid_share": valid[name] / (int(chosen.sum()) * length) if chosen.any() else None,
            "table1": table1(metrics[name]),
        }
    return {
        "file": str(path),
        "header": {key: head[key] for key in ("schema", "source", "dt", "length_s", "tank",
                                              "fluid", "labd_version", "created_utc", "command")},
        "trials": len(split),
        "samples": length,
        "campaigns": dict(Counter(table["campaign"].tolist())),
        "quality": {key: int(table[key].sum())
                    for key in ("frame_drops", "vision_refusals", "faults")},
        "full_window": int((table["n_valid"] >= length).sum()),
        "splits": splits,
        "seed_table1": SEED_TABLE1,
    }


def render(info: dict[str, Any]) -> str:
    """The human-readable report."""
    head = info["header"]
    tank = head["tank"]
    lines = [
        f"{info['file']}: {head['schema']} from {head['source']}, {info['trials']} trials × "
        f"{info['samples']} samples ({head['length_s']:g} s at {head['dt'] * 1e3:g} ms)",
        f"  tank L {tank['length'] * 1e3:g} mm × ℓ {tank['width'] * 1e3:g} mm, fill "
        f"{tank['fill_height'] * 1e3:g} mm; labd {head['labd_version']}, {head['created_utc']}",
        f"  command: {head['command']}",
        f"  campaigns: {', '.join(f'{k} ({v})' for k, v in info['campaigns'].items())}",
        "  quality: " + ", ".join(f"{k.replace('_', ' ')} {v}"
                                  for k, v in info["quality"].items())
        + f"; {info['full_window']} trials fill the whole window (longer ones are cut)",
    ]
    for name, split in info["splits"].items():
        if not split["trials"]:
            lines.append(f"{name}: no trials")
            continue
        eta = split["eta_mean_abs_mm"]
        lines.append(f"{name}: {split['trials']} trials "
                     f"({', '.join(f'{k} {v}' for k, v in split['families'].items())}); "
                     f"mean |η| {'-' if eta is None else f'{eta:.2f}'} mm "
                     f"(seed {split['seed_eta_mean_abs_mm']:.2f} mm)")
        lines.append("  kinds: " + ", ".join(f"{k} {v}" for k, v in split["kinds"].items()))
        lines.append("  analytic model vs η     mean ± std        seed")
        for key, figure in split["table1"].items():
            seed_mean, seed_std = SEED_TABLE1[key]
            unit = UNITS[key]
            lines.append(f"    {key:<10} {figure['mean']:8.2f} ± {figure['std']:6.2f} {unit:<2}  "
                         f"{seed_mean:5.1f} ± {seed_std:4.1f} {unit}")
    return "\n".join(lines)
