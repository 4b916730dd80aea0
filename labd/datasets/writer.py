"""Writing a `labd.dataset/1` file (see `labd.datasets.format` for the contract).

The file is written beside its destination under a temporary name and renamed into place only
when complete, so a failed or interrupted run leaves any existing file untouched, and an existing
file is replaced only when asked (`force`). One file holds one tank, one fluid, one model and
one dt: `require_same_setup` refuses anything else.
"""

from __future__ import annotations

import contextlib
import datetime as dt_
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

import h5py
import numpy as np

from labd import __version__
from labd.datasets.format import (
    CHUNK_ROWS,
    GZIP_LEVEL,
    SCHEMA,
    SERIES,
    TRIAL_COUNTS,
    TRIAL_TEXT,
    TRIALS_GROUP,
    Source,
    n_samples,
)
from labd.datasets.splits import VALIDATION_FRACTION, split_for
from labd.datasets.trial import TrialSeries, to_row
from plans.models import Fluid, MSDModel, Tank


class SetupMismatchError(ValueError):
    """A trial comes from another tank, fluid or controller cycle than the file's."""


class DatasetWriter:
    """Builds one dataset file; use as a context manager, `add` batches of trials, and leave.

    `model` is the analytic model of the station (its tank and fluid are the file's), `dt` the
    grid (s), `length_s` the row length (s). `command` is the command line recorded in the file.
    """

    def __init__(self, path: str | Path, *, model: MSDModel, dt: float, length_s: float,
                 source: Source, command: str, force: bool = False,
                 validation_fraction: float = VALIDATION_FRACTION) -> None:
        self.path = Path(path)
        if self.path.exists() and not force:
            raise FileExistsError(f"{self.path} already exists; pass --force to replace it")
        if self.path.is_dir():
            raise IsADirectoryError(f"{self.path} is a directory, not a dataset file")
        if not self.path.parent.is_dir():
            raise FileNotFoundError(f"{self.path.parent} does not exist")
        self.model = model
        self.dt = dt
        self.length_s = length_s
        self.length = n_samples(length_s, dt)
        self.validation_fraction = validation_fraction
        self._info: dict[str, list[object]] = {key: [] for key in TRIAL_TEXT + TRIAL_COUNTS}
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.",
                                   suffix=".part")
        os.close(fd)
        self._tmp = Path(tmp)
        self._file = h5py.File(self._tmp, "w")
        self._write_header(source, command)
        self._series = {name: self._file.create_dataset(
            name, shape=(0, self.length), maxshape=(None, self.length), dtype=dtype,
            chunks=(CHUNK_ROWS, self.length), compression="gzip",
            compression_opts=GZIP_LEVEL, shuffle=True) for name, dtype in SERIES.items()}

    def _write_header(self, source: Source, command: str) -> None:
        attrs = self._file.attrs
        attrs["schema"] = SCHEMA
        attrs["dt"] = float(self.dt)
        attrs["length_s"] = float(self.length_s)
        attrs["tank"] = self.model.tank.model_dump_json()
        attrs["fluid"] = self.model.fluid.model_dump_json()
        attrs["model"] = self.model.model_dump_json()
        attrs["labd_version"] = __version__
        attrs["command"] = command
        attrs["source"] = source
        attrs["created_utc"] = dt_.datetime.now(dt_.UTC).isoformat(timespec="seconds")
        attrs["validation_fraction"] = float(self.validation_fraction)

    @property
    def count(self) -> int:
        """Trials written so far."""
        return len(self._info["name"])

    def require_same_setup(self, tank: Tank, fluid: Fluid, dt: float, where: str) -> None:
        """Refuse a trial recorded with another tank, fluid or cycle than the file's."""
        problems = []
        if tank != self.model.tank:
            problems.append(f"tank {tank.model_dump()} is not the dataset's "
                            f"{self.model.tank.model_dump()}")
        if fluid != self.model.fluid:
            problems.append(f"fluid {fluid.model_dump()} is not the dataset's "
                            f"{self.model.fluid.model_dump()}")
        if not np.isclose(dt, self.dt, rtol=1e-9, atol=0):
            problems.append(f"dt = {dt} s is not the dataset's {self.dt} s")
        if problems:
            raise SetupMismatchError(f"{where}: {'; '.join(problems)}; one dataset file holds "
                                     f"one tank, fluid and dt")

    def add(self, trials: Sequence[TrialSeries]) -> None:
        """Append trials (any number; rows are written in the order given)."""
        if not trials:
            return
        rows = [to_row(trial, self.length) for trial in trials]
        batch = {name: np.stack([getattr(row, name) for row in rows])
                 for name in ("acc", "s_cmd", "v_cmd", "s_fb", "eta", "mask")}
        batch["eta_model"] = self.model.simulate(batch["acc"], self.dt)
        start = self.count
        for name, dataset in self._series.items():
            dataset.resize(start + len(rows), axis=0)
            dataset[start:] = batch[name].astype(SERIES[name])
        for trial, row in zip(trials, rows, strict=True):
            info = trial.info
            for key in TRIAL_TEXT:
                if key == "split":
                    value: object = split_for(info.recipe_hash, info.family,
                                              self.validation_fraction)
                else:
                    value = getattr(info, key)
                self._info[key].append(value)
            self._info["n_valid"].append(row.n_valid)
            for key in ("frame_drops", "vision_refusals", "faults"):
                self._info[key].append(getattr(info, key))

    def close(self) -> Path:
        """Write the per-trial entries, and move the finished file into place."""
        if self.count == 0:
            raise ValueError(f"{self.path}: no trials to write")
        group = self._file.create_group(TRIALS_GROUP)
        text = h5py.string_dtype(encoding="utf-8")
        for key in TRIAL_TEXT:
            group.create_dataset(key, data=np.array(self._info[key], dtype=object), dtype=text)
        for key in TRIAL_COUNTS:
            group.create_dataset(key, data=np.asarray(self._info[key], dtype=np.int32))
        self._file.close()
        os.replace(self._tmp, self.path)
        return self.path

    def abandon(self) -> None:
        """Drop the unfinished file; the destination is left as it was."""
        with contextlib.suppress(Exception):
            self._file.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            try:
                self.close()
            except BaseException:
                self.abandon()
                raise
        else:
            self.abandon()

