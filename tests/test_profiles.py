"""Motion profiles: exact distance, rest at both ends, within limits, closed forms, ruckig."""

from __future__ import annotations

import math

import numpy as np
import pytest
import ruckig
from hypothesis import example, given, settings
from hypothesis import strategies as st

from plans.profiles import (
    GENERATORS,
    cycloidal,
    harmonic,
    impulsive,
    poly345,
    poly4567,
    random_recipes,
    rebuild,
    scurve,
    scurve_phases,
    spline,
    trapezoid,
)
from plans.recipe import DEFAULT_LIMITS, Limits, Recipe, check_limits, integrate

DT = DEFAULT_LIMITS.dt


def assert_valid_motion(recipe: Recipe, distance: float, limits: Limits = DEFAULT_LIMITS):
    """Hits the distance exactly, rests at both ends, s/v/a integrate exactly, within limits,
    and its meta makes the same profile again."""
    s, v, a = recipe.arrays
    assert s[-1] == distance
    assert s[0] == v[0] == a[0] == v[-1] == a[-1] == 0.0
    s_int, v_int = integrate(a, recipe.dt)
    assert np.abs(v - v_int).max() < 1e-12
    assert np.abs(s - s_int).max() < 1e-12
    assert np.abs(a).max() <= limits.a_max * (1 + 1e-9)
    assert np.abs(np.diff(a)).max() / recipe.dt <= limits.j_max * (1 + 1e-9)
    assert np.abs(v).max() <= limits.v_max * (1 + 1e-9)
    check_limits(recipe, limits)
    assert recipe.meta["generator"] in GENERATORS
    assert rebuild(recipe, limits=limits).arrays[0] == pytest.approx(s, abs=1e-12)


@pytest.mark.parametrize("build", [
    lambda d: trapezoid(d, 1.2, 0.3),
    lambda d: trapezoid(d, 1.2 if abs(d) > 0.1 else 0.4),
    lambda d: scurve(d),
    lambda d: scurve(d, 1.5),
    lambda d: cycloidal(d, 1.2),
    lambda d: harmonic(d, 1.2),
    lambda d: poly345(d, 1.2),
    lambda d: poly4567(d, 1.4),
    lambda d: spline(d, 1.6, [(0.25, 0.1), (0.5, 0.6), (0.8, 0.9)]),
    lambda d: impulsive(d, 1.6, [1.0, -0.4, 0.7, -0.2, -1.0]),
], ids=["trapezoid", "trapezoid-limits", "scurve", "scurve-1.5s", "cycloidal", "harmonic",
        "poly345", "poly4567", "spline", "impulsive"])
@pytest.mark.parametrize("distance", [0.6, -0.35, 0.05])
def test_every_generator_is_exact_and_within_limits(build, distance):
    assert_valid_motion(build(distance), distance)


@settings(max_examples=30, deadline=None)
@given(distance=st.floats(0.2, 0.6), duration_steps=st.integers(250, 750),
       fraction=st.floats(0.2, 0.5))
def test_trapezoid_by_fraction_matches_its_closed_form(distance, duration_steps, fraction):
    duration = duration_steps * DT
    try:
        recipe = trapezoid(distance, duration, fraction)
    except ValueError as exc:  # too fast for the limits: the error must say which
        assert "a_max" in str(exc) or "v_max" in str(exc)
        return
    assert_valid_motion(recipe, distance)
    peak = recipe.meta["resolved"]["peak_accel"]
    ramp = peak / DEFAULT_LIMITS.j_max
    t_acc = fraction * duration
    # Continuous law d = A(t_acc − A/J)(T − t_acc); the corners' sampling moves it slightly.
    assert peak * (t_acc - ramp) * (duration - t_acc) == pytest.approx(distance, rel=5e-3)
    _, v, a = recipe.arrays
    assert np.abs(a).max() == pytest.approx(peak, rel=1e-12)
    cruise = v[round((t_acc + 0.01) / DT): round((duration - t_acc - 0.01) / DT)]
    expected = recipe.meta["resolved"]["peak_velocity"]
    assert cruise == pytest.approx(np.full(cruise.size, expected), rel=1e-12)
    assert expected == pytest.approx(peak * (t_acc - ramp), rel=5e-3)


