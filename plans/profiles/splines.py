"""Free-form profiles: a quintic spline through waypoints, and impulsive pulse trains.

Both are given in normalised form (fractions of the duration and of the distance), so the same
parameters describe the motion at any duration; that is what time-scaled shaping rebuilds.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np

from plans.profiles.grid import (
    FloatArray,
    check_distance,
    close,
    finish,
    max_jerk,
    sample_count,
    sample_times,
)
from plans.recipe import DEFAULT_LIMITS, Limits, Recipe

_REST = [(1, 0.0), (2, 0.0)]  # v = a = 0 at an end of the spline


def spline(distance: float, duration: float, waypoints: Sequence[Sequence[float]] = (), *,
           limits: Limits = DEFAULT_LIMITS, name: str | None = None,
           settle_s: float = 1.0) -> Recipe:
    """A quintic spline (scipy) from rest at 0 to rest at `distance` (m) through `waypoints`,
    each (τ, σ): at time τ·duration the position is σ·distance (0 < τ < 1, increasing).

    Velocity and acceleration are zero at both ends. The sampled profile is closed to the exact
    distance, which moves the waypoints by O(dt²) only.
    """
    check_distance(distance, limits)
    n = sample_count(duration, limits.dt)
    points = [(float(tau), float(sigma)) for tau, sigma in waypoints]
    taus = [0.0] + [tau for tau, _ in points] + [1.0]
    if any(b <= a for a, b in itertools.pairwise(taus)):
        raise ValueError(f"waypoint times τ must increase strictly inside (0, 1), got {taus}")
    if not all(math.isfinite(sigma) for _, sigma in points):
        raise ValueError("waypoint positions σ must be finite")
    sigmas = [0.0] + [sigma for _, sigma in points] + [1.0]
    # Imported here: scipy.interpolate takes a third of a second to import, and every labd
    # command imports this module (through plans.profiles) without needing it.
    from scipy.interpolate import make_interp_spline

    curve = make_interp_spline(np.asarray(taus) * duration, np.asarray(sigmas) * distance,
                               k=5, bc_type=(_REST, _REST))
    a = curve.derivative(2)(sample_times(n, limits.dt))
    a[[0, -1]] = 0.0
    return finish(name or f"spline-{round(duration * 1e3)}ms", a, generator="spline",
                  params={"distance": distance, "duration": duration,
                          "waypoints": [list(p) for p in points]},
                  limits=limits, settle_s=settle_s)


def impulsive(distance: float, duration: float, levels: Sequence[float],
              widths: Sequence[float] | None = None, *, jerk: float | None = None,
              limits: Limits = DEFAULT_LIMITS, name: str | None = None,
              settle_s: float = 1.0) -> Recipe:
    """A train of acceleration plateaus, like the bang-bang and high-frequency content of
    optimised profiles: relative `levels` held for `widths` (shares of the duration, default
    equal), joined by ramps at `jerk` (m/s³, default j_max). The amplitude, and a small sin²
    term, follow from the distance and rest at the end; the ramps lengthen until they fit.
    """
    check_distance(distance, limits)
    n = sample_count(duration, limits.dt)
    dt = limits.dt
    lv = np.asarray(levels, dtype=float)
    w = np.full(lv.size, 1.0 / max(lv.size, 1)) if widths is None else np.asarray(widths, float)
    if lv.size == 0 or w.shape != lv.shape or not np.all(np.isfinite(lv)):
        raise ValueError("impulsive needs finite levels and one width per level")
    if np.any(w <= 0) or abs(w.sum() - 1) > 1e-9:
        raise ValueError(f"widths must be positive shares summing to 1, got {w.tolist()}")
    j = limits.j_max if jerk is None else jerk
    if not (math.isfinite(j) and j > 0):
        raise ValueError(f"jerk must be positive and finite (m/s³), got {jerk!r}")
    t = sample_times(n, dt)
    bounds = np.concatenate([[0.0], np.cumsum(w)]) * duration

    def build(ramp: float) -> FloatArray:
        # Knots: each boundary's ramp is centred on it, the outer ones sit inside the motion.
        knots_t = [0.0, ramp]
        knots_a = [0.0, lv[0]]
        for i, b in enumerate(bounds[1:-1]):
            knots_t += [b - ramp / 2, b + ramp / 2]
            knots_a += [lv[i], lv[i + 1]]
        knots_t += [duration - ramp, duration]
        knots_a += [lv[-1], 0.0]
        return close(np.interp(t, knots_t, knots_a), dt, distance)

    ramp = 2 * dt
    a = build(ramp)
    while (peak_jerk := max_jerk(a, dt)) > j:
        ramp *= peak_jerk / j * (1 + 1e-6)
        if ramp >= float(np.min(w)) * duration / 2:
            raise ValueError(f"impulsive: plateaus too short for ramps at jerk {j:g} m/s³")
        a = build(ramp)
    return finish(name or f"impulsive-{round(duration * 1e3)}ms", a, generator="impulsive",
                  params={"distance": distance, "duration": duration,
                          "levels": lv.tolist(), "widths": w.tolist(), "jerk": j},
                  limits=limits, settle_s=settle_s, resolved={"ramp_time": ramp}, closed=True)
