"""Reading a `labd.dataset/1` file back: its header, per-trial table and series in batches.

The learning code reads the file with h5py directly; this is labd's own side (`dataset info`,
tests, benchmarks).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from numpy.typing import NDArray

from labd.datasets.format import SCHEMA, SERIES, TRIAL_COUNTS, TRIAL_TEXT, TRIALS_GROUP


def open_dataset(path: str | Path) -> h5py.File:
    """Open a dataset file read-only, refusing anything that is not `labd.dataset/1`."""
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path}: not an HDF5 dataset file ({exc})") from None
    schema = f.attrs.get("schema")
    if isinstance(schema, bytes):
        schema = schema.decode()
    missing = [name for name in SERIES if name not in f]
    if schema != SCHEMA or missing or TRIALS_GROUP not in f:
        f.close()
        raise ValueError(f"{path}: schema is {schema!r} (missing: {missing or 'nothing'}); "
                         f"expected a {SCHEMA} file")
    return f


def header(f: h5py.File) -> dict[str, Any]:
    """The root attributes, with `tank`, `fluid` and `model` parsed from JSON."""
    attrs = {key: _plain(value) for key, value in f.attrs.items()}
    for key in ("tank", "fluid", "model"):
        attrs[key] = json.loads(str(attrs[key]))
    return attrs


def trials(f: h5py.File) -> dict[str, NDArray[Any]]:
    """The per-trial table: strings as str arrays, counts as int32 arrays."""
    group = f[TRIALS_GROUP]
    out: dict[str, NDArray[Any]] = {key: group[key].asstr()[...] for key in TRIAL_TEXT}
    out.update({key: group[key][...] for key in TRIAL_COUNTS})
    return out


def batches(f: h5py.File, names: tuple[str, ...] = tuple(SERIES),
            rows: int = 1024) -> Iterator[tuple[slice, dict[str, NDArray[Any]]]]:
    """The series `names` in blocks of `rows` trials, with the slice of trials each covers."""
    total = f[names[0]].shape[0]
    for start in range(0, total, rows):
        where = slice(start, min(start + rows, total))
        yield where, {name: f[name][where] for name in names}


def _plain(value: object) -> object:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value