def test_trapezoid_by_limits_reaches_a_max_and_its_corners_are_at_j_max():
    recipe = trapezoid(0.6, 1.2)
    _, _, a = recipe.arrays
    assert np.abs(a).max() == pytest.approx(3.0, rel=1e-12)
    jerk = np.abs(np.diff(a)) / DT
    assert jerk.max() == pytest.approx(100.0, rel=1e-9)
    # 0.6 m in 1.2 s at 3 m/s² with 30 ms ramps: (t_a − 0.03)(1.2 − t_a) = 0.2
    t_acc = (1.23 - math.sqrt(1.23**2 - 4 * 0.236)) / 2
    assert recipe.meta["params"]["accel_fraction"] == pytest.approx(t_acc / 1.2, rel=1e-3)


def test_raising_j_max_gives_a_strict_step():
    loose = Limits(j_max=1e6)
    recipe = trapezoid(0.6, 1.2, 0.3, step=True, limits=loose)
    _, _, a = recipe.arrays
    assert np.count_nonzero(np.abs(np.diff(a)) > 1.0) == 4  # each corner within one sample
    # A step on the grid rises within one sample, where first-order hold keeps half its area;
    # the peak makes that up, by about dt/t_acc.
    assert np.abs(a).max() == pytest.approx(0.6 / (1.2**2 * 0.3 * 0.7), rel=0.02)
    with pytest.raises(ValueError, match="j_max"):
        trapezoid(0.6, 1.2, 0.3, step=True)
    at_limit = trapezoid(0.6, 1.2, step=True, limits=loose)
    assert np.abs(at_limit.arrays[2]).max() == pytest.approx(3.0, rel=1e-12)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"distance": 0.6, "duration": 1.2, "accel_fraction": 0.6}, "accel_fraction"),
    ({"distance": 0.6, "duration": 1.2, "accel_fraction": 0.05}, "raise accel_fraction"),
    ({"distance": 0.6, "duration": 0.6}, "a_max"),
    ({"distance": 0.6, "duration": 1.201}, "whole number"),
    ({"distance": 0.0, "duration": 1.2}, "at least 1e-06 m"),
    ({"distance": 0.9, "duration": 2.0}, "workspace_length"),
    ({"distance": math.nan, "duration": 1.2}, "finite"),
    ({"distance": 0.05, "duration": 1.2}, "too short to reach a_max"),
])
def test_trapezoid_rejects_impossible_requests_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        trapezoid(**kwargs)


