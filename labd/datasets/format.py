"""The dataset file's contract, `labd.dataset/1`: one HDF5 file of N trials × T samples.

Shared with the learning code (`plans.learning` reads it with h5py alone), so the names here are
the contract and must not change without a new schema version:

- root attributes: `schema`, `dt` (s), `length_s` (s), `tank`, `fluid`, `model` (JSON of the
  pydantic `Tank`, `Fluid` and `MSDModel`), `labd_version`, `command`, `source` ("build" or
  "synth"), `created_utc`;
- N × T series, chunked and gzip-compressed: `acc` (m/s², commanded), `eta` (m, measured or the
  twin's truth), `mask` (sample valid), `eta_model` (m, analytic MSD prediction), `s_cmd` (m),
  `v_cmd` (m/s), `s_fb` (m, feedback position);
- group `trials/`: one entry per trial of each of `TRIAL_TEXT` (UTF-8 strings) and `TRIAL_COUNTS`
  (int32).

After a trial ends the row is padded: acc = 0, v = 0, s held, mask = False, and η is 0 wherever
it is masked.
"""

from __future__ import annotations

from typing import Final, Literal

import numpy as np

SCHEMA: Final = "labd.dataset/1"

SERIES: Final[dict[str, type[np.generic]]] = {
    "acc": np.float32,
    "eta": np.float32,
    "mask": np.bool_,
    "eta_model": np.float32,
    "s_cmd": np.float32,
    "v_cmd": np.float32,
    "s_fb": np.float32,
}
"""The N × T datasets and their types."""

TRIAL_TEXT: Final = ("name", "recipe_hash", "kind", "family", "source", "source_sha256",
                     "campaign", "split")
TRIAL_COUNTS: Final = ("n_valid", "frame_drops", "vision_refusals", "faults")
TRIALS_GROUP: Final = "trials"

Source = Literal["build", "synth"]
Split = Literal["train", "validation"]

DEFAULT_LENGTH_S: Final = 6.0
"""Window length (s): the seed truncates and pads every acquisition to 6 s (§2.3)."""

CHUNK_ROWS: Final = 64
"""Trials per chunk: a training batch reads whole chunks, and a chunk of 6 s rows is ~380 kB."""

GZIP_LEVEL: Final = 4


def n_samples(length_s: float, dt: float) -> int:
    """Samples in a window of `length_s` (s) on the `dt` (s) grid; it must be a whole number."""
    n = round(length_s / dt)
    if n < 2 or abs(n * dt - length_s) > 1e-9 * max(1.0, length_s):
        raise ValueError(f"length_s = {length_s!r} s must be a whole number (≥ 2) of samples "
                         f"dt = {dt!r} s")
    return n
