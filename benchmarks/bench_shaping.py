"""Seed §4.3 on the model: a 1.2 s, 0.6 m trapezoid, unshaped, ZV-shaped and time-scaled ZV.

The example tank, 4 modes, dt = 4 ms. Peak η is the largest |η| from the start of the motion to
1 s after its end; residual η the largest |η| in that 1 s settle window after the motion's own
end. Each shaped figure is printed with its ratio against the unshaped trapezoid of the same
acceleration fraction and corner style, all computed in this run. The seed's measured values:
peak 20.18 mm → 10.68 mm with ZV at a 13.8 % delay; time-scaled ZV 62.1 % below unshaped.

Two corner styles: strict steps in acceleration (what the seed most likely ran; they need a
raised jerk limit, since each step rises within one 4 ms sample, 750 m/s³ at 3 m/s²) and the
default jerk-limited corners at j_max = 100 m/s³, which pass validation shaped or not.
A second table compares the shapers on the same motion, and how the grid rounds their delays.
"""

from __future__ import annotations

import math
import time

import numpy as np

from plans.models import EXAMPLE_TANK, MSDModel
from plans.profiles import rebuild, trapezoid
from plans.recipe import DEFAULT_LIMITS, Limits, Recipe
from plans.shaping import (
    SHAPERS,
    LimitExceededError,
    Shaper,
    for_modes,
    peaks,
    relaxed,
    residual_vibration,
    robustness_curve,
    shape,
    time_scaled,
    zv,
)

MODEL = MSDModel(tank=EXAMPLE_TANK, n_modes=4)
DISTANCE, DURATION, SETTLE = 0.6, 1.2, 1.0
SEED_PEAK_MM, SEED_ZV_MM, SEED_DELAY, SEED_TS_REDUCTION = 20.18, 10.68, 13.8, 62.1
STEP_LIMITS = Limits(j_max=1e6)  # lets strict steps through; every other limit as default
FRACTIONS: tuple[float | None, ...] = (None, 0.2, 0.25, 0.3, 0.4, 0.5)  # None: reach a_max


def eta_figures(recipe: Recipe) -> tuple[float, float]:
    """(peak |η|, residual |η|) in m: over motion + settle window, and over the window only."""
    window = round(SETTLE / recipe.dt)
    eta = MODEL.simulate(np.concatenate([recipe.arrays[2], np.zeros(window)]), recipe.dt)
    return float(np.abs(eta).max()), float(np.abs(eta[recipe.n_samples:]).max())


def over_limits(recipe: Recipe) -> str:
    """Which default limits the recipe breaks, and by how much (empty if none)."""
    out = []
    for name, value in peaks(recipe).items():
        limit = getattr(DEFAULT_LIMITS, name)
        if value > limit * (1 + 1e-9):
            out.append(f"{name.removesuffix('_max')} +{100 * (value / limit - 1):.0f} %")
    return ", ".join(out)


def seed_table() -> tuple[list[str], list[tuple[str, float, float, float, float]]]:
    """The §4.3 table, one row per corner style and acceleration fraction, and per case
    (label, unshaped peak η m, ZV ratio, time-scaled ratios against the unshaped 1.2 s motion
    and against the unshaped compressed base)."""
    shaper = zv(float(MODEL.omega[0]), float(MODEL.zeta[0]))
    dt = DEFAULT_LIMITS.dt
    delay = shaper.on_grid(dt)[0][-1] * dt
    shaped_duration = DURATION + delay
    lines = [f"| corners, accel fraction | unshaped {DURATION:.3f} s: peak / residual η (mm) "
             f"| ZV {shaped_duration:.3f} s (+{100 * delay / DURATION:.1f} %): peak η (×unshaped)"
             f" / residual | time-scaled ZV {DURATION:.3f} s: peak a (m/s²) | peak η (×unshaped, "
             "×compressed unshaped) / residual | over default limits (unshaped; time-scaled) |",
             "|---|---|---|---|---|---|"]
    cases = []
    for style, limits, step in (("step", STEP_LIMITS, True),
                                ("jerk-limited", DEFAULT_LIMITS, False)):
        for fraction in FRACTIONS:
            base = trapezoid(DISTANCE, DURATION, fraction, step=step, limits=limits)
            tag = f"{style}, {base.meta['params']['accel_fraction']:.3f}" + (
                " (a_max)" if fraction is None else "")
            peak0, res0 = eta_figures(base)
            shaped = shape(base, shaper, limits=limits)
            assert abs(shaped.duration - shaped_duration) < 1e-9
            peak1, res1 = eta_figures(shaped)
            try:
                scaled = time_scaled(base, shaper, limits=limits)
            except LimitExceededError as exc:  # the table shows by how much
                scaled = exc.recipe
            peak2, res2 = eta_figures(scaled)
            compressed = rebuild(base, duration=DURATION - delay, limits=relaxed(limits))
            peak_c = eta_figures(compressed)[0]
            a2 = peaks(scaled)["a_max"]
            excess = f" (+{100 * (a2 / DEFAULT_LIMITS.a_max - 1):.0f} %)" if (
                a2 > DEFAULT_LIMITS.a_max * (1 + 1e-9)) else ""
            lines.append(
                f"| {tag} | {peak0 * 1e3:.2f} / {res0 * 1e3:.2f} "
                f"| {peak1 * 1e3:.2f} (×{peak1 / peak0:.3f}) / {res1 * 1e3:.2f} "
                f"| {a2:.2f}{excess} "
                f"| {peak2 * 1e3:.2f} (×{peak2 / peak0:.3f}, ×{peak2 / peak_c:.3f}) / "
                f"{res2 * 1e3:.2f} | {over_limits(base) or 'none'}; "
                f"{over_limits(scaled) or 'none'} |")
            cases.append((tag, peak0, peak1 / peak0, peak2 / peak0, peak2 / peak_c))
    return lines, cases


