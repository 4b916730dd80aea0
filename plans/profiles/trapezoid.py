"""Trapezoidal velocity with jerk-limited corners, and the time-optimal jerk-limited S-curve.

Both are the same shape: an acceleration pulse (ramp up at jerk J, hold the peak A, ramp down)
while speeding up, a cruise, and the mirrored pulse while slowing down. The trapezoid is set by
its duration and acceleration fraction (the share of the duration spent accelerating, and again
decelerating); the S-curve is the fastest such motion under v, a and jerk limits.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from plans.profiles.grid import (
    FloatArray,
    check_distance,
    end_position,
    finish,
    sample_count,
    sample_times,
)
from plans.recipe import DEFAULT_LIMITS, Limits, Recipe, integrate


def double_pulse(t: FloatArray, duration: float, t_acc: float, t_ramp: float,
                 peak: float) -> FloatArray:
    """a(t) (m/s²): a pulse of `peak` over [0, t_acc] with linear ramps of `t_ramp` s, and its
    negative over [duration − t_acc, duration]. Antisymmetric about mid-time."""
    def pulse(u: FloatArray) -> FloatArray:
        level = np.clip(np.minimum(u, t_acc - u) / t_ramp, 0.0, 1.0)
        return np.where((u > 0) & (u < t_acc), peak * level, 0.0)
    return pulse(t) - pulse(t - (duration - t_acc))


def _signed(distance: float) -> tuple[float, float]:
    return math.copysign(1.0, distance), abs(distance)


def trapezoid(distance: float, duration: float, accel_fraction: float | None = None, *,
              jerk: float | None = None, step: bool = False, limits: Limits = DEFAULT_LIMITS,
              name: str | None = None, settle_s: float = 1.0) -> Recipe:
    """Trapezoidal velocity over `distance` (m) in `duration` (s).

    `accel_fraction` (0 < f ≤ 0.5) is the share of the duration spent accelerating; the peak
    acceleration follows. Without it the profile is set by the limits: the peak acceleration is
    `limits.a_max` and the fraction follows. Corners are ramps at `jerk` (m/s³, default
    `limits.j_max`); `step=True` makes them strict steps (one-sample ramps, the sharpest a
    sampled profile has), which only a raised `limits.j_max` lets through.
    """
    check_distance(distance, limits)
    n = sample_count(duration, limits.dt)
    j = limits.j_max if jerk is None else jerk
    if not (math.isfinite(j) and j > 0):
        raise ValueError(f"jerk must be positive and finite (m/s³; step=True for steps), "
                         f"got {jerk!r}")
    sign, d = _signed(distance)
    t = sample_times(n, limits.dt)

    def ramp(peak: float) -> float:
        # A step on the grid is the one-sample ramp: the sharpest a sampled profile can be.
        return limits.dt if step else peak / j

    def profile(t_acc: float, peak: float) -> FloatArray:
        return double_pulse(t, duration, t_acc, ramp(peak), peak)

    if accel_fraction is None:
        peak = limits.a_max
        t_acc = _fraction_for_peak(d, duration, peak, ramp(peak), lambda ta: end_position(
            profile(ta, peak), limits.dt))
        mode = "limits"
    else:
        if not (0 < accel_fraction <= 0.5):
            raise ValueError(f"accel_fraction must be in (0, 0.5], got {accel_fraction!r}")
        t_acc = accel_fraction * duration
        peak = _peak_for_fraction(d, duration, t_acc, math.inf if step else j,
                                  lambda p: end_position(profile(t_acc, p), limits.dt))
        mode = "fraction"
    params = {"distance": distance, "duration": duration, "accel_fraction": t_acc / duration,
              "jerk": None if step else j, "step": step}
    a = sign * profile(t_acc, peak)
    resolved = {"mode": mode, "peak_accel": float(np.max(np.abs(a))), "ramp_time": ramp(peak),
                "peak_velocity": float(np.max(np.abs(integrate(a, limits.dt)[1])))}
    return finish(name or f"trapezoid-{round(duration * 1e3)}ms", a, generator="trapezoid",
                  params=params, limits=limits, settle_s=settle_s, resolved=resolved)


Reach = Callable[[float], float]
"""The distance (m) a sampled profile covers, as a function of its one free parameter."""


def _peak_for_fraction(d: float, duration: float, t_acc: float, j: float,
                       reach: Reach) -> float:
    """Peak acceleration (m/s²) whose sampled profile covers `d`; `reach(peak)` is its distance.

    Continuous: d = A·(t_acc − A/j)·(duration − t_acc), which needs t_acc² ≥ 4·v/j. With steps
    (j = ∞) the ramps are one sample whatever the peak, so the distance is linear in it.
    """
    v = d / (duration - t_acc)
    if math.isinf(j):
        return v / t_acc * d / reach(v / t_acc)
    top = j * t_acc / 2  # beyond this peak the ramps meet: a triangle no higher than this
    if t_acc**2 < 4 * v / j:
        raise ValueError(f"an acceleration phase of {t_acc:.4f} s cannot reach {v:.4g} m/s at "
                         f"jerk {j:g} m/s³; raise accel_fraction or jerk")
    # Near `top` the sampled distance need not grow with the peak, so bracket the root just
    # above the continuous solution rather than at `top`.
    continuous = j / 2 * (t_acc - math.sqrt(t_acc**2 - 4 * v / j))
    for upper in (*(min(top, continuous * k) for k in (1.01, 1.05, 1.2)), top):
        gap = reach(upper) - d
        if gap >= -1e-12 * d:
            break
    else:
        raise ValueError(f"an acceleration phase of {t_acc:.4f} s cannot reach {v:.4g} m/s at "
                         f"jerk {j:g} m/s³ once sampled; raise accel_fraction "
                         f"or jerk")
    if gap <= 0:
        # No sample falls on the plateau, so the sampled profile no longer depends on the peak:
        # this one covers the distance to rounding, and the closure removes the rest.
        return upper
    # A zero peak covers nothing (and would make zero-length ramps), so it is the bracket's end.
    from scipy.optimize import brentq  # here, not at the top: see splines.spline
    return brentq(lambda p: (reach(p) if p > 0 else 0.0) - d, 0.0, upper, xtol=1e-15,
                  rtol=1e-15)


def _fraction_for_peak(d: float, duration: float, peak: float, t_ramp: float,
                       reach: Reach) -> float:
    """Acceleration-phase length (s) at which a trapezoid of `peak` with ramps of `t_ramp` s
    covers `d` (at most half the duration); `reach(t_acc)` is the sampled profile's distance."""
    top = (duration + t_ramp) / 2  # the longest useful phase: the cruise vanishes
    if peak * (top - t_ramp) * (duration - top) < d:
        raise ValueError(f"{d:g} m in {duration:g} s needs more than a_max = {peak:g} m/s² "
                         f"with {t_ramp:g} s ramps")
    top = min(top, duration / 2)
    low = 2 * t_ramp  # shorter, the ramps would meet below the peak
    if reach(low) > d:
        raise ValueError(f"{d:g} m in {duration:g} s is too short to reach a_max = {peak:g} "
                         f"m/s² with {t_ramp:g} s ramps; give an accel_fraction instead")
    from scipy.optimize import brentq  # here, not at the top: see splines.spline
    return brentq(lambda ta: reach(ta) - d, low, top, xtol=1e-15, rtol=1e-15)


