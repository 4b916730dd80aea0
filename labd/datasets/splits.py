"""Deterministic train/validation splits, decided by each trial's recipe hash alone.

A trial goes to validation when it is optimised (`family == "optimised"`) and the first 64 bits
of its recipe hash, read as a fraction of 2⁶⁴, fall below `validation_fraction`. So the same
recipe lands in the same split in every file built with the same fraction, repeats of a recipe
never straddle the split, and validation holds only optimised trajectories that training never
saw (seed §4.2).
"""

from __future__ import annotations

import hashlib
from typing import Final

from labd.datasets.format import Split
from plans.recipe import Recipe

VALIDATION_FRACTION: Final = 0.26
"""Share of optimised trials kept for validation: with the seed mix (40 % optimised), about
1,000 of a 9,822-trial set, as in the seed."""


def recipe_hash(recipe: Recipe) -> str:
    """Hex sha256 of the canonical recipe JSON (`Recipe.to_json`), as the journal stores it."""
    return hashlib.sha256(recipe.to_json().encode()).hexdigest()


def split_for(recipe_sha256: str, family: str,
              validation_fraction: float = VALIDATION_FRACTION) -> Split:
    """"validation" or "train" for a trial with this recipe hash and family."""
    if not 0.0 <= validation_fraction <= 1.0:
        raise ValueError(f"validation_fraction must be in [0, 1], got {validation_fraction}")
    if family != "optimised":
        return "train"
    score = int(recipe_sha256[:16], 16) / 2.0**64
    return "validation" if score < validation_fraction else "train"
