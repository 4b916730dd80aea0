"""Input shapers: closed forms, the zero-vibration identities, and shaping on the grid."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from plans.models import MSDModel, Tank
from plans.profiles import cycloidal, trapezoid
from plans.recipe import Limits, integrate
from plans.shaping import (
    SHAPERS,
    LimitExceededError,
    Shaper,
    convolve,
    ei,
    for_modes,
    mzv,
    residual_vibration,
    robustness_curve,
    shape,
    shape_acceleration,
    shape_signal,
    time_scaled,
    two_hump_ei,
    zv,
    zvd,
)

OMEGA = 2 * math.pi * 3.02
ZETA = 0.0317
DT = 0.004

omegas = st.floats(2.0, 200.0)
zetas = st.floats(0.0, 0.2)


@settings(max_examples=40, deadline=None)
@given(kind=st.sampled_from(sorted(SHAPERS)), omega=omegas, zeta=zetas)
def test_every_shaper_sums_to_one_starts_at_zero_and_is_positive(kind, omega, zeta):
    shaper = SHAPERS[kind](omega, zeta)
    assert math.isclose(sum(shaper.amplitudes), 1.0, abs_tol=1e-12)
    assert shaper.times[0] == 0.0
    assert shaper.delay == shaper.times[-1]
    assert all(a > 0 for a in shaper.amplitudes)


@settings(max_examples=40, deadline=None)
@given(omega=omegas, zeta=zetas)
def test_zv_is_seed_equation_13(omega, zeta):
    k = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    shaper = zv(omega, zeta)
    assert shaper.amplitudes == pytest.approx((1 / (1 + k), k / (1 + k)), rel=1e-14)
    assert shaper.delay == pytest.approx(math.pi / (omega * math.sqrt(1 - zeta**2)), rel=1e-14)


@settings(max_examples=40, deadline=None)
@given(kind=st.sampled_from(["zv", "zvd", "mzv", "2hei"]), omega=omegas, zeta=zetas)
def test_zero_vibration_shapers_cancel_the_design_mode(kind, omega, zeta):
    assert residual_vibration(SHAPERS[kind](omega, zeta), omega, zeta) < 1e-9


def test_delays_match_their_formulas():
    damped_period = 2 * math.pi / (OMEGA * math.sqrt(1 - ZETA**2))
    assert zvd(OMEGA, ZETA).delay == pytest.approx(damped_period, rel=1e-14)
    assert mzv(OMEGA, ZETA).delay == pytest.approx(0.75 * damped_period, rel=1e-14)
    # EI and 2-hump EI are solved for the damping; undamped they sit on half periods exactly.
    assert ei(OMEGA, 0.0).times == pytest.approx((0, math.pi / OMEGA, 2 * math.pi / OMEGA))
    assert ei(OMEGA, ZETA).delay == pytest.approx(damped_period, rel=0.02)
    assert two_hump_ei(OMEGA, ZETA).delay == pytest.approx(1.5 * damped_period, rel=0.02)


def test_undamped_ei_shapers_match_singhose_closed_forms():
    v = 0.05
    assert ei(OMEGA, 0.0, v).amplitudes == pytest.approx(((1 + v) / 4, (1 - v) / 2, (1 + v) / 4))
    x = (v**2 * (math.sqrt(1 - v**2) + 1)) ** (1 / 3)
    a1 = (3 * x**2 + 2 * x + 3 * v**2) / (16 * x)
    assert two_hump_ei(OMEGA, 0.0, v).amplitudes == pytest.approx((a1, 0.5 - a1, 0.5 - a1, a1))


@pytest.mark.parametrize("zeta", [0.0, ZETA, 0.1])
def test_ei_has_its_hump_at_the_design_frequency(zeta):
    shaper = ei(OMEGA, zeta)
    ratio, v = robustness_curve(shaper, OMEGA, zeta, span=0.3, points=601)
    assert residual_vibration(shaper, OMEGA, zeta) == pytest.approx(0.05, abs=1e-9)
    near = np.abs(ratio - 1) < 0.05
    assert v[near].max() == pytest.approx(0.05, abs=1e-6)  # a maximum, not a crossing
    assert v.min() < 1e-3  # the two zeros either side


def test_two_hump_ei_stays_under_vtol_on_the_widest_band():
    ratio, v = robustness_curve(two_hump_ei(OMEGA, ZETA), OMEGA, ZETA, span=0.3, points=601)
    band = {name: ratio[SHAPERS[name](OMEGA, ZETA) is not None and
                        robustness_curve(SHAPERS[name](OMEGA, ZETA), OMEGA, ZETA,
                                         span=0.3, points=601)[1] <= 0.05 + 1e-9]
            for name in SHAPERS}
    widths = {name: r.max() - r.min() for name, r in band.items()}
    assert v.max() <= 0.05 + 1e-6
    assert widths["2hei"] > widths["ei"] > widths["zvd"] > widths["zv"]


def test_unshaped_is_one_and_convolution_multiplies_residuals():
    single = Shaper((1.0,), (0.0,))
    assert residual_vibration(single, OMEGA, ZETA) == pytest.approx(1.0)
    a, b = zv(OMEGA, ZETA), zvd(3 * OMEGA, ZETA)
    both = convolve(a, b)
    assert both.delay == pytest.approx(a.delay + b.delay)
    w = np.linspace(0.5, 4, 50) * OMEGA
    assert residual_vibration(both, w, ZETA) == pytest.approx(
        residual_vibration(a, w, ZETA) * residual_vibration(b, w, ZETA), abs=1e-12)


def test_for_modes_cancels_every_mode_of_the_model():
    model = MSDModel(tank=Tank(length=0.06, width=0.1, fill_height=0.0166))
    shaper = for_modes("zv", model.omega, model.zeta)
    assert len(shaper.modes) == model.n_modes
    for w, z in zip(model.omega, model.zeta, strict=True):
        assert residual_vibration(shaper, w, z) < 1e-9


@pytest.mark.parametrize(("amplitudes", "times", "message"), [
    ((0.5, 0.6), (0.0, 0.1), "sum to 1"),
    ((0.5, 0.5), (0.1, 0.2), "t = 0"),
    ((0.5, 0.5), (0.0, 0.0), "increase"),
    ((1.0,), (0.0, 0.1), "one time per amplitude"),
    ((float("nan"), 1.0), (0.0, 0.1), "finite"),
])
def test_malformed_shapers_are_rejected(amplitudes, times, message):
    with pytest.raises(ValueError, match=message):
        Shaper(amplitudes, times)


@pytest.mark.parametrize(("omega", "zeta", "message"), [
    (0.0, 0.1, "omega"), (-3.0, 0.1, "omega"), (10.0, 1.0, "zeta"), (10.0, -0.1, "zeta"),
])
def test_bad_modes_are_rejected(omega, zeta, message):
    with pytest.raises(ValueError, match=message):
        zv(omega, zeta)


def test_shape_signal_delays_copies_by_rounded_samples_with_edge_padding():
    shaper = Shaper((0.25, 0.75), (0.0, 2.6 * DT))  # 2.6 samples round to 3
    out = shape_signal([1.0, 2.0, 4.0], DT, shaper)
    assert out == pytest.approx([1.0, 1.25, 1.75, 1.75, 2.5, 4.0])


def _tank_with_grid_half_period(samples: int) -> Tank:
    """A tank whose first mode's half damped period is exactly `samples` controller cycles."""
    def mismatch(length: float) -> float:
        model = MSDModel(tank=Tank(length=length, width=0.1, fill_height=0.0166), n_modes=1)
        omega_d = model.omega[0] * math.sqrt(1 - model.zeta[0] ** 2)
        return math.pi / omega_d - samples * DT
    return Tank(length=brentq(mismatch, 0.02, 0.2, xtol=1e-15), width=0.1, fill_height=0.0166)