def scurve_phases(distance: float, v_max: float, a_max: float,
                  j_max: float) -> tuple[float, float, float]:
    """Time-optimal rest-to-rest phases under |v|, |a|, |jerk| limits, continuous time.

    Returns (ramp τ_j, hold τ_a, cruise τ_v) in s; the motion lasts 4τ_j + 2τ_a + τ_v.
    Each limit is reached only if the distance allows it: first the jerk ramps shrink when
    a_max cannot be reached before v_max, then v_max drops when the distance is too short.
    """
    d = abs(distance)
    t_j = a_max / j_max
    if v_max * j_max < a_max**2:  # v_max comes before a_max: no hold
        t_j, t_a = math.sqrt(v_max / j_max), 0.0
    else:
        t_a = v_max / a_max - t_j
    v_peak = j_max * t_j * (t_j + t_a)
    d_ramps = v_peak * (2 * t_j + t_a)
    if d_ramps <= d:
        return t_j, t_a, (d - d_ramps) / v_peak
    # v_max is out of reach: d = A(τ_j+τ_a)(2τ_j+τ_a) with A = a_max, or without a hold.
    t_j = a_max / j_max
    t_a = (-3 * t_j + math.sqrt(t_j**2 + 4 * d / a_max)) / 2
    if t_a >= 0:
        return t_j, t_a, 0.0
    return (d / (2 * j_max)) ** (1 / 3), 0.0, 0.0


