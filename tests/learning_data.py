"""Small datasets for the learning tests, made as a user makes them: `labd dataset synth`.

The default twin, and a linear twin (no hardening, symmetric crests) whose departures from the
analytic model (damping × 0.55, gain × 0.93, a 30 ms delay) the tuning model can express exactly.
"""

from __future__ import annotations

from pathlib import Path

from drivers.twin.liquid import LiquidTruthConfig
from labd.cli import main

LINEAR_TWIN = LiquidTruthConfig(hardening=0.0, crest_asymmetry=0.0)


def synth_dataset(folder: Path, *, count: int = 24, seed: int = 3, length_s: float = 4.0,
                  linear: bool = False) -> Path:
    """`count` trials of the seed's mix, half the optimised ones for validation."""
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / ("linear.h5" if linear else "twin.h5")
    options = []
    if linear:
        config = folder / "linear-twin.toml"
        config.write_text(f"[twin]\nhardening = {LINEAR_TWIN.hardening}\n"
                          f"crest_asymmetry = {LINEAR_TWIN.crest_asymmetry}\n")
        options = ["--config", str(config)]
    assert main([*options, "dataset", "synth", "--mix", "seed", "--count", str(count),
                 "--seed", str(seed), "--length", str(length_s), "--validation-fraction", "0.5",
                 "-o", str(out)]) == 0
    return out
