"""The recipe: one trial's rest-to-rest motion along the flask axis, on the controller cycle.

A recipe is JSON (`labd.recipe/1`, docs/architecture.md "Formats"). It is validated when it is
built or loaded:
structure first (finite numbers, equal lengths, at rest at both ends), then the `Limits` (the
controller cycle, acceleration, jerk, velocity, workspace, duration, and consistency of s, v and a).
A violation raises a pydantic `ValidationError` whose message names the field, the sample index,
the value and the limit, so a bad recipe never reaches the robot.

Units: s in m (from the trial's start pose, along the configured axis), v in m/s, a in m/s²,
dt and settle_s in s.
"""

from __future__ import annotations

import re
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    JsonValue,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from plans.errors import InputFileError, describe

SCHEMA_ID = "labd.recipe/1"

FloatArray = NDArray[np.float64]


class Limits(BaseModel):
    """Motion limits a recipe must respect; checked at submission and again at the stream layer."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    dt: float = Field(default=0.004, gt=0, le=1.0, allow_inf_nan=False,
                      description="controller cycle (s); a recipe's dt must equal it")
    a_max: float = Field(default=3.0, gt=0, allow_inf_nan=False, description="|a| limit (m/s²)")
    j_max: float = Field(default=100.0, gt=0, allow_inf_nan=False,
                         description="|jerk| limit (m/s³), jerk = Δa/dt between samples")
    v_max: float = Field(default=2.0, gt=0, allow_inf_nan=False, description="|v| limit (m/s)")
    workspace_length: float = Field(default=0.8, gt=0, allow_inf_nan=False,
                                    description="largest |s| from the start pose (m)")
    max_duration: float = Field(default=60.0, gt=0, allow_inf_nan=False,
                                description="longest motion (s)")
    max_samples: int = Field(default=15_001, ge=2, le=250_000,
                             description="most samples in one recipe")
    velocity_tolerance: float = Field(default=1e-3, gt=0, allow_inf_nan=False,
                                      description="allowed |v − ∫a| (m/s)")
    position_tolerance: float = Field(default=1e-4, gt=0, allow_inf_nan=False,
                                      description="allowed |s − ∫v| (m)")
    rest_tolerance: float = Field(default=1e-9, gt=0, allow_inf_nan=False,
                                  description="|s[0]|, |v|, |a| at the ends counted as rest")


DEFAULT_LIMITS = Limits()


MAX_SAMPLES_PARSED = 250_000
"""Longest array a recipe may hold at all (1000 s at 4 ms), bounding what parsing accepts
before the limits are checked; `Limits.max_samples` cannot exceed it."""


def _to_tuple(value: Any) -> Any:
    # Strict validation takes tuples from Python; arrays and lists from generators become one.
    if isinstance(value, np.ndarray):
        return tuple(value.tolist())
    return tuple(value) if isinstance(value, list) else value


Samples = Annotated[
    tuple[Annotated[float, Field(allow_inf_nan=False)], ...],
    BeforeValidator(_to_tuple),
    Field(max_length=MAX_SAMPLES_PARSED),
]


def _violation(field: str, index: int, value: float, limit: str, what: str) -> PydanticCustomError:
    return PydanticCustomError(
        "recipe_limit",
        "{field}[{index}] = {value} {what} ({limit})",
        {"field": field, "index": index, "value": f"{value:.6g}", "what": what, "limit": limit},
    )


class Recipe(BaseModel):
    """One trial's motion. Build it with `Recipe.from_arrays` or load it with `Recipe.load`.

    Limits other than the defaults come in through the validation context:
    `Recipe.model_validate(data, context={"limits": limits})`.
    """

    # Strict: a number written as a string, or a boolean, is malformed, not coerced.
    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True, strict=True)

    schema_id: Literal["labd.recipe/1"] = Field(alias="schema")
    name: str = Field(min_length=1, max_length=120, pattern=r"^[^\x00-\x1f\x7f]+$")
    dt: float = Field(gt=0, allow_inf_nan=False, description="sample period (s)")
    s: Samples = Field(description="position along the flask axis from the start pose (m)")
    v: Samples = Field(description="velocity (m/s)")
    a: Samples = Field(description="acceleration (m/s²)")
    settle_s: float = Field(default=1.0, ge=0, le=60, allow_inf_nan=False,
                            description="recording time after the motion ends (s)")
    meta: dict[str, JsonValue] = Field(default_factory=dict, description="provenance")

    @model_validator(mode="before")
    @classmethod
    def _says_its_format(cls, data: Any) -> Any:
        # Required, and said plainly: a document that does not name its format may be anything
        # (another tool's JSON, a future version), so it is refused rather than guessed at.
        if isinstance(data, dict) and "schema" not in data and "schema_id" not in data:
            raise PydanticCustomError(
                "recipe_schema_missing",
                "a recipe must name its format: add \"schema\": \"{schema}\"",
                {"schema": SCHEMA_ID})
        return data

    @field_validator("meta")
    @classmethod
    def _finite_meta(cls, meta: dict[str, JsonValue]) -> dict[str, JsonValue]:
        _check_json_finite(meta, "meta")
        return meta

    @model_validator(mode="after")
    def _check(self, info: ValidationInfo) -> Recipe:
        limits = (info.context or {}).get("limits", DEFAULT_LIMITS)
        check_limits(self, limits)
        return self

    @classmethod
    def from_arrays(
        cls,
        name: str,
        s: ArrayLike,
        v: ArrayLike,
        a: ArrayLike,
        *,
        dt: float = DEFAULT_LIMITS.dt,
        settle_s: float = 1.0,
        meta: dict[str, JsonValue] | None = None,
        limits: Limits = DEFAULT_LIMITS,
    ) -> Recipe:
        """Build and validate a recipe from sampled s (m), v (m/s) and a (m/s²)."""
        data = {"schema": SCHEMA_ID, "name": name, "dt": dt, "s": np.asarray(s, dtype=float),
                "v": np.asarray(v, dtype=float), "a": np.asarray(a, dtype=float),
                "settle_s": settle_s, "meta": meta or {}}
        return cls.model_validate(data, context={"limits": limits})

    @classmethod
    def from_acceleration(
        cls,
        name: str,
        a: ArrayLike,
        *,
        settle_s: float = 1.0,
        meta: dict[str, JsonValue] | None = None,
        limits: Limits = DEFAULT_LIMITS,
    ) -> Recipe:
        """Build and validate a recipe from accelerations (m/s²) on the controller grid
        `limits.dt`; s and v are their exact integrals from rest (`integrate`)."""
        acc = np.asarray(a, dtype=float)
        s, v = integrate(acc, limits.dt)
        return cls.from_arrays(name, s, v, acc, dt=limits.dt, settle_s=settle_s, meta=meta,
                               limits=limits)

    @classmethod
    def load(cls, path: str | Path, limits: Limits = DEFAULT_LIMITS) -> Recipe:
        """Read and validate a recipe JSON file; raises InputFileError naming the file (and the
        line, for a file that is not JSON) and every bad field."""
        path = Path(path)
        try:
            return cls.model_validate_json(path.read_bytes(), context={"limits": limits})
        except ValidationError as exc:
            raise InputFileError(path, describe(exc)) from None

    def save(self, path: str | Path) -> Path:
        """Write the recipe as JSON; returns the path."""
        path = Path(path)
        path.write_text(self.to_json() + "\n")
        return path

    def to_json(self) -> str:
        return self.model_dump_json(by_alias=True)

    @cached_property
    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(s, v, a) as read-only float64 arrays."""
        out = tuple(np.array(x, dtype=np.float64) for x in (self.s, self.v, self.a))
        for arr in out:
            arr.flags.writeable = False
        return out  # type: ignore[return-value]

    @property
    def n_samples(self) -> int:
        return len(self.s)

    @property
    def duration(self) -> float:
        """Motion time from the first to the last sample (s)."""
        return (self.n_samples - 1) * self.dt

    @property
    def distance(self) -> float:
        """Net displacement s[-1] (m)."""
        return self.s[-1]

    @property
    def file_stem(self) -> str:
        """The name made safe for a file name: never empty, never `.`/`..`, no leading `-`."""
        return re.sub(r"[^A-Za-z0-9._-]+", "_", self.name).strip("._-") or "recipe"

    def mirrored(self) -> Recipe:
        """The same motion reversed in direction (s, v, a negated), for alternating campaigns."""
        s, v, a = self.arrays
        meta = {**self.meta, "mirrored": not bool(self.meta.get("mirrored", False))}
        # A fresh model, not model_copy: a copy would carry the cached `arrays` of the original.
        fields = {**self.model_dump(), "s": tuple((-s).tolist()), "v": tuple((-v).tolist()),
                  "a": tuple((-a).tolist()), "meta": meta}
        return type(self).model_construct(**fields)


