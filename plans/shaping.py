"""Input shaping: impulse sequences that cancel the residual sloshing of lightly damped modes.

A `Shaper` is a train of impulses, amplitudes A_i summing to 1 at times t_i (t_0 = 0). Convolving
a rest-to-rest motion with it leaves the distance unchanged, lengthens the motion by the shaper's
`delay` (the last t_i), and cancels the vibration of the mode it was designed for (seed §3.1).

Frequencies are the undamped natural frequency ω (rad/s), as `MSDModel.omega` gives them, and the
damping ratio ζ; the damped frequency is ω_d = ω√(1−ζ²). Times are in seconds.

The shapers: ZV (seed Eq. 13), ZVD, MZV, EI and two-hump EI (Singhose's extra-insensitive shapers,
solved exactly for the damping ratio rather than from curve fits), and `convolve` for several modes.
On the controller grid every impulse is rounded to n_i = round(t_i/dt) samples, as the seed does.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import JsonValue

from plans.profiles import rebuild
from plans.recipe import DEFAULT_LIMITS, Limits, Recipe

FloatArray = NDArray[np.float64]

DEFAULT_VTOL = 0.05
"""Residual-vibration tolerance of the EI shapers: 5 %, Singhose's usual choice."""


@dataclass(frozen=True)
class Shaper:
    """Impulse amplitudes (dimensionless, sum 1) at `times` (s, the first is 0, increasing).

    `name` says what it is ("zv"; "zv*4" for one per mode of four, "zv+zvd" for a mix) and
    `modes` the (ω rad/s, ζ) pairs it was designed for; both are provenance for recipe meta.
    """

    amplitudes: tuple[float, ...]
    times: tuple[float, ...]
    name: str = "custom"
    modes: tuple[tuple[float, float], ...] = field(default=())

    def __post_init__(self) -> None:
        amplitudes = tuple(float(x) for x in self.amplitudes)
        times = tuple(float(x) for x in self.times)
        if not amplitudes or len(amplitudes) != len(times):
            raise ValueError(f"shaper needs one time per amplitude, got {len(amplitudes)} "
                             f"amplitudes and {len(times)} times")
        if not all(math.isfinite(x) for x in amplitudes + times):
            raise ValueError("shaper amplitudes and times must be finite")
        if times[0] != 0.0:
            raise ValueError(f"the first impulse must be at t = 0 s, got {times[0]}")
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise ValueError(f"impulse times must increase strictly, got {times}")
        if abs(sum(amplitudes) - 1.0) > 1e-9:
            raise ValueError(f"amplitudes must sum to 1, got {sum(amplitudes)!r}")
        object.__setattr__(self, "amplitudes", amplitudes)
        object.__setattr__(self, "times", times)

    @property
    def delay(self) -> float:
        """How much the shaper lengthens a motion (s): the last impulse time."""
        return self.times[-1]

    def on_grid(self, dt: float) -> tuple[tuple[int, ...], tuple[float, ...]]:
        """Sample offsets n_i = round(t_i/dt) and amplitudes, impulses on one sample merged."""
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive sample period in s, got {dt!r}")
        merged: dict[int, float] = {}
        for amplitude, t in zip(self.amplitudes, self.times, strict=True):
            n = round(t / dt)
            merged[n] = merged.get(n, 0.0) + amplitude
        offsets = tuple(sorted(merged))
        return offsets, tuple(merged[n] for n in offsets)

    def quantized(self, dt: float) -> Shaper:
        """The shaper as it acts on the `dt` grid (its times rounded): use it to predict V(ω)."""
        offsets, amplitudes = self.on_grid(dt)
        return Shaper(amplitudes, tuple(n * dt for n in offsets), f"{self.name}@{dt:g}s",
                      self.modes)

    def describe(self, dt: float | None = None) -> dict[str, JsonValue]:
        """JSON-ready provenance: kind, design modes, impulses and, on a grid, the offsets."""
        out: dict[str, JsonValue] = {
            "kind": self.name,
            "modes": [{"omega": w, "zeta": z} for w, z in self.modes],
            "amplitudes": list(self.amplitudes),
            "times": list(self.times),
            "delay": self.delay,
        }
        if dt is not None:
            offsets, _ = self.on_grid(dt)
            out["offsets"] = list(offsets)
            out["delay_samples"] = offsets[-1]
        return out


