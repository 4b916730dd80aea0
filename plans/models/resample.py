"""The coarse time grid the learned models' networks run on, and back (seed §2.3: the first mode
is 3 Hz, so 20 ms still gives about 16 samples a period).

Generic over the array namespace `xp` (numpy in labd, torch in training), so both compute the same.
Coarse sample i is the mean of fine samples i·q … i·q+q−1 and stands for their centre time.
"""

from __future__ import annotations

from typing import Any

import numpy as np

Array = Any


def coarse_length(n_fine: int, factor: int) -> int:
    """Coarse samples covering `n_fine` fine ones (the last block zero-padded)."""
    return -(-n_fine // factor)


def decimate(x: Array, factor: int, xp: Any) -> Array:
    """Block means of `factor` samples along the last axis of `x` (B, T); the tail is padded with
    zeros, i.e. the flask at rest."""
    if factor == 1:
        return x
    n = x.shape[-1]
    pad = coarse_length(n, factor) * factor - n
    if pad:
        x = xp.concatenate([x, 0.0 * x[..., :pad]], axis=-1)
    return x.reshape(x.shape[0], -1, factor).mean(axis=-1)


def upsample(x: Array, factor: int, n_fine: int, xp: Any) -> Array:
    """Coarse series `x` (B, Tc) back to `n_fine` samples, linear between block centres and held
    beyond the first and last."""
    if factor == 1:
        return x[..., :n_fine]
    n_coarse = x.shape[-1]
    position = np.clip((np.arange(n_fine) - (factor - 1) / 2) / factor, 0.0, n_coarse - 1)
    low = np.floor(position).astype(np.int64)
    high = np.minimum(low + 1, n_coarse - 1)
    weight = xp.asarray(position - low, device=x.device)
    low, high = xp.asarray(low, device=x.device), xp.asarray(high, device=x.device)
    return x[..., low] * (1.0 - weight) + x[..., high] * weight