def scurve(distance: float, duration: float | None = None, *, v_max: float | None = None,
           a_max: float | None = None, j_max: float | None = None,
           limits: Limits = DEFAULT_LIMITS, name: str | None = None,
           settle_s: float = 1.0) -> Recipe:
    """The time-optimal jerk-limited S-curve over `distance` (m) for the design limits (default:
    `limits`), on the grid: the fewest samples whose profile stays within them.

    With `duration` (s) the time-optimal shape is stretched or compressed uniformly to it
    (peaks scale as 1/λ for v, 1/λ² for a, 1/λ³ for jerk); a compressed one breaks the design
    limits by construction, which validation reports unless `limits` allow it.
    """
    check_distance(distance, limits)
    v_lim = limits.v_max if v_max is None else v_max
    a_lim = limits.a_max if a_max is None else a_max
    j_lim = limits.j_max if j_max is None else j_max
    for label, value in (("v_max", v_lim), ("a_max", a_lim), ("j_max", j_lim)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{label} must be positive and finite, got {value!r}")
    sign, d = _signed(distance)
    t_j, t_a, t_v = scurve_phases(d, v_lim, a_lim, j_lim)
    optimal = 4 * t_j + 2 * t_a + t_v
    dt = limits.dt
    peak = j_lim * t_j

    def profile(n: int) -> FloatArray:
        stretch = n * dt / optimal
        a = double_pulse(sample_times(n, dt), n * dt, (2 * t_j + t_a) * stretch, t_j * stretch,
                         peak / stretch**2)
        reach = end_position(a, dt)
        if not reach > 0:
            raise ValueError(f"a duration of {n * dt:g} s is too short to sample the S-curve "
                             f"on the {dt:g} s grid")
        return a * d / reach

    if duration is None:
        # Sampling moves the distance by O(dt²); if closing it back needs more than the slack
        # the grid's rounding-up leaves, one more sample gives it.
        n = max(2, math.ceil(optimal / dt - 1e-9))
        while not _within(profile(n), dt, v_lim, a_lim, j_lim):
            n += 1
    else:
        n = sample_count(duration, dt)
    params = {"distance": distance, "duration": None if duration is None else n * dt,
              "v_max": v_lim, "a_max": a_lim, "j_max": j_lim}
    resolved = {"optimal_duration": optimal, "ramp_time": t_j, "hold_time": t_a,
                "cruise_time": t_v, "duration": n * dt}
    return finish(name or f"scurve-{round(n * dt * 1e3)}ms", sign * profile(n),
                  generator="scurve", params=params, limits=limits, settle_s=settle_s,
                  resolved=resolved)


def _within(a: FloatArray, dt: float, v_lim: float, a_lim: float, j_lim: float) -> bool:
    _, v = integrate(a, dt)
    slack = 1 + 1e-10
    return bool(np.max(np.abs(a)) <= a_lim * slack
                and np.max(np.abs(np.diff(a))) / dt <= j_lim * slack
                and np.max(np.abs(v)) <= v_lim * slack)