def test_zv_leaves_no_residual_sloshing_of_a_single_mode_at_its_frequency():
    model = MSDModel(tank=_tank_with_grid_half_period(41), n_modes=1)
    base = trapezoid(0.6, 1.2, 0.3)
    shaped = shape(base, zv(float(model.omega[0]), float(model.zeta[0])))
    tail = np.zeros(500)
    _, unshaped_state = model.simulate(np.concatenate([base.arrays[2], tail, np.zeros(41)]), DT,
                                       return_state=True)
    _, shaped_state = model.simulate(np.concatenate([shaped.arrays[2], tail]), DT,
                                     return_state=True)
    assert np.abs(unshaped_state).max() > 1e-3
    assert np.abs(shaped_state).max() < 1e-12 * np.abs(unshaped_state).max() + 1e-15


def _amplitude(state: np.ndarray, omega: float, zeta: float) -> float:
    x, xdot = state
    omega_d = omega * math.sqrt(1 - zeta**2)
    return math.hypot(x, (xdot + zeta * omega * x) / omega_d)


@pytest.mark.parametrize("kind", sorted(SHAPERS))
def test_residual_of_every_mode_is_v_of_the_grid_shaper(kind):
    """After the motion each mode rings as the unshaped one scaled by V·e^{ζω t_N}, where V is the
    residual vibration of the shaper as rounded onto the grid: an identity of linear modes."""
    model = MSDModel(tank=Tank(length=0.06, width=0.1, fill_height=0.0166), n_modes=4)
    shaper = SHAPERS[kind](float(model.omega[0]), float(model.zeta[0]))
    base = cycloidal(0.4, 1.0)
    shaped = shape(base, shaper)
    length = shaped.n_samples + 200
    pad = lambda a: np.concatenate([a, np.zeros(length - a.size)])  # noqa: E731
    _, s0 = model.simulate(pad(base.arrays[2]), DT, return_state=True)
    _, s1 = model.simulate(pad(shaped.arrays[2]), DT, return_state=True)
    grid = shaper.quantized(DT)
    for n in range(model.n_modes):
        w, z = float(model.omega[n]), float(model.zeta[n])
        ratio = _amplitude(s1[n], w, z) / _amplitude(s0[n], w, z)
        expected = residual_vibration(grid, w, z) * math.exp(z * w * grid.delay)
        assert ratio == pytest.approx(expected, rel=1e-6, abs=1e-9)


