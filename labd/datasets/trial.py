"""One trial's series on the 4 ms grid, and how it becomes a fixed-length row of the file."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TrialInfo:
    """The per-trial entries of `trials/` that the writer does not work out itself.

    `recipe_hash` is the hex sha256 of the recipe JSON; `source` the file the trial came from
    ("" for synth) and `source_sha256` its digest.
    """

    name: str
    recipe_hash: str
    kind: str
    family: str
    campaign: str
    source: str = ""
    source_sha256: str = ""
    frame_drops: int = 0
    vision_refusals: int = 0
    faults: int = 0


@dataclass(frozen=True)
class TrialSeries:
    """A trial's samples on the grid, from its first setpoint to the end of its recording.

    `acc` (m/s²), `s_cmd` (m), `v_cmd` (m/s) and `s_fb` (m) are defined at every sample; `eta`
    (m) is NaN where there is no valid measurement (a dropped frame, a refused fit). All have the
    same length, the trial's sample count.
    """

    acc: FloatArray
    s_cmd: FloatArray
    v_cmd: FloatArray
    s_fb: FloatArray
    eta: FloatArray
    info: TrialInfo = field(compare=False)

    def __post_init__(self) -> None:
        lengths = {name: np.shape(getattr(self, name))
                   for name in ("acc", "s_cmd", "v_cmd", "s_fb", "eta")}
        if len(set(lengths.values())) != 1 or len(lengths["acc"]) != 1:
            raise ValueError(f"trial {self.info.name!r}: series must be 1-D and of equal "
                             f"length, got shapes {lengths}")
        if len(self.acc) < 2:
            raise ValueError(f"trial {self.info.name!r}: needs at least 2 samples")

    @property
    def n_samples(self) -> int:
        return len(self.acc)


@dataclass(frozen=True)
class Row:
    """One trial as the file stores it: every series exactly `length` samples."""

    acc: FloatArray
    s_cmd: FloatArray
    v_cmd: FloatArray
    s_fb: FloatArray
    eta: FloatArray
    mask: NDArray[np.bool_]
    n_valid: int


def to_row(trial: TrialSeries, length: int) -> Row:
    """Truncate or pad `trial` to `length` samples.

    Padding after the trial's end: acc = 0, v = 0, positions held at their last value, and the
    mask false. η is 0 wherever it is masked (missing inside the trial, or padding).
    `n_valid` is the number of samples kept before padding or truncation.
    """
    n = min(trial.n_samples, length)

    def fitted(x: FloatArray, pad: float | None) -> FloatArray:
        out = np.empty(length, dtype=np.float64)
        out[:n] = x[:n]
        out[n:] = x[n - 1] if pad is None else pad
        return out

    eta = fitted(trial.eta, np.nan)
    mask = np.isfinite(eta)
    eta[~mask] = 0.0
    return Row(acc=fitted(trial.acc, 0.0), s_cmd=fitted(trial.s_cmd, None),
               v_cmd=fitted(trial.v_cmd, 0.0), s_fb=fitted(trial.s_fb, None), eta=eta,
               mask=mask, n_valid=n)