def _damped(omega: float, zeta: float) -> tuple[float, float]:
    """ω_d (rad/s) and K = exp(−ζπ/√(1−ζ²)), validating the mode."""
    if not (math.isfinite(omega) and omega > 0):
        raise ValueError(f"omega must be a positive natural frequency in rad/s, got {omega!r}")
    if not (math.isfinite(zeta) and 0 <= zeta < 1):
        raise ValueError(f"zeta must be a damping ratio in [0, 1), got {zeta!r}")
    root_term = math.sqrt(1 - zeta**2)
    return omega * root_term, math.exp(-zeta * math.pi / root_term)


def _normalised(weights: Sequence[float]) -> tuple[float, ...]:
    total = math.fsum(weights)
    return tuple(w / total for w in weights)


def zv(omega: float, zeta: float) -> Shaper:
    """Zero-vibration shaper, seed Eq. 13: A = (1, K)/(1+K) at t = (0, π/ω_d)."""
    omega_d, k = _damped(omega, zeta)
    return Shaper(_normalised((1.0, k)), (0.0, math.pi / omega_d), "zv", ((omega, zeta),))


def zvd(omega: float, zeta: float) -> Shaper:
    """Zero vibration and zero derivative: (1, 2K, K²)/(1+K)² at 0, π/ω_d, 2π/ω_d."""
    omega_d, k = _damped(omega, zeta)
    half = math.pi / omega_d
    return Shaper(_normalised((1.0, 2 * k, k * k)), (0.0, half, 2 * half), "zvd",
                  ((omega, zeta),))


def mzv(omega: float, zeta: float) -> Shaper:
    """Modified ZV: three impulses 3/8 of a damped period apart, shorter than ZVD (0.75 T_d).

    Phasors at 0, 3π/4 and 3π/2 cancel when the middle one weighs √2 times each outer one; the
    damping factor e^{ζω t_i} is divided out of each amplitude so they still cancel at ζ > 0.
    """
    omega_d, _ = _damped(omega, zeta)
    step = 0.75 * math.pi / omega_d
    decay = math.exp(-zeta * omega * step)
    weights = (1.0, math.sqrt(2.0) * decay, decay**2)
    return Shaper(_normalised(weights), (0.0, step, 2 * step), "mzv", ((omega, zeta),))


def residual_vibration(shaper: Shaper, omega: ArrayLike, zeta: float) -> FloatArray | float:
    """V(ω): residual vibration of a mode (ω rad/s, ζ) after the shaper, relative to one impulse.

    V = e^{−ζω t_N}·|Σ A_i e^{ζω t_i} e^{iω_d t_i}| (Singhose's percentage vibration, as a
    fraction): 1 for no shaping, 0 where the shaper cancels the mode.
    """
    w = np.asarray(omega, dtype=np.float64)
    p = _phasor(shaper.amplitudes, shaper.times, w, zeta)
    value = np.abs(p) * np.exp(-zeta * w * shaper.delay)
    return float(value) if value.ndim == 0 else value


def robustness_curve(shaper: Shaper, omega: float, zeta: float, *, span: float = 0.3,
                     points: int = 121) -> tuple[FloatArray, FloatArray]:
    """V over a frequency error of ±`span` (0.3 = ±30 %): (ω_actual/ω, V) arrays of `points`."""
    ratio = np.linspace(1 - span, 1 + span, points)
    return ratio, np.asarray(residual_vibration(shaper, ratio * omega, zeta))


def _phasor(amplitudes: Sequence[float], times: Sequence[float], w: ArrayLike,
            zeta: float) -> NDArray[np.complex128]:
    a = np.asarray(amplitudes)
    t = np.asarray(times)
    s = np.multiply.outer(np.asarray(w), t) * complex(zeta, math.sqrt(1 - zeta**2))
    return np.exp(s) @ a


def _v_and_slope(a: FloatArray, t: FloatArray, w: float, zeta: float) -> tuple[float, float]:
    """V(w) and dV/dw (per rad/s) of the impulses (a, t)."""
    c = complex(zeta, math.sqrt(1 - zeta**2))
    terms = a * np.exp(c * w * t)
    p, dp = terms.sum(), (terms * c * t).sum()
    magnitude = abs(p)
    envelope = math.exp(-zeta * w * t[-1])
    slope = (p.conjugate() * dp).real / magnitude - zeta * t[-1] * magnitude
    return envelope * magnitude, envelope * slope


