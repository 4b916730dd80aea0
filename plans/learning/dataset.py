"""Reading a `labd.dataset/1` HDF5 file (docs/architecture.md,
"Results and datasets").

Only numpy and h5py: `labd model evaluate` reads datasets on a PC without torch.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
from numpy.typing import NDArray

from plans.models import Fluid, MSDModel, Tank

SCHEMA = "labd.dataset/1"
SPLITS = ("train", "validation")


@dataclass(frozen=True)
class Dataset:
    """The arrays of one dataset file (N trials × T samples every `dt` s), SI units.

    `acc` (m/s²), `eta` (m, zero where masked), `eta_model` (m, the analytic prediction), `mask`
    (sample valid); per trial `names`, `recipe_hashes` (hex sha256), `kinds`, `families`,
    `splits` and `n_valid`.
    """

    path: Path
    sha256: str
    dt: float
    tank: Tank
    fluid: Fluid
    model: MSDModel
    acc: NDArray[np.float64]
    eta: NDArray[np.float64]
    eta_model: NDArray[np.float64]
    mask: NDArray[np.bool_]
    names: NDArray[np.str_]
    recipe_hashes: NDArray[np.str_]
    kinds: NDArray[np.str_]
    families: NDArray[np.str_]
    splits: NDArray[np.str_]
    n_valid: NDArray[np.int64]

    @property
    def n_trials(self) -> int:
        return int(self.acc.shape[0])

    def indices(self, split: str | None) -> NDArray[np.int64]:
        """Trial indices of `split` ("train", "validation"), or of every trial for None."""
        if split is None:
            return np.arange(self.n_trials)
        if split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
        return np.flatnonzero(self.splits == split)

    def split_counts(self) -> dict[str, int]:
        return {name: int(np.count_nonzero(self.splits == name)) for name in SPLITS}

    def selection_split(self, fraction: float) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """The train split cut in two: (fit, selection) trial indices.

        Selection is the `fraction` of training trials (at least one, and never all) whose recipe
        hashes rank lowest by their last 64 bits; the validation split is drawn from the first 64
        bits, so the two are independent. Early stopping and hyperparameter search look only at
        selection, which keeps the validation split unseen until it is reported.
        """
        if not 0.0 < fraction < 1.0:
            raise ValueError(f"selection fraction must be in (0, 1), got {fraction}")
        train = self.indices("train")
        if train.size < 2:
            raise ValueError(f"{self.path}: {train.size} training trials; selection needs two")
        count = min(max(round(fraction * train.size), 1), train.size - 1)
        keys = [int(h[-16:], 16) for h in self.recipe_hashes[train]]
        ranked = train[np.argsort(keys, kind="stable")]
        return np.sort(ranked[count:]), np.sort(ranked[:count])


def file_sha256(path: Path) -> str:
    """Hex sha256 of a file's bytes: the dataset's identity in a model card."""
    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _strings(group: h5py.Group, name: str) -> NDArray[np.str_]:
    return np.array([v.decode() if isinstance(v, bytes) else str(v) for v in group[name][()]])


def load_dataset(path: str | Path) -> Dataset:
    """Read a dataset file, refusing one that is not `labd.dataset/1` with a clear error."""
    path = Path(path)
    try:
        file = h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path}: not a readable HDF5 dataset ({exc})") from exc
    with file:
        schema = file.attrs.get("schema")
        if isinstance(schema, bytes):
            schema = schema.decode()
        if schema != SCHEMA:
            raise ValueError(f"{path}: schema is {schema!r}, expected {SCHEMA!r}")
        for name in ("acc", "eta", "mask", "eta_model", "trials"):
            if name not in file:
                raise ValueError(f"{path}: missing {name!r}")
        tank = Tank.model_validate_json(file.attrs["tank"])
        fluid = Fluid.model_validate_json(file.attrs["fluid"])
        params = json.loads(file.attrs["model"])
        model = MSDModel(tank=tank, fluid=fluid,
                         **{k: v for k, v in params.items() if k not in ("tank", "fluid")})
        trials = file["trials"]
        data = Dataset(
            path=path,
            sha256=file_sha256(path),
            dt=float(file.attrs["dt"]),
            tank=tank,
            fluid=fluid,
            model=model,
            acc=file["acc"][()].astype(np.float64),
            eta=file["eta"][()].astype(np.float64),
            eta_model=file["eta_model"][()].astype(np.float64),
            mask=file["mask"][()].astype(bool),
            names=_strings(trials, "name"),
            recipe_hashes=_strings(trials, "recipe_hash"),
            kinds=_strings(trials, "kind"),
            families=_strings(trials, "family"),
            splits=_strings(trials, "split"),
            n_valid=trials["n_valid"][()].astype(np.int64),
        )
    if data.acc.shape != data.eta.shape or data.acc.shape != data.mask.shape:
        raise ValueError(f"{path}: acc, eta and mask differ in shape")
    return data
