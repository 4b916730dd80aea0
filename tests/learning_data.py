"""Small `labd.dataset/1` files from the twin's liquid truth, for the learning tests.

A stand-in for `labd dataset synth` (issue 15) until it is on main: same contract, written with
h5py, with the twin's truth as the measured η.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path

import h5py
import numpy as np

from drivers.twin.liquid import LiquidTruth, LiquidTruthConfig
from plans.models import EXAMPLE_TANK, MSDModel
from plans.profiles.randomized import random_recipes

LINEAR_TWIN = LiquidTruthConfig(hardening=0.0, crest_asymmetry=0.0)
"""The default twin's damping (0.55), gain (0.93) and delay, without its nonlinearity."""


def write_twin_dataset(path: Path, *, count: int = 24, length_s: float = 4.0, seed: int = 7,
                       truth: LiquidTruthConfig | None = None,
                       validation_fraction: float = 0.25) -> Path:
    """`count` random recipes, their twin truth η and the analytic model's, as one HDF5 file."""
    model = MSDModel(tank=EXAMPLE_TANK)
    dt = 0.004
    n = round(length_s / dt)
    recipes = random_recipes(seed, count)
    acc = np.zeros((count, n))
    s = np.zeros((count, n))
    v = np.zeros((count, n))
    n_valid = np.zeros(count, dtype=np.int32)
    for i, recipe in enumerate(recipes):
        rs, rv, ra = recipe.arrays
        k = min(ra.size, n)
        acc[i, :k], v[i, :k], s[i, :k] = ra[:k], rv[:k], rs[:k]
        s[i, k:] = rs[k - 1]
        n_valid[i] = n  # motion plus the settling tail: every sample is measured
    eta = LiquidTruth(model, truth).simulate(acc, dt)
    eta_model = model.simulate(acc, dt)
    rng = np.random.default_rng(seed)
    splits = np.where(rng.random(count) < validation_fraction, "validation", "train")
    splits[0], splits[1] = "train", "validation"
    kinds = [r.meta["campaign"]["kind"] for r in recipes]
    strings = h5py.string_dtype("utf-8")
    with h5py.File(path, "w") as f:
        f.attrs.update(schema="labd.dataset/1", dt=dt, length_s=length_s,
                       tank=EXAMPLE_TANK.model_dump_json(), fluid=model.fluid.model_dump_json(),
                       model=json.dumps({"n_modes": model.n_modes, "c1": model.c1,
                                         "n1": model.n1, "g": model.g}),
                       labd_version="test", command="tests/learning_data.py", source="synth",
                       created_utc=datetime.now(UTC).isoformat())
        options = {"chunks": (min(64, count), n), "compression": "gzip",
                   "compression_opts": 4, "shuffle": True}
        for name, values in (("acc", acc), ("eta", eta), ("eta_model", eta_model),
                             ("s_cmd", s), ("v_cmd", v), ("s_fb", s)):
            f.create_dataset(name, data=values.astype(np.float32), **options)
        f.create_dataset("mask", data=np.ones((count, n), dtype=bool), **options)
        trials = f.create_group("trials")
        columns = {
            "name": [r.name for r in recipes], "recipe_hash": ["0" * 64] * count,
            "kind": kinds, "family": ["industrial"] * count, "source": ["synth"] * count,
            "source_sha256": [""] * count, "campaign": ["test"] * count, "split": list(splits),
        }
        for name, values in columns.items():
            trials.create_dataset(name, data=values, dtype=strings)
        trials.create_dataset("n_valid", data=n_valid)
        for name in ("frame_drops", "vision_refusals", "faults"):
            trials.create_dataset(name, data=np.zeros(count, dtype=np.int32))
    return path