def _check_json_finite(value: JsonValue, path: str) -> None:
    """Reject NaN and ±inf anywhere in free-form JSON: JSON has no such numbers."""
    if isinstance(value, float) and not np.isfinite(value):
        raise ValueError(f"{path} = {value} is not a finite number")
    if isinstance(value, dict):
        for key, item in value.items():
            _check_json_finite(item, f"{path}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _check_json_finite(item, f"{path}[{i}]")


def json_schema() -> dict[str, Any]:
    """The recipe's JSON Schema, as `labd plan schema` prints it."""
    return Recipe.model_json_schema(by_alias=True)


def check_limits(recipe: Recipe, limits: Limits) -> None:
    """Raise PydanticCustomError on the first structural or limit violation of `recipe`."""
    n = len(recipe.s)
    if len(recipe.v) != n or len(recipe.a) != n:
        raise PydanticCustomError(
            "recipe_shape", "s, v and a must have equal lengths, got {ns}, {nv} and {na}",
            {"ns": n, "nv": len(recipe.v), "na": len(recipe.a)})
    if n < 2:
        raise PydanticCustomError("recipe_shape", "a recipe needs at least 2 samples, got {n}",
                                  {"n": n})
    if n > limits.max_samples:
        raise PydanticCustomError(
            "recipe_limit", "recipe has {n} samples, more than max_samples = {limit}",
            {"n": n, "limit": limits.max_samples})
    if not np.isclose(recipe.dt, limits.dt, rtol=1e-9, atol=0):
        raise PydanticCustomError(
            "recipe_limit", "dt = {dt} s must equal the controller cycle {cycle} s",
            {"dt": recipe.dt, "cycle": limits.dt})
    duration = (n - 1) * recipe.dt
    if duration > limits.max_duration * (1 + 1e-12):
        raise PydanticCustomError(
            "recipe_limit", "duration {duration} s exceeds max_duration = {limit} s",
            {"duration": f"{duration:.3f}", "limit": limits.max_duration})

    s, v, a = (np.asarray(x) for x in (recipe.s, recipe.v, recipe.a))
    rest = limits.rest_tolerance
    for field, arr in (("s", s[:1]), ("v", v[[0, -1]]), ("a", a[[0, -1]])):
        bad = np.flatnonzero(np.abs(arr) > rest)
        if bad.size:
            index = 0 if bad[0] == 0 else n - 1
            raise _violation(field, index, float(arr[bad[0]]), f"|{field}| ≤ {rest:g}",
                             "is not at rest at the start" if index == 0 else
                             "is not at rest at the end")

    jerk = np.diff(a) / recipe.dt
    _check_bound("a", a, limits.a_max, "a_max", "m/s²")
    _check_bound("jerk", jerk, limits.j_max, "j_max", "m/s³", index_offset=1)
    _check_bound("v", v, limits.v_max, "v_max", "m/s")
    _check_bound("s", s, limits.workspace_length, "workspace_length", "m")

    dt = recipe.dt
    v_from_a = np.concatenate([[0.0], np.cumsum(0.5 * dt * (a[1:] + a[:-1]))])
    _check_consistent("v", v, v_from_a, "a", limits.velocity_tolerance, "velocity_tolerance",
                      "m/s")
    s_from_v = np.concatenate([[0.0], np.cumsum(_position_steps(v, a, dt))])
    _check_consistent("s", s, s_from_v, "v", limits.position_tolerance, "position_tolerance", "m")


def integrate(a: ArrayLike, dt: float) -> tuple[FloatArray, FloatArray]:
    """Position s (m) and velocity v (m/s) from rest for accelerations `a` (m/s²) every `dt` s.

    The acceleration is linear between samples (first-order hold, as the model simulates it and
    the controller interpolates it). Then ∫a is exact by the trapezoid rule and ∫v by the
    trapezoid rule plus its cubic correction: the same rules `check_limits` applies, so a profile
    built from its acceleration is consistent to rounding.
    """
    acc = np.asarray(a, dtype=np.float64)
    v = np.concatenate([[0.0], np.cumsum(0.5 * dt * (acc[1:] + acc[:-1]))])
    s = np.concatenate([[0.0], np.cumsum(_position_steps(v, acc, dt))])
    return s, v


def _position_steps(v: FloatArray, a: FloatArray, dt: float) -> FloatArray:
    # ∫ over one sample of v(t) whose derivative a is linear: trapezoid plus the cubic term.
    return 0.5 * dt * (v[1:] + v[:-1]) + dt**2 / 12 * (a[:-1] - a[1:])


def _check_bound(field: str, values: FloatArray, bound: float, name: str, unit: str, *,
                 index_offset: int = 0) -> None:
    # Written as "not within" so that a NaN from an overflow counts as a violation too.
    over = np.flatnonzero(~(np.abs(values) <= bound * (1 + 1e-9)))
    if over.size:
        i = int(over[0])
        raise _violation(field, i + index_offset, float(values[i]), f"{name} = {bound:g} {unit}",
                         "exceeds the limit")


def _check_consistent(field: str, values: FloatArray, integral: FloatArray, source: str,
                      tolerance: float, name: str, unit: str) -> None:
    with np.errstate(invalid="ignore", over="ignore"):
        off = np.flatnonzero(~(np.abs(values - integral) <= tolerance * (1 + 1e-9)))
    if off.size:
        i = int(off[0])
        raise PydanticCustomError(
            "recipe_limit",
            "{field}[{index}] = {value} differs from the integral of {source}, {integral}, by "
            "more than {name} = {tolerance} {unit}",
            {"field": field, "index": i, "value": f"{values[i]:.6g}", "source": source,
             "integral": f"{integral[i]:.6g}", "name": name, "tolerance": f"{tolerance:g}",
             "unit": unit})