def _solve_insensitive(name: str, guess: Shaper, omega: float, zeta: float, vtol: float,
                       zeros_fixed: Sequence[float], humps_fixed: Sequence[float],
                       zeros_free: Sequence[float], humps_free: Sequence[float]) -> Shaper:
    """Refine an EI-family shaper for damping: V = 0 at the zeros, V = vtol with dV/dω = 0 at the
    humps. Fixed frequencies are design points; free ones move with the solution. Unknowns are
    the amplitudes but the last (they sum to 1), the times but the first, and the free
    frequencies; there are exactly as many equations, solved by Powell's hybrid method from the
    damping-compensated closed form (exact at ζ = 0). Frequencies are scaled by ω, times by 1/ω.
    """
    n = len(guess.amplitudes)
    n_zf = len(zeros_free)
    x0 = np.concatenate([guess.amplitudes[:-1], np.asarray(guess.times[1:]) * omega,
                         np.asarray(zeros_free) / omega, np.asarray(humps_free) / omega])

    def unpack(x: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        a = np.append(x[: n - 1], 1 - x[: n - 1].sum())
        t = np.concatenate([[0.0], x[n - 1: 2 * n - 2]])
        zf = x[2 * n - 2: 2 * n - 2 + n_zf]
        hf = x[2 * n - 2 + n_zf:]
        return a, t, zf, hf

    def equations(x: FloatArray) -> FloatArray:
        a, t, zf, hf = unpack(x)
        out: list[float] = []
        for w in (*(np.asarray(zeros_fixed) / omega), *zf):
            p = _phasor(a, t, w, zeta)
            out += [p.real, p.imag]
        for w in (*(np.asarray(humps_fixed) / omega), *hf):
            value, slope = _v_and_slope(a, t, w, zeta)
            out += [value - vtol, slope]
        return np.asarray(out)

    # Imported here: scipy.optimize takes a quarter of a second to import, and every labd
    # command imports this module (through the scheduler) without designing a shaper.
    from scipy.optimize import root

    solution = root(equations, x0, method="hybr", options={"xtol": 1e-13})
    a, t, _, _ = unpack(solution.x)
    if not solution.success or np.max(np.abs(equations(solution.x))) > 1e-9 or np.any(a <= 0):
        raise ValueError(f"{name}: no shaper found for zeta = {zeta} and vtol = {vtol} "
                         f"({solution.message})")
    return Shaper(tuple(a), tuple(t / omega), name, ((omega, zeta),))


def _check_vtol(vtol: float) -> None:
    if not (math.isfinite(vtol) and 0 < vtol < 0.3):
        raise ValueError(f"vtol must be a vibration tolerance in (0, 0.3), got {vtol!r}")


def _extrema_near(shaper: Shaper, omega: float, zeta: float) -> tuple[list[float], list[float]]:
    """Local minima and maxima of V within ±60 % of ω (rad/s), as starting points for a solve."""
    w = omega * np.linspace(0.4, 1.6, 2401)
    v = np.asarray(residual_vibration(shaper, w, zeta))
    inner = slice(1, -1)
    minima = w[inner][(v[inner] < v[:-2]) & (v[inner] < v[2:])]
    maxima = w[inner][(v[inner] > v[:-2]) & (v[inner] > v[2:])]
    return list(minima), list(maxima)


def ei(omega: float, zeta: float, vtol: float = DEFAULT_VTOL) -> Shaper:
    """Extra-insensitive shaper: V(ω) = vtol at the design frequency, a local maximum between
    two zeros, so V stays under vtol over a much wider band than ZV (one damped period long).

    Undamped, A = ((1+V)/4, (1−V)/2, (1+V)/4) at 0, T/2, T; for ζ > 0 the amplitudes, times and
    zeros are solved exactly (see `_solve_insensitive`).
    """
    _check_vtol(vtol)
    omega_d, k = _damped(omega, zeta)
    half = math.pi / omega_d
    guess = Shaper(_normalised(((1 + vtol) / 4, (1 - vtol) / 2 * k, (1 + vtol) / 4 * k * k)),
                   (0.0, half, 2 * half), "ei", ((omega, zeta),))
    if zeta == 0:
        return guess
    minima, _ = _extrema_near(guess, omega, zeta)
    lower = max(w for w in minima if w < omega)
    upper = min(w for w in minima if w > omega)
    return _solve_insensitive("ei", guess, omega, zeta, vtol, zeros_fixed=(), humps_fixed=(omega,),
                              zeros_free=(lower, upper), humps_free=())


def two_hump_ei(omega: float, zeta: float, vtol: float = DEFAULT_VTOL) -> Shaper:
    """Two-hump EI: zero vibration at the design frequency, two humps of height vtol either side
    and zeros beyond them; the widest band of the family, 1.5 damped periods long.

    Undamped (Singhose): with X = (V²(√(1−V²)+1))^{1/3}, A1 = A4 = (3X² + 2X + 3V²)/(16X) and
    A2 = A3 = 1/2 − A1 at 0, T/2, T, 3T/2; for ζ > 0 everything is solved exactly.
    """
    _check_vtol(vtol)
    omega_d, k = _damped(omega, zeta)
    half = math.pi / omega_d
    x = (vtol**2 * (math.sqrt(1 - vtol**2) + 1)) ** (1 / 3)
    outer = (3 * x**2 + 2 * x + 3 * vtol**2) / (16 * x)
    inner = 0.5 - outer
    guess = Shaper(_normalised((outer, inner * k, inner * k**2, outer * k**3)),
                   (0.0, half, 2 * half, 3 * half), "2hei", ((omega, zeta),))
    if zeta == 0:
        return guess
    minima, maxima = _extrema_near(guess, omega, zeta)
    zeros = [min(minima, key=lambda w: w - omega if w > omega * 1.05 else np.inf),
             max(minima, key=lambda w: w - omega if w < omega * 0.95 else -np.inf)]
    humps = [max(w for w in maxima if w < omega), min(w for w in maxima if w > omega)]
    return _solve_insensitive("2hei", guess, omega, zeta, vtol, zeros_fixed=(omega,),
                              humps_fixed=(), zeros_free=zeros, humps_free=humps)


@dataclass(frozen=True)
class ShaperSpec:
    """One shaper design and where it holds, after Klipper's `INPUT_SHAPERS` table.

    `max_zeta` is the largest damping ratio the design is valid for: the closed forms hold for
    any ζ < 1 (kept below 0.95, where the damped period runs away), the solved EI family only
    where its exact solve is known to converge with positive impulses. `impulses` and
    `delay_periods` (the delay in damped periods) describe the cost of the design. Calling a
    spec designs the shaper, refusing a damping ratio outside 0…max_zeta."""

    name: str
    design: Callable[[float, float], Shaper]
    max_zeta: float
    impulses: int
    delay_periods: float
    summary: str

    def __call__(self, omega: float, zeta: float) -> Shaper:
        if not 0.0 <= zeta <= self.max_zeta:  # also refuses NaN
            fits = [s.name for s in SHAPERS.values() if 0.0 <= zeta <= s.max_zeta]
            raise ValueError(
                f"the {self.name} shaper holds for damping ratios 0…{self.max_zeta:g}, got "
                f"zeta = {zeta:g}" + (f"; {', '.join(fits)} hold there" if fits else ""))
        return self.design(omega, zeta)


SHAPERS: dict[str, ShaperSpec] = {spec.name: spec for spec in (
    ShaperSpec("zv", zv, 0.95, 2, 0.5, "zero vibration (seed Eq. 13), the shortest"),
    ShaperSpec("zvd", zvd, 0.95, 3, 1.0, "zero vibration and derivative, robust to ω errors"),
    ShaperSpec("mzv", mzv, 0.95, 3, 0.75, "modified ZV: three impulses, shorter than ZVD"),
    # Beyond these the exact damped solve fails or gives a negative impulse (tested).
    ShaperSpec("ei", ei, 0.45, 3, 1.0, "extra-insensitive: V ≤ 5 % over a wide band"),
    ShaperSpec("2hei", two_hump_ei, 0.2, 4, 1.5, "two-hump EI: the widest band of the family"),
)}
"""The shapers by the names the CLI and recipe meta use, each with its valid damping range."""


def convolve(*shapers: Shaper) -> Shaper:
    """The shaper that applies all of `shapers` in turn (multi-mode shaping): every pair of
    impulses multiplies in amplitude and adds in time. Its delay is the sum of the delays."""
    if not shapers:
        raise ValueError("convolve needs at least one shaper")
    impulses: dict[float, tuple[float, float]] = {0.0: (0.0, 1.0)}  # key: (time, amplitude)
    for shaper in shapers:
        combined: dict[float, tuple[float, float]] = {}
        for t0, a0 in impulses.values():
            for t1, a1 in zip(shaper.times, shaper.amplitudes, strict=True):
                # The rounded key merges coincident impulses that float addition splits apart.
                key = round(t0 + t1, 12)
                _, a = combined.get(key, (0.0, 0.0))
                combined[key] = (t0 + t1, a + a0 * a1)
        impulses = combined
    ordered = [impulses[key] for key in sorted(impulses)]
    times = [t for t, _ in ordered]
    amplitudes = _normalised([a for _, a in ordered])
    names = [s.name for s in shapers]
    name = f"{names[0]}*{len(names)}" if len(set(names)) == 1 < len(names) else "+".join(names)
    modes = tuple(m for s in shapers for m in s.modes)
    return Shaper(amplitudes, tuple(times), name, modes)


def for_modes(kind: str, omegas: ArrayLike, zetas: ArrayLike) -> Shaper:
    """A `kind` shaper ("zv", "zvd", "mzv", "ei", "2hei") for each mode, convolved together."""
    if kind not in SHAPERS:
        raise ValueError(f"unknown shaper {kind!r}; choose one of {', '.join(SHAPERS)}")
    build = SHAPERS[kind]  # refuses a mode's damping outside the design's range
    w = np.atleast_1d(np.asarray(omegas, dtype=float))
    z = np.broadcast_to(np.asarray(zetas, dtype=float), w.shape)
    return convolve(*(build(float(wi), float(zi)) for wi, zi in zip(w, z, strict=True)))


def shape_signal(x: ArrayLike, dt: float, shaper: Shaper) -> FloatArray:
    """Σ A_i·x[k − n_i] on the `dt` grid, n_i = round(t_i/dt); the result is longer by n_last.

    Before its start each copy holds x[0] and after its end x[-1] (edge padding): a position that
    ends at the distance stays there, a velocity or acceleration that ends at rest stays zero, so
    the shaped signal is continuous. Shaping is linear and shift-invariant, so shaped s, v and a
    are still exact integrals of one another.
    """
    signal = np.asarray(x, dtype=np.float64)
    if signal.ndim != 1 or signal.size == 0:
        raise ValueError(f"shape_signal takes a non-empty 1-D series, got shape {signal.shape}")
    offsets, amplitudes = shaper.on_grid(dt)
    total = signal.size + offsets[-1]
    out = np.zeros(total)
    for n, amplitude in zip(offsets, amplitudes, strict=True):
        padded = np.concatenate([np.full(n, signal[0]), signal,
                                 np.full(total - n - signal.size, signal[-1])])
        out += amplitude * padded
    return out


def shape(recipe: Recipe, shaper: Shaper, *, name: str | None = None,
          limits: Limits = DEFAULT_LIMITS) -> Recipe:
    """The recipe convolved with `shaper` on its own grid: same distance, longer by the delay.

    The result is validated against `limits`. With non-negative amplitudes summing to 1 every
    peak (|v|, |a|, |jerk|) can only shrink, so a valid jerk-limited recipe stays valid; one with
    steps in acceleration keeps them (split across the impulses).
    """
    s, v, a = (shape_signal(x, recipe.dt, shaper) for x in recipe.arrays)
    meta = {**recipe.meta, "shaper": shaper.describe(recipe.dt),
            "base_duration": recipe.duration}
    return Recipe.from_arrays(name or f"{recipe.name}-{shaper.name}", s, v, a, dt=recipe.dt,
                              settle_s=recipe.settle_s, meta=meta, limits=limits)


def shape_acceleration(name: str, a: ArrayLike, shaper: Shaper, *,
                       meta: dict[str, JsonValue] | None = None, settle_s: float = 1.0,
                       limits: Limits = DEFAULT_LIMITS) -> Recipe:
    """A recipe from an acceleration series (m/s², on the `limits.dt` grid, at rest at both
    ends) shaped by `shaper`: s and v are its exact integrals (`plans.recipe.integrate`)."""
    shaped = shape_signal(a, limits.dt, shaper)
    info: dict[str, JsonValue] = {**(meta or {}), "shaper": shaper.describe(limits.dt)}
    return Recipe.from_acceleration(name, shaped, meta=info, settle_s=settle_s, limits=limits)


BaseFactory = Callable[[float, Limits], Recipe]
"""Builds the unshaped base motion for a duration (s), validated against the given limits."""


class LimitExceededError(ValueError):
    """A time-scaled motion would break a limit; `excess` maps each broken limit's name to
    (needed value, limit), and `recipe` is the motion checked against relaxed limits only."""

    def __init__(self, message: str, excess: dict[str, tuple[float, float]],
                 recipe: Recipe) -> None:
        super().__init__(message)
        self.excess = excess
        self.recipe = recipe


def relaxed(limits: Limits) -> Limits:
    """`limits` with the motion bounds (a, jerk, v, workspace) lifted, grid and checks kept."""
    return limits.model_copy(update={"a_max": 1e9, "j_max": 1e12, "v_max": 1e9,
                                     "workspace_length": 1e9})


def peaks(recipe: Recipe) -> dict[str, float]:
    """Peak |v| (m/s), |a| (m/s²), |jerk| (m/s³) and |s| (m) of a recipe."""
    s, v, a = recipe.arrays
    return {"v_max": float(np.max(np.abs(v))), "a_max": float(np.max(np.abs(a))),
            "j_max": float(np.max(np.abs(np.diff(a)))) / recipe.dt,
            "workspace_length": float(np.max(np.abs(s)))}


def time_scaled(base: Recipe | BaseFactory, shaper: Shaper, *, duration: float | None = None,
                limits: Limits = DEFAULT_LIMITS) -> Recipe:
    """Shaping that keeps the duration: the base is rebuilt shorter by the shaper's delay (on the
    grid) and then shaped, so the shaped motion lasts `duration` (default: the base recipe's).

    `base` is a recipe made by a generator in `plans.profiles` (rebuilt from its meta with the
    same shape parameters, so a trapezoid keeps its acceleration fraction and jerk limit) or a
    factory `(duration, limits) -> Recipe`. Compressing raises the peaks; if the result breaks
    one of `limits`, `LimitExceededError` says which, by how much, and carries the motion.
    """
    if isinstance(base, Recipe):
        if "shaper" in base.meta:
            raise ValueError(f"recipe {base.name!r} is already shaped; pass its unshaped base")
        factory = _rebuilder(base)
        target = base.duration if duration is None else duration
        dt = base.dt
    else:
        if duration is None:
            raise ValueError("time_scaled with a factory needs the target duration")
        factory, target, dt = base, duration, limits.dt
    offsets, _ = shaper.on_grid(dt)
    compressed = target - offsets[-1] * dt
    if compressed <= 0:
        raise ValueError(f"the shaper's delay {offsets[-1] * dt:.3f} s leaves no time in a "
                         f"{target:.3f} s motion")
    loose = relaxed(limits)
    try:
        compressed_base = factory(compressed, loose)
    except ValueError as exc:
        raise ValueError(f"time-scaled {shaper.name} shaping: the base compressed to "
                         f"{compressed:.3f} s cannot be built: {exc}") from exc
    shaped = shape(compressed_base, shaper, limits=loose)
    shaped = shaped.model_copy(update={"name": f"{shaped.name}-ts",
                                       "meta": {**shaped.meta, "time_scaled": True}})
    needed = peaks(shaped)
    excess = {name: (needed[name], getattr(limits, name)) for name in needed
              if needed[name] > getattr(limits, name) * (1 + 1e-9)}
    if excess:
        detail = "; ".join(f"{name} needs {value:.4g}, {100 * (value / limit - 1):.1f} % over "
                           f"the limit {limit:g}" for name, (value, limit) in excess.items())
        raise LimitExceededError(
            f"time-scaled {shaper.name} shaping compresses the base to {compressed:.3f} s and "
            f"breaks a limit: {detail}", excess, shaped)
    return Recipe.model_validate(shaped.model_dump(by_alias=True), context={"limits": limits})


def _rebuilder(recipe: Recipe) -> BaseFactory:
    def factory(duration: float, limits: Limits) -> Recipe:
        return rebuild(recipe, duration=duration, limits=limits)
    return factory