def test_shaped_recipe_keeps_distance_consistency_and_provenance():
    base = trapezoid(0.6, 1.2, 0.3)
    shaper = zv(OMEGA, ZETA)
    shaped = shape(base, shaper)
    s, v, a = shaped.arrays
    assert shaped.n_samples == base.n_samples + round(shaper.delay / DT)
    assert s[-1] == pytest.approx(0.6, abs=1e-15)
    s_int, v_int = integrate(a, DT)
    assert np.abs(s - s_int).max() < 1e-12 and np.abs(v - v_int).max() < 1e-12
    assert shaped.meta["generator"] == "trapezoid"
    assert shaped.meta["shaper"]["kind"] == "zv"
    assert shaped.meta["shaper"]["delay_samples"] == 41
    # Positive amplitudes summing to 1 cannot raise any peak.
    for x, y in zip(base.arrays, shaped.arrays, strict=True):
        assert np.abs(y).max() <= np.abs(x).max() + 1e-12
    assert np.abs(np.diff(a)).max() <= np.abs(np.diff(base.arrays[2])).max() + 1e-12


def test_time_scaled_shaping_keeps_the_duration():
    base = trapezoid(0.6, 1.2, 0.3)
    out = time_scaled(base, zv(OMEGA, ZETA))
    assert out.duration == pytest.approx(base.duration)
    assert out.distance == pytest.approx(0.6, abs=1e-15)
    assert out.meta["time_scaled"] is True
    assert out.meta["params"]["accel_fraction"] == pytest.approx(0.3)