def _ruckig_duration(distance: float, limits: Limits, discrete: bool) -> float:
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [distance], [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration = [limits.v_max], [limits.a_max]
    inp.max_jerk = [limits.j_max]
    if discrete:
        inp.duration_discretization = ruckig.DurationDiscretization.Discrete
    trajectory = ruckig.Trajectory(1)
    result = ruckig.Ruckig(1, limits.dt).calculate(inp, trajectory)
    assert result in (ruckig.Result.Working, ruckig.Result.Finished)
    return trajectory.duration


@settings(max_examples=40, deadline=None)
@given(distance=st.floats(0.002, 0.75), v_max=st.floats(0.2, 2.0), a_max=st.floats(0.5, 3.0),
       j_max=st.floats(5.0, 100.0))
# The optimum is 2.9 s, exactly on the grid; ruckig's discretisation rounds it up to 2.904 s.
@example(distance=0.5, v_max=0.2, a_max=2.0, j_max=5.0)
def test_scurve_is_time_optimal_like_ruckig_to_one_sample(distance, v_max, a_max, j_max):
    limits = Limits(v_max=v_max, a_max=a_max, j_max=j_max)
    recipe = scurve(distance, limits=limits)
    assert_valid_motion(recipe, distance, limits)
    continuous = _ruckig_duration(distance, limits, discrete=False)
    assert recipe.meta["resolved"]["optimal_duration"] == pytest.approx(continuous, rel=1e-9)
    on_grid = _ruckig_duration(distance, limits, discrete=True)
    assert abs(recipe.duration - on_grid) <= DT + 1e-9
    assert recipe.duration >= continuous - 1e-12


def test_scurve_phases_reach_each_limit_only_when_the_distance_allows():
    t_j, t_a, t_v = scurve_phases(0.6, 2.0, 3.0, 100.0)  # a_max reached, v_max not
    assert t_j == pytest.approx(0.03) and t_a > 0 and t_v == 0
    t_j, t_a, t_v = scurve_phases(5.0, 0.5, 3.0, 100.0)  # cruises at v_max
    assert 3.0 * (t_j + t_a) == pytest.approx(0.5) and t_v > 0
    t_j, t_a, t_v = scurve_phases(1e-4, 2.0, 3.0, 100.0)  # pure jerk
    assert t_a == t_v == 0 and 2 * 100.0 * t_j**3 == pytest.approx(1e-4)


def test_cams_follow_their_closed_forms():
    t = np.arange(301) * DT / 1.2
    laws = {
        cycloidal: 0.6 * (t - np.sin(2 * np.pi * t) / (2 * np.pi)),
        poly345: 0.6 * (10 * t**3 - 15 * t**4 + 6 * t**5),
        poly4567: 0.6 * (35 * t**4 - 84 * t**5 + 70 * t**6 - 20 * t**7),
    }
    limits = Limits(a_max=5.0)
    for build, expected in laws.items():
        s, _, _ = build(0.6, 1.2, limits=limits).arrays
        assert s == pytest.approx(expected, abs=1e-5), build.__name__


def test_harmonic_is_simple_harmonic_motion_between_its_blends():
    recipe = harmonic(0.6, 1.2)
    s, _, a = recipe.arrays
    t = np.arange(s.size) * DT
    blend = recipe.meta["resolved"]["blend_time"]
    law = 0.6 * math.pi**2 / (2 * 1.2**2) * np.cos(np.pi * t / 1.2)
    inner = (t > blend + 0.05) & (t < 1.2 - blend - 0.05) & (np.abs(law) > 0.1)
    law = law[inner]
    # Pure cosine between the blends; its amplitude rises a little to make up the blends' area.
    gain = a[inner] / law
    assert gain == pytest.approx(np.full(gain.size, gain[0]), rel=1e-9)
    assert 1 < gain[0] < 1.06
    assert np.abs(np.diff(a)).max() / DT <= 100.0


def test_spline_passes_its_waypoints():
    s, _, _ = spline(0.6, 1.6, [(0.25, 0.1), (0.5, 0.6)]).arrays
    assert s[100] == pytest.approx(0.06, abs=1e-5)
    assert s[200] == pytest.approx(0.36, abs=1e-5)


def test_random_recipes_are_reproducible_valid_and_cover_the_mix():
    recipes = random_recipes(7, 15)
    again = random_recipes(7, 15)
    assert [r.to_json() for r in recipes] == [r.to_json() for r in again]
    kinds = {r.meta["campaign"]["kind"] for r in recipes}
    assert kinds == {"spline", "harmonic", "cycloidal", "trapezoid", "impulsive"}
    for recipe in recipes:
        check_limits(recipe, DEFAULT_LIMITS)
        assert recipe.distance == recipe.meta["params"]["distance"]
    assert random_recipes(8, 3)[0].to_json() != recipes[0].to_json()


def test_rebuild_needs_a_known_generator():
    recipe = cycloidal(0.3, 1.0)
    alien = recipe.model_copy(update={"meta": {"generator": "optimal"}})
    with pytest.raises(ValueError, match="not made by a generator"):
        rebuild(alien)
    assert rebuild(recipe, duration=1.2).duration == pytest.approx(1.2)


def test_rebuild_keeps_mirroring_and_refuses_shaped_recipes():
    from plans.shaping import shape, zv

    recipe = trapezoid(0.5, 1.2, 0.3)
    assert rebuild(recipe.mirrored()).distance == -0.5
    with pytest.raises(ValueError, match="already shaped"):
        rebuild(shape(recipe, zv(19.0, 0.03)))


@settings(max_examples=300, deadline=None)
@given(kind=st.sampled_from(["trapezoid", "trapezoid-limits", "scurve", "cycloidal", "harmonic",
                             "poly345", "poly4567", "spline", "impulsive"]),
       distance=st.floats(-0.8, 0.8), steps=st.integers(2, 1000), fraction=st.floats(0.01, 0.5),
       tau=st.floats(0.05, 0.95), sigma=st.floats(-0.5, 1.5))
def test_any_request_gives_a_valid_recipe_or_a_named_refusal(kind, distance, steps, fraction,
                                                             tau, sigma):
    duration = steps * DT
    builders = {
        "trapezoid": lambda: trapezoid(distance, duration, fraction),
        "trapezoid-limits": lambda: trapezoid(distance, duration),
        "scurve": lambda: scurve(distance, duration if steps % 2 else None),
        "cycloidal": lambda: cycloidal(distance, duration),
        "harmonic": lambda: harmonic(distance, duration),
        "poly345": lambda: poly345(distance, duration),
        "poly4567": lambda: poly4567(distance, duration),
        "spline": lambda: spline(distance, duration, [(tau, sigma)]),
        "impulsive": lambda: impulsive(distance, duration, [1.0, -sigma, -1.0]),
    }
    try:
        recipe = builders[kind]()
    except ValueError as exc:
        assert any(word in str(exc) for word in (
            "a_max", "v_max", "j_max", "jerk", "workspace_length", "distance", "duration",
            "accel_fraction", "too short")), str(exc)
        return
    assert_valid_motion(recipe, distance)
