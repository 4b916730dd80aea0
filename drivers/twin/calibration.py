"""How far the analytic model is from the twin's liquid truth, in the seed's Table 1 terms.

The seed validated its MSD model on a mixed set of motions (splines, harmonic, cycloidal and
impulsive, optimised ones) cut to 6 s windows, and found MAE 1.0 mm, RMSE 1.4 mm, max error
4.2 mm and a P2P ratio of +6.1 % (means over trials). `table1` computes the same means for the
analytic model against `LiquidTruth` on a seeded mixed set, so the truth's defaults can be shown
to land in that range. It also runs on the planning module's random campaign recipes, which are
gentler (smaller mean |η|); the errors then shrink in proportion:

    python -m drivers.twin.calibration [n_profiles]
"""

from __future__ import annotations

import sys

import numpy as np
from numpy.typing import NDArray

from drivers.twin.liquid import LiquidTruth
from plans.metrics import compare
from plans.models import EXAMPLE_TANK, MSDModel
from plans.profiles.randomized import random_recipes

FloatArray = NDArray[np.float64]

A_MAX = 3.0
"""The seed's acceleration bound (m/s²)."""

WINDOW_S = 6.0
"""Length of each validation window (s), as the seed's dataset."""


def _cycloidal(t: FloatArray, distance: float, duration: float) -> FloatArray:
    u = np.clip(t / duration, 0.0, 1.0)
    return np.where(t <= duration, 2 * np.pi * distance / duration**2 * np.sin(2 * np.pi * u), 0.0)


def _harmonic(t: FloatArray, distance: float, duration: float) -> FloatArray:
    # s = D/2·(1 − cos(πt/T)) with its acceleration's end steps smoothed by a sin² ramp
    base = 0.5 * distance * (np.pi / duration) ** 2 * np.cos(np.pi * t / duration)
    return np.where(t <= duration, base * np.sin(np.pi * np.clip(t / duration, 0, 1)) ** 0.5, 0.0)


def _random_spline(t: FloatArray, rng: np.random.Generator, duration: float) -> FloatArray:
    # A sine series vanishes at both ends; choosing c_1 so that ∫a = 0 brings the flask to rest.
    k = np.arange(1, 9)
    c = rng.normal(size=k.size) / k**0.7
    odd = k % 2 == 1
    c[0] = -np.sum(c[odd][1:] / k[odd][1:])
    u = np.clip(t / duration, 0.0, 1.0)
    a = np.sin(np.pi * np.outer(u, k)) @ c
    return np.where(t <= duration, a, 0.0)


def _bang_bang(t: FloatArray, distance: float, duration: float) -> FloatArray:
    # An impulsive, optimised-looking profile: short smooth pulses of opposite sign.
    width = 0.18 * duration
    pulse = lambda centre: np.where(  # noqa: E731 - a one-line shape
        np.abs(t - centre) < width / 2, np.cos(np.pi * (t - centre) / width) ** 2, 0.0)
    shape = pulse(width / 2) - pulse(duration - width / 2)
    area = np.trapezoid(np.cumsum(shape) * (t[1] - t[0]), t)
    return shape * distance / area


def mixed_profiles(n: int, *, dt: float = 0.004, seed: int = 7) -> FloatArray:
    """`n` seeded rest-to-rest accelerations (m/s², shape (n, samples)) on 6 s windows: a mix of
    cycloidal, harmonic, spline and impulsive motions of 0.6–1.8 s, |a| ≤ 3 m/s²."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(WINDOW_S / dt)) * dt
    out = np.empty((n, t.size))
    for i in range(n):
        kind = i % 4
        duration = rng.uniform(0.6, 1.8)
        distance = rng.uniform(0.1, 0.6) * rng.choice([-1.0, 1.0])
        if kind == 0:
            a = _cycloidal(t, distance, duration)
        elif kind == 1:
            a = _harmonic(t, distance, duration)
        elif kind == 2:
            a = _random_spline(t, rng, duration)
        else:
            a = _bang_bang(t, distance, duration)
        peak = np.max(np.abs(a))
        limit = A_MAX if kind != 2 else rng.uniform(1.0, A_MAX)
        out[i] = a * min(1.0, limit / peak) if kind != 2 else a * limit / peak
    return out


def campaign_profiles(n: int, *, seed: int = 3) -> FloatArray:
    """`n` accelerations (m/s², shape (n, samples), dt 4 ms) from the planning module's random
    campaign generator (`plans.profiles.randomized`), cut or padded to 6 s windows."""
    recipes = random_recipes(seed, n)
    samples = round(WINDOW_S / recipes[0].dt)
    out = np.zeros((n, samples))
    for row, recipe in zip(out, recipes, strict=True):
        acc = recipe.arrays[2][:samples]
        row[: acc.size] = acc
    return out


def table1(truth: LiquidTruth, model: MSDModel, acc: FloatArray,
           dt: float) -> dict[str, tuple[float, float]]:
    """Mean and standard deviation over the rows of `acc` of the model's MAE, RMSE, max error (mm)
    and P2P ratio (%) against `truth`, and of the truth's mean |η| (mm)."""
    measured = truth.simulate(acc, dt)
    predicted = model.simulate(acc, dt)
    metrics = compare(measured, predicted)
    per_trial = {
        "mae_mm": 1e3 * np.asarray(metrics["mae"]),
        "rmse_mm": 1e3 * np.asarray(metrics["rmse"]),
        "max_error_mm": 1e3 * np.asarray(metrics["max_error"]),
        "p2p_percent": np.asarray(metrics["p2p_ratio"]),
        "eta_mean_mm": 1e3 * np.mean(np.abs(measured), axis=-1),
    }
    return {key: (float(np.mean(v)), float(np.std(v))) for key, v in per_trial.items()}


SEED_TABLE1 = {"mae_mm": (1.0, 1.5), "rmse_mm": (1.4, 1.8), "max_error_mm": (4.2, 4.2),
               "p2p_percent": (6.1, 10.1), "eta_mean_mm": (2.19, float("nan"))}
"""Seed Table 1 (mean, std over trials) and the dataset's mean |η| (§4.1)."""


def _print_table(title: str, figures: dict[str, tuple[float, float]]) -> None:
    print(title)
    for key, (mean, std) in figures.items():
        seed_mean, seed_std = SEED_TABLE1[key]
        print(f"  {key:14s} {mean:6.2f} ± {std:5.2f}   seed {seed_mean:5.2f} ± {seed_std:4.1f}")
    ratio = figures["mae_mm"][0] / figures["eta_mean_mm"][0]
    print(f"  MAE / mean |η| {ratio:6.2f}           seed {1.0 / 2.19:5.2f}")


def main(argv: list[str]) -> int:
    n = int(argv[0]) if argv else 64
    model = MSDModel(tank=EXAMPLE_TANK)
    truth = LiquidTruth(model)
    _print_table(f"analytic model vs twin truth, {n} mixed profiles of 0.6–1.8 s: mean ± std "
                 "(seed Table 1 beside)", table1(truth, model, mixed_profiles(n), 0.004))
    _print_table(f"the same on {n} recipes of plans.profiles.randomized (0.6–3 s, gentler)",
                 table1(truth, model, campaign_profiles(n), 0.004))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
