"""Shared machinery of the profile generators: the time grid, closure and the final `Recipe`.

A generator defines an acceleration a(t) (m/s²), samples it on the controller grid and lets
`finish` integrate it exactly (first-order hold, `plans.recipe.integrate`). Sampling moves the
distance slightly off target (by O(dt²)), so `finish` closes the profile: it scales a, and for
profiles that are not antisymmetric about mid-time adds a small sin² bump, so that the motion
ends at rest at exactly the requested distance.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from pydantic import JsonValue

from plans.recipe import Limits, Recipe, integrate

FloatArray = NDArray[np.float64]


def sample_count(duration: float, dt: float) -> int:
    """Intervals in a `duration` (s) on the `dt` grid; the duration must be a whole number."""
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be positive and finite (s), got {duration!r}")
    n = round(duration / dt)
    if n < 2 or abs(n * dt - duration) > 1e-9 * max(1.0, duration):
        raise ValueError(f"duration = {duration!r} s must be a whole number (≥ 2) of controller "
                         f"cycles dt = {dt:g} s")
    return n


MIN_DISTANCE = 1e-6
"""Shortest move a generator makes (m): below a micrometre the arm cannot tell."""


def check_distance(distance: float, limits: Limits) -> None:
    if not (math.isfinite(distance) and abs(distance) >= MIN_DISTANCE):
        raise ValueError(f"distance must be a finite length of at least {MIN_DISTANCE:g} m "
                         f"either way, got {distance!r}")
    if abs(distance) > limits.workspace_length:
        raise ValueError(f"distance = {distance:g} m exceeds workspace_length = "
                         f"{limits.workspace_length:g} m")


def sample_times(n: int, dt: float) -> FloatArray:
    """t_k = k·dt for k = 0 … n (s)."""
    return np.arange(n + 1) * dt


def end_position(a: FloatArray, dt: float) -> float:
    """Where an acceleration series from rest ends (m), under first-order hold."""
    return float(integrate(a, dt)[0][-1])


def close(a: FloatArray, dt: float, distance: float) -> FloatArray:
    """`a` adjusted to end at rest (v = 0) at exactly `distance`: c·a + β·sin²(πt/T).

    Both conditions are linear in (c, β); for a profile antisymmetric about mid-time β is 0
    to rounding and c is within O(dt²) of 1.
    """
    n = a.size - 1
    bump = np.sin(np.pi * np.arange(n + 1) / n) ** 2
    s_a, v_a = (x[-1] for x in integrate(a, dt))
    s_b, v_b = (x[-1] for x in integrate(bump, dt))
    system = np.array([[v_a, v_b], [s_a, s_b]])
    if not abs(np.linalg.det(system)) > 1e-12 * np.abs(system).max() ** 2:
        raise ValueError(f"a duration of {n * dt:g} s is too short to sample this profile on "
                         f"the {dt:g} s grid")
    c, beta = np.linalg.solve(system, [0.0, distance])
    out = c * a + beta * bump
    out[[0, -1]] = 0.0  # exact rest; both terms vanish there up to rounding anyway
    return out


def finish(name: str, a: FloatArray, *, generator: str, params: dict[str, JsonValue],
           limits: Limits, settle_s: float, resolved: dict[str, JsonValue] | None = None,
           closed: bool = False) -> Recipe:
    """Close (unless `closed`), integrate and validate; meta records generator and params."""
    distance = float(params["distance"])  # type: ignore[arg-type]
    acc = a if closed else close(a, limits.dt, distance)
    s, v = integrate(acc, limits.dt)
    s[-1] = distance  # the closure's rounding error (≈1e-16 m) must not show in the endpoint
    v[-1] = 0.0
    meta: dict[str, JsonValue] = {"generator": generator, "params": params}
    if resolved:
        meta["resolved"] = resolved
    return Recipe.from_arrays(name, s, v, acc, dt=limits.dt, settle_s=settle_s, meta=meta,
                              limits=limits)


def max_jerk(a: FloatArray, dt: float) -> float:
    """Largest |Δa|/dt between samples (m/s³)."""
    return float(np.max(np.abs(np.diff(a)))) / dt