def test_time_scaled_shaping_reports_the_limit_it_breaks():
    # Compressed, its plateaus outlast the shaper's delay, so the copies add up to the base's
    # raised peak. (At a_max itself they barely overlap: time-scaled shaping then fits.)
    base = trapezoid(0.6, 1.2, 0.25)
    with pytest.raises(LimitExceededError, match="a_max needs") as caught:
        time_scaled(base, zv(OMEGA, ZETA))
    needed, limit = caught.value.excess["a_max"]
    assert limit == 3.0 and needed > 3.0
    assert caught.value.recipe.duration == pytest.approx(1.2)


def test_time_scaled_with_a_factory_and_a_shaper_longer_than_the_motion():
    def factory(duration, limits):
        return cycloidal(0.3, duration, limits=limits)
    out = time_scaled(factory, zv(OMEGA, ZETA), duration=1.0)
    assert out.duration == pytest.approx(1.0)
    with pytest.raises(ValueError, match="leaves no time"):
        time_scaled(factory, zvd(2.0, 0.0), duration=1.0)


def test_step_trapezoid_keeps_its_steps_after_shaping():
    loose = Limits(j_max=1e6)
    base = trapezoid(0.6, 1.2, 0.3, step=True, limits=loose)
    with pytest.raises(ValueError, match="j_max"):
        shape(base, zv(OMEGA, ZETA))
    assert shape(base, zv(OMEGA, ZETA), limits=loose).n_samples == base.n_samples + 41


def test_shape_acceleration_builds_the_same_recipe_from_an_array():
    base = cycloidal(0.4, 1.0)
    shaper = for_modes("zvd", [OMEGA, 3 * OMEGA], [ZETA, ZETA])
    from_array = shape_acceleration("from-array", base.arrays[2], shaper, meta={"origin": "x"})
    from_recipe = shape(base, shaper)
    for x, y in zip(from_array.arrays, from_recipe.arrays, strict=True):
        assert x == pytest.approx(y, abs=1e-12)
    assert from_array.meta["origin"] == "x" and from_array.meta["shaper"]["kind"] == "zvd*2"


def test_time_scaling_a_shaped_recipe_is_refused():
    shaped = shape(trapezoid(0.6, 1.2, 0.3), zv(OMEGA, ZETA))
    with pytest.raises(ValueError, match="already shaped"):
        time_scaled(shaped, zv(OMEGA, ZETA))


# -- the spec table ------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", sorted(SHAPERS))
def test_every_shaper_holds_over_its_damping_range(kind):
    spec = SHAPERS[kind]
    for zeta in np.linspace(0.0, spec.max_zeta, 12):
        shaper = spec(OMEGA, float(zeta))
        assert len(shaper.amplitudes) == spec.impulses
        assert all(a > 0 for a in shaper.amplitudes)
        damped_period = 2 * math.pi / (OMEGA * math.sqrt(1 - zeta**2))
        # The EI family's solved times move a little from the closed form's.
        assert shaper.delay == pytest.approx(spec.delay_periods * damped_period, rel=0.1)


@pytest.mark.parametrize("kind", sorted(SHAPERS))
def test_a_damping_outside_the_range_is_refused_by_name(kind):
    spec = SHAPERS[kind]
    for zeta in (-0.01, spec.max_zeta + 0.01, math.nan):
        with pytest.raises(ValueError, match=f"the {kind} shaper holds for damping ratios"):
            spec(OMEGA, zeta)
    with pytest.raises(ValueError, match=r"zeta = 0\.3; zv, zvd, mzv, ei hold there"):
        for_modes("2hei", [OMEGA], [0.3])
