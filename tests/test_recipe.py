"""The recipe format: every malformed recipe is rejected by name, every valid one round-trips."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from plans.profiles import cycloidal, random_recipe, trapezoid
from plans.recipe import DEFAULT_LIMITS, SCHEMA_ID, Limits, Recipe, integrate, json_schema

DT = DEFAULT_LIMITS.dt
BASE = trapezoid(0.4, 1.0, 0.3)
BASE_JSON: dict[str, Any] = json.loads(BASE.to_json())

# Every motion bound lifted: only structure, rest at the ends and the grid are still checked,
# so arbitrary finite samples make valid recipes for the round-trip property.
LOOSE = Limits(a_max=1e300, j_max=1e300, v_max=1e300, workspace_length=1e300,
               velocity_tolerance=1e300, position_tolerance=1e300)


def validate(data: Any, limits: Limits = DEFAULT_LIMITS) -> Recipe:
    if isinstance(data, str | bytes):
        return Recipe.model_validate_json(data, context={"limits": limits})
    return Recipe.model_validate(data, context={"limits": limits})


def is_valid_by_hand(data: Any, limits: Limits = DEFAULT_LIMITS) -> bool:
    """An independent statement of the contract (docs/architecture.md), written without pydantic."""
    keys = {"schema", "name", "dt", "s", "v", "a", "settle_s", "meta"}
    required = {"schema", "name", "dt", "s", "v", "a"}
    if not isinstance(data, dict) or not required <= set(data) <= keys:
        return False
    if data.get("schema", SCHEMA_ID) != SCHEMA_ID:
        return False
    name = data["name"]
    if not (isinstance(name, str) and 1 <= len(name) <= 120
            and all(ord(c) >= 0x20 and ord(c) != 0x7F for c in name)):
        return False

    def number(x: Any) -> bool:
        return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)

    if not (number(data["dt"]) and data["dt"] > 0):
        return False
    settle = data.get("settle_s", 1.0)
    if not (number(settle) and 0 <= settle <= 60):
        return False
    if not isinstance(data.get("meta", {}), dict):
        return False
    arrays = [data[k] for k in ("s", "v", "a")]
    if not all(isinstance(x, list) and all(number(e) for e in x) for x in arrays):
        return False
    s, v, a = (np.asarray(x, dtype=float) for x in arrays)
    n = s.size
    if v.size != n or a.size != n or n < 2 or n > limits.max_samples:
        return False
    if abs(data["dt"] - limits.dt) > 1e-9 * limits.dt or (n - 1) * data["dt"] > limits.max_duration:
        return False
    rest = limits.rest_tolerance
    if max(abs(s[0]), abs(v[0]), abs(v[-1]), abs(a[0]), abs(a[-1])) > rest:
        return False
    slack = 1 + 1e-9
    with np.errstate(over="ignore", invalid="ignore"):
        h = data["dt"]
        jerk = np.diff(a) / h
        v_int = np.concatenate([[0], np.cumsum(h / 2 * (a[1:] + a[:-1]))])
        s_int = np.concatenate([[0], np.cumsum(h / 2 * (v[1:] + v[:-1])
                                               + h**2 / 12 * (a[:-1] - a[1:]))])
        return bool(np.all(np.abs(a) <= limits.a_max * slack)
                    and np.all(np.abs(jerk) <= limits.j_max * slack)
                    and np.all(np.abs(v) <= limits.v_max * slack)
                    and np.all(np.abs(s) <= limits.workspace_length * slack)
                    and np.all(np.abs(v - v_int) <= limits.velocity_tolerance * slack)
                    and np.all(np.abs(s - s_int) <= limits.position_tolerance * slack))


def first_error(data: Any, limits: Limits = DEFAULT_LIMITS) -> str:
    with pytest.raises(ValidationError) as caught:
        validate(data, limits)
    error = caught.value.errors()[0]
    return f"{'.'.join(str(p) for p in error['loc'])}: {error['msg']}"


def mutated(**changes: Any) -> dict[str, Any]:
    data = json.loads(json.dumps(BASE_JSON))
    data.update(changes)
    return data


def with_sample(field: str, index: int, value: Any) -> dict[str, Any]:
    data = mutated()
    data[field][index] = value
    return data


# ---- each kind of bad recipe, with an error naming field, sample, value and limit ----------

@pytest.mark.parametrize(("data", "expected"), [
    (with_sample("a", 40, math.nan), "a.40: Input should be a finite number"),
    (with_sample("v", 3, math.inf), "v.3: Input should be a finite number"),
    (with_sample("s", 7, "0.1"), "s.7: Input should be a valid number"),
    (with_sample("s", 0, True), "s.0: Input should be a valid number"),
    (with_sample("a", 2, None), "a.2: Input should be a valid number"),
    (mutated(a=BASE_JSON["a"][:-1]), "s, v and a must have equal lengths, got 251, 251 and 250"),
    (mutated(s=[0.0], v=[0.0], a=[0.0]), "at least 2 samples"),
    (mutated(dt=0.002), "dt = 0.002 s must equal the controller cycle 0.004 s"),
    (with_sample("v", -1, 1e-3), "v[250] = 0.001 is not at rest at the end (|v| ≤ 1e-09)"),
    (with_sample("a", 0, 0.5), "a[0] = 0.5 is not at rest at the start"),
    (with_sample("s", 0, 0.01), "s[0] = 0.01 is not at rest at the start"),
    (with_sample("a", 100, 3.5), "a[100] = 3.5 exceeds the limit (a_max = 3 m/s²)"),
    (with_sample("a", 100, 2.6), "jerk[100] = "),
    (with_sample("s", 120, 0.3), "s[120] = 0.3 differs from the integral of v, 0.188571, by "
                                 "more than position_tolerance = 0.0001 m"),
    (with_sample("v", 120, 0.3), "v[120] = 0.3 differs from the integral of a, 0.571429, by "
                                 "more than velocity_tolerance = 0.001 m/s"),
    (mutated(schema="labd.recipe/2"), "schema: Input should be 'labd.recipe/1'"),
    (mutated(extra=1), "extra: Extra inputs are not permitted"),
    (mutated(name=""), "name: String should have at least 1 character"),
    (mutated(name="a\nb"), "name: String should match pattern"),
    (mutated(settle_s=-1.0), "settle_s: Input should be greater than or equal to 0"),
    (mutated(meta={"x": math.inf}), "meta.x = inf is not a finite number"),
], ids=lambda x: x if isinstance(x, str) else "")
def test_each_bad_recipe_is_rejected_with_a_named_error(data, expected):
    assert expected in first_error(data)


def test_limit_errors_name_the_limit_value():
    message = first_error(with_sample("a", 100, 2.6))
    assert "jerk[100]" in message and "j_max = 100 m/s³" in message
    assert "position_tolerance" in first_error(with_sample("s", 120, 0.3))


def test_over_v_max_workspace_duration_and_samples():
    fast = cycloidal(0.6, 0.8, limits=Limits(a_max=10, j_max=1000))
    assert "v_max = 1 m/s" in first_error(json.loads(fast.to_json()), Limits(
        a_max=10, j_max=1000, v_max=1.0))
    assert "workspace_length = 0.3 m" in first_error(BASE_JSON, Limits(workspace_length=0.3))
    assert "max_duration = 0.5 s" in first_error(BASE_JSON, Limits(max_duration=0.5))
    assert "max_samples = 100" in first_error(BASE_JSON, Limits(max_samples=100))


def test_the_limits_in_the_context_decide():
    assert "a_max = 1 m/s²" in first_error(BASE_JSON, Limits(a_max=1.0))
    assert validate(BASE_JSON, Limits(a_max=2.5)) == BASE


def test_malformed_json_text_is_rejected():
    text = BASE.to_json()
    for bad in (text[: len(text) // 2], text.replace("[", "{", 1), "", "null", "[]", "{}",
                text.replace("0.0", "NaN", 1), text.replace("0.0", "Infinity", 1)):
        with pytest.raises(ValidationError):
            validate(bad)


# ---- properties ----------------------------------------------------------------------------

MUTATIONS = ("nan", "inf", "string", "drop", "append", "end_v", "end_a", "start_s", "dt",
             "spike", "position", "bool", "null", "nested", "schema", "extra", "missing")


def mutate(data: dict[str, Any], kind: str, field: str, index: int, amount: float) -> Any:
    n = len(data["s"])
    i = index % n
    if kind in ("nan", "inf", "string", "bool", "null", "nested"):
        value = {"nan": math.nan, "inf": -math.inf, "string": str(data[field][i]), "bool": False,
                 "null": None, "nested": [data[field][i]]}[kind]
        data[field][i] = value
    elif kind == "drop":
        data[field] = data[field][:-1]
    elif kind == "append":
        data[field] = [*data[field], 0.0]
    elif kind in ("end_v", "end_a"):
        data[kind[-1]][-1] = 1e-6 + abs(amount)
    elif kind == "start_s":
        data["s"][0] = 1e-6 + abs(amount)
    elif kind == "dt":
        data["dt"] = DT * (1.5 + abs(amount))
    elif kind == "spike":
        data["a"][max(1, min(i, n - 2))] += 1.0 + abs(amount)
    elif kind == "position":
        data["s"][max(1, i)] += 1e-3 + abs(amount)
    elif kind == "schema":
        data["schema"] = "labd.recipe/0"
    elif kind == "extra":
        data["samples"] = n
    elif kind == "missing":
        del data[field]
    return data


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(MUTATIONS), field=st.sampled_from(["s", "v", "a"]),
       index=st.integers(0, 10_000), amount=st.floats(0, 10), as_text=st.booleans())
def test_no_malformed_recipe_gets_through(kind, field, index, amount, as_text):
    data = mutate(json.loads(json.dumps(BASE_JSON)), kind, field, index, amount)
    assert not is_valid_by_hand(data)
    payload = json.dumps(data) if as_text else data
    with pytest.raises(ValidationError):
        validate(payload)


def test_the_hand_written_contract_accepts_valid_recipes():
    for recipe in (BASE, BASE.mirrored(), cycloidal(0.2, 0.7)):
        assert is_valid_by_hand(json.loads(recipe.to_json()))


json_values = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner,
                                                                max_size=4),
    max_leaves=30)


@settings(max_examples=200, deadline=None)
@given(data=st.fixed_dictionaries(
    {}, optional={"schema": st.just(SCHEMA_ID) | st.text(max_size=3), "name": json_values,
                  "dt": st.just(DT) | json_values, "s": json_values, "v": json_values,
                  "a": json_values, "settle_s": json_values, "meta": json_values}))
def test_arbitrary_json_is_accepted_only_if_valid_by_the_contract(data):
    try:
        validate(data)
    except ValidationError:
        return
    assert is_valid_by_hand(data)


finite = st.floats(min_value=-1e250, max_value=1e250, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(s=st.lists(finite, min_size=1, max_size=30), data=st.data(),
       name=st.text(st.characters(min_codepoint=0x20, max_codepoint=0x10FFFF,
                                  exclude_categories=("Cs",), exclude_characters="\x7f"),
                    min_size=1, max_size=40),
       settle=st.floats(0, 60), meta=st.dictionaries(st.text(max_size=8), st.recursive(
           st.none() | st.booleans() | finite | st.integers(-2**63, 2**63) | st.text(max_size=8),
           lambda inner: st.lists(inner, max_size=3)
           | st.dictionaries(st.text(max_size=5), inner, max_size=3), max_leaves=10),
           max_size=4))
def test_every_valid_recipe_round_trips_exactly(s, data, name, settle, meta):
    inner = len(s) - 1  # samples between the two ends, where v and a must be 0
    v = data.draw(st.lists(finite, min_size=inner, max_size=inner))
    a = data.draw(st.lists(finite, min_size=inner, max_size=inner))
    recipe = Recipe.from_arrays(name, [0.0, *s], [0.0, *v, 0.0], [0.0, *a, 0.0],
                                settle_s=settle, meta=meta, limits=LOOSE)
    text = recipe.to_json()
    again = Recipe.model_validate_json(text, context={"limits": LOOSE})
    assert again == recipe
    assert again.to_json() == text
    for x, y in zip(again.arrays, recipe.arrays, strict=True):
        assert np.array_equal(x, y) and np.array_equal(np.signbit(x), np.signbit(y))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1),
       kind=st.sampled_from(["spline", "harmonic", "cycloidal", "trapezoid", "impulsive"]))
def test_generated_recipes_round_trip_through_files(seed, kind, tmp_path_factory):
    recipe = random_recipe(np.random.default_rng(seed), kind)
    path = recipe.save(tmp_path_factory.mktemp("r") / f"{recipe.file_stem}.json")
    loaded = Recipe.load(path)
    assert loaded == recipe
    assert path.read_text() == recipe.to_json() + "\n"


# ---- the rest of the public API -----------------------------------------------------------

def test_properties_and_mirroring():
    assert BASE.duration == pytest.approx(1.0)
    assert BASE.distance == 0.4
    assert BASE.n_samples == 251
    mirrored = BASE.mirrored()
    assert mirrored.distance == -0.4 and mirrored.meta["mirrored"] is True
    assert mirrored.mirrored().arrays[2] == pytest.approx(BASE.arrays[2])
    assert mirrored.mirrored().meta["mirrored"] is False
    assert Recipe.model_validate_json(mirrored.to_json()) == mirrored
    with pytest.raises(ValueError, match="read-only"):
        BASE.arrays[0][1] = 1.0


@pytest.mark.parametrize(("name", "stem"), [
    ("trap 1200ms/ZV", "trap_1200ms_ZV"), ("../etc/passwd", "etc_passwd"), ("...", "recipe"),
    ("Ωmega", "mega")])
def test_file_stem_is_safe(name, stem):
    assert BASE.model_copy(update={"name": name}).file_stem == stem


def test_integrate_is_exact_for_piecewise_linear_acceleration():
    # a = 1 m/s² held: v = t, s = t²/2 exactly at every sample.
    a = np.ones(11)
    s, v = integrate(a, 0.1)
    t = np.arange(11) * 0.1
    assert v == pytest.approx(t, abs=1e-15) and s == pytest.approx(t**2 / 2, abs=1e-15)
    # a = t (a ramp): v = t²/2, s = t³/6.
    s, v = integrate(t, 0.1)
    assert v == pytest.approx(t**2 / 2, abs=1e-15) and s == pytest.approx(t**3 / 6, abs=1e-15)


def test_json_schema_describes_the_format():
    schema = json_schema()
    assert set(schema["required"]) == {"schema", "name", "dt", "s", "v", "a"}
    assert schema["properties"]["schema"]["const"] == SCHEMA_ID
    assert schema["properties"]["s"]["items"]["type"] == "number"
    assert schema["additionalProperties"] is False
    json.dumps(schema)


def test_limits_reject_bad_values_by_name():
    with pytest.raises(ValidationError, match="a_max"):
        Limits(a_max=-1)
    with pytest.raises(ValidationError, match="j_max"):
        Limits(j_max=math.nan)
    with pytest.raises(ValidationError, match="max_samples"):
        Limits(max_samples=10**7)


def test_from_acceleration_integrates_exactly_and_still_validates():
    recipe = Recipe.from_acceleration("a-only", BASE.arrays[2])
    for x, y in zip(recipe.arrays, BASE.arrays, strict=True):
        assert x == pytest.approx(y, abs=1e-12)
    one_way = np.concatenate([[0.0], np.full(50, 1.0), [0.0]])  # never decelerates
    with pytest.raises(ValidationError, match="not at rest at the end"):
        Recipe.from_acceleration("one-way", one_way)