def best_matches(cases: list[tuple[str, float, float, float, float]]) -> list[str]:
    """The cases closest to the seed: log-error summed over unshaped peak and both ratios."""
    seed_zv, seed_ts = SEED_ZV_MM / SEED_PEAK_MM, 1 - SEED_TS_REDUCTION / 100

    def error(peak: float, zv_ratio: float, ts_ratio: float) -> float:
        return (abs(math.log(peak * 1e3 / SEED_PEAK_MM)) + abs(math.log(zv_ratio / seed_zv))
                + abs(math.log(ts_ratio / seed_ts)))

    out = []
    for reading, pick in (("time-scaled vs the unshaped 1.2 s motion", 3),
                          ("time-scaled vs the unshaped compressed base", 4)):
        tag, peak, zv_ratio, *ts = min(cases, key=lambda c: error(c[1], c[2], c[pick]))
        out.append(f"closest to the seed, reading {reading}: {tag} (unshaped "
                   f"{peak * 1e3:.2f} mm vs {SEED_PEAK_MM}, ZV x{zv_ratio:.3f} vs "
                   f"x{seed_zv:.3f}, time-scaled x{ts[pick - 3]:.3f} vs x{seed_ts:.3f})")
    return out


def shaper_table() -> list[str]:
    """Every shaper on the jerk-limited f = 0.3 trapezoid, for mode 1 and for all 4 modes."""
    omega, zeta = float(MODEL.omega[0]), float(MODEL.zeta[0])
    base = trapezoid(DISTANCE, DURATION, 0.3)
    baseline = eta_figures(base)
    lines = ["| shaper | modes | delay (s) | on the grid (samples) | V(ω₁) on the grid "
             "| band V ≤ 5 % (ω/ω₁) | peak η ×unshaped | residual η (mm) | ×unshaped |",
             "|---|---|---|---|---|---|---|---|---|"]
    for kind in SHAPERS:
        for modes in (1, 4):
            shaper = for_modes(kind, MODEL.omega[:modes], MODEL.zeta[:modes])
            shaped = shape(base, shaper)
            peak, res = eta_figures(shaped)
            offsets, _ = shaper.on_grid(base.dt)
            grid_v = residual_vibration(shaper.quantized(base.dt), omega, zeta)
            lines.append(f"| {kind} | {modes} | {shaper.delay:.4f} | {offsets[-1]} "
                         f"| {grid_v:.4f} | {band(SHAPERS[kind](omega, zeta), omega, zeta)} "
                         f"| {peak / baseline[0]:.3f} | {res * 1e3:.3f} "
                         f"| {res / baseline[1]:.3f} |")
    return lines


def band(shaper: Shaper, omega: float, zeta: float) -> str:
    ratio, v = robustness_curve(shaper, omega, zeta, span=0.3, points=1201)
    inside = ratio[v <= 0.05]
    return "none" if inside.size == 0 else f"{inside.min():.3f}–{inside.max():.3f}"


def speed() -> list[str]:
    """Time to shape and validate a recipe, against only validating the same recipe."""
    base = trapezoid(DISTANCE, DURATION, 0.3)
    shaper = for_modes("zv", MODEL.omega, MODEL.zeta)
    data = base.model_dump(by_alias=True)

    def best(fn, repeats: int = 30) -> float:
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
        return min(times)

    validate = best(lambda: Recipe.model_validate(data))
    shaping = best(lambda: shape(base, shaper))
    return [f"shape (4-mode ZV, {shaper.on_grid(base.dt)[0][-1]} samples delay) + validate: "
            f"{shaping * 1e3:.2f} ms; validate alone (baseline): {validate * 1e3:.2f} ms; "
            f"ratio {shaping / validate:.2f}"]


def main() -> None:
    omega, zeta = float(MODEL.omega[0]), float(MODEL.zeta[0])
    half = math.pi / (omega * math.sqrt(1 - zeta**2))
    print(f"model: example tank, {MODEL.n_modes} modes, f1 = {MODEL.frequency[0]:.3f} Hz, "
          f"zeta = {zeta:.4f}; ZV delay pi/omega_d = {half:.4f} s = {100 * half / DURATION:.1f} "
          f"% of {DURATION} s, on the 4 ms grid {round(half / 0.004)} samples = "
          f"{100 * round(half / 0.004) * 0.004 / DURATION:.1f} %")
    print(f"seed (measured): unshaped {SEED_PEAK_MM} mm, ZV {SEED_ZV_MM} mm "
          f"(x{SEED_ZV_MM / SEED_PEAK_MM:.3f}) at {SEED_DELAY} % delay, time-scaled ZV "
          f"x{1 - SEED_TS_REDUCTION / 100:.3f} at the original duration")
    print(f"peak eta over the motion and {SETTLE:g} s after it; residual eta over that "
          f"{SETTLE:g} s window after the motion's own end\n")
    lines, cases = seed_table()
    print("\n".join(lines))
    print()
    print("\n".join(best_matches(cases)))
    print()
    print("\n".join(shaper_table()))
    print()
    print("\n".join(speed()))


if __name__ == "__main__":
    main()
