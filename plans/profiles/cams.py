"""Closed-form cam laws, rest to rest over a distance in a duration: cycloidal, harmonic and the
3-4-5 and 4-5-6-7 polynomials. τ = t/T is normalised time."""

from __future__ import annotations

import math
from collections.abc import Callable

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

Law = Callable[[FloatArray], FloatArray]
"""Normalised acceleration a·T²/D as a function of τ."""


def _cam(generator: str, law: Law, distance: float, duration: float, limits: Limits,
         name: str | None, settle_s: float) -> Recipe:
    check_distance(distance, limits)
    n = sample_count(duration, limits.dt)
    tau = np.arange(n + 1) / n
    a = law(tau) * distance / duration**2
    return finish(name or f"{generator}-{round(duration * 1e3)}ms", a, generator=generator,
                  params={"distance": distance, "duration": duration}, limits=limits,
                  settle_s=settle_s)


def cycloidal(distance: float, duration: float, *, limits: Limits = DEFAULT_LIMITS,
              name: str | None = None, settle_s: float = 1.0) -> Recipe:
    """s = D(τ − sin(2πτ)/2π): a = 2πD/T²·sin 2πτ, zero at both ends."""
    return _cam("cycloidal", lambda tau: 2 * np.pi * np.sin(2 * np.pi * tau), distance,
                duration, limits, name, settle_s)


def poly345(distance: float, duration: float, *, limits: Limits = DEFAULT_LIMITS,
            name: str | None = None, settle_s: float = 1.0) -> Recipe:
    """s = D(10τ³ − 15τ⁴ + 6τ⁵): v and a zero at both ends, finite jerk 60D/T³ there."""
    return _cam("poly345", lambda tau: 60 * tau - 180 * tau**2 + 120 * tau**3, distance,
                duration, limits, name, settle_s)


def poly4567(distance: float, duration: float, *, limits: Limits = DEFAULT_LIMITS,
             name: str | None = None, settle_s: float = 1.0) -> Recipe:
    """s = D(35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷): v, a and jerk zero at both ends."""
    return _cam("poly4567",
                lambda tau: 420 * tau**2 - 1680 * tau**3 + 2100 * tau**4 - 840 * tau**5,
                distance, duration, limits, name, settle_s)


def harmonic(distance: float, duration: float, *, jerk: float | None = None,
             limits: Limits = DEFAULT_LIMITS, name: str | None = None,
             settle_s: float = 1.0) -> Recipe:
    """Simple harmonic motion, s = D(1 − cos πτ)/2, whose acceleration would jump to ±Dπ²/2T² at
    the ends; there it is blended in and out linearly at `jerk` (m/s³, default j_max), as the
    trapezoid's corners are, so the recipe starts and ends at rest."""
    check_distance(distance, limits)
    n = sample_count(duration, limits.dt)
    j = limits.j_max if jerk is None else jerk
    if not (math.isfinite(j) and j > 0):
        raise ValueError(f"jerk must be positive and finite (m/s³), got {jerk!r}")
    dt = limits.dt
    t = sample_times(n, dt)
    edge = abs(distance) * math.pi**2 / (2 * duration**2)

    def blended(t_blend: float) -> FloatArray:
        window = np.clip(np.minimum(t, duration - t) / t_blend, 0.0, 1.0)
        return close(np.sign(distance) * edge * window * np.cos(np.pi * t / duration), dt,
                     distance)

    # The closure rescales the amplitude a little, so lengthen the blend until the jerk fits.
    t_blend = max(edge / j, dt)
    a = blended(t_blend)
    while (peak_jerk := max_jerk(a, dt)) > j:
        t_blend *= peak_jerk / j * (1 + 1e-6)
        if t_blend >= duration / 2:
            raise ValueError(f"harmonic: {duration:g} s is too short to blend the ends at "
                             f"jerk {j:g} m/s³")
        a = blended(t_blend)
    return finish(name or f"harmonic-{round(duration * 1e3)}ms", a, generator="harmonic",
                  params={"distance": distance, "duration": duration, "jerk": j},
                  limits=limits, settle_s=settle_s, resolved={"blend_time": t_blend},
                  closed=True)
