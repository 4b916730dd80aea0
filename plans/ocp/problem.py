"""The optimal-control request: goal, distance, duration, wave-height limit, weights, model.

Validated at the boundary (pydantic), so a planner never starts on a request it cannot honour.
Units are SI: m, s, m/s², and the weights are dimensionless (each cost term is normalised, see
`CostWeights`).
"""

from __future__ import annotations

from enum import StrEnum
from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from plans.models import EXAMPLE_TANK, MSDModel
from plans.recipe import Limits

ETA_REFERENCE = 0.005
"""Wave height (m) that normalises the slosh terms of J when the problem sets no eta_max."""


class Goal(StrEnum):
    """What the planner optimises (seed §3.2)."""

    TIME = "time"
    """Shortest duration that satisfies every constraint."""
    SLOSH = "slosh"
    """Fixed duration; minimise the weighted slosh/rate/jerk cost J."""
    MIXING = "mixing"
    """Fixed duration; maximise the free-surface displacement rate while |η| ≤ eta_max."""


class CostWeights(BaseModel):
    """Weights of the seed's multi-objective cost J (s, since each integrand is dimensionless).

    J = ∫ [eta·(η/η_ref)² + eta_rate·(η̇/(ω₁η_ref))² ] dt over the motion and the settle window
      + ∫ jerk·(j/j_max)² dt over the motion,
    with η_ref = eta_max (or ETA_REFERENCE when unset) and ω₁ the first mode's frequency.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    eta: float = Field(default=1.0, ge=0, allow_inf_nan=False)
    eta_rate: float = Field(default=0.1, ge=0, allow_inf_nan=False)
    jerk: float = Field(default=1e-3, ge=0, allow_inf_nan=False)

    @model_validator(mode="after")
    def _not_all_zero(self) -> Self:
        if self.eta + self.eta_rate + self.jerk == 0:
            raise ValueError("weights: at least one of eta, eta_rate, jerk must be positive")
        return self


class OCPProblem(BaseModel):
    """A rest-to-rest move of `distance` (m) along the flask axis, planned on `limits.dt`.

    `duration` (s) is required for the slosh and mixing goals and must be left out for the time
    goal. `eta_max` (m) bounds |η| over the motion and over the `settle` window (s) after it;
    None drops the bound (not allowed for mixing, which would then be unbounded). `hybrid = "zv"`
    plans a shorter motion and applies a ZV shaper so that the total meets the duration.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    goal: Goal
    distance: float = Field(default=0.6, allow_inf_nan=False)
    duration: float | None = Field(default=None, gt=0, allow_inf_nan=False)
    eta_max: float | None = Field(default=0.005, gt=0, allow_inf_nan=False)
    settle: float = Field(default=1.0, ge=0, le=60, allow_inf_nan=False)
    weights: CostWeights = CostWeights()
    hybrid: Literal["zv"] | None = None
    limits: Limits = Limits()
    model: MSDModel = MSDModel(tank=EXAMPLE_TANK)

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        lim = self.limits
        if self.distance == 0:
            raise ValueError("distance must be non-zero (a rest-to-rest move of 0 m is no move)")
        if abs(self.distance) > lim.workspace_length:
            raise ValueError(f"|distance| = {abs(self.distance):g} m exceeds "
                             f"workspace_length = {lim.workspace_length:g} m")
        if self.goal is Goal.TIME and self.duration is not None:
            raise ValueError("duration must not be given for goal 'time' (it is the result)")
        if self.goal is not Goal.TIME and self.duration is None:
            raise ValueError(f"duration is required for goal '{self.goal}'")
        if self.goal is Goal.MIXING and self.eta_max is None:
            raise ValueError("eta_max is required for goal 'mixing' (the rate is unbounded "
                             "without it)")
        if self.goal is Goal.MIXING and self.hybrid is not None:
            raise ValueError("hybrid shaping is not offered for goal 'mixing': a ZV shaper "
                             "cancels the resonance that mixing maximises")
        if self.duration is not None:
            samples = self.duration / lim.dt
            if abs(samples - round(samples)) > 1e-6:
                raise ValueError(f"duration = {self.duration:g} s must be a multiple of "
                                 f"dt = {lim.dt:g} s")
            if round(samples) < 2:
                raise ValueError(f"duration = {self.duration:g} s is shorter than two samples")
            if self.duration > lim.max_duration:
                raise ValueError(f"duration = {self.duration:g} s exceeds "
                                 f"max_duration = {lim.max_duration:g} s")
        return self

    @property
    def dt(self) -> float:
        """Sample period (s): the controller cycle."""
        return self.limits.dt

    @property
    def n_intervals(self) -> int:
        """Samples in the motion minus one, N = duration/dt (requires a duration)."""
        if self.duration is None:
            raise ValueError(f"goal '{self.goal}' has no fixed duration")
        return round(self.duration / self.dt)

    @property
    def settle_samples(self) -> int:
        """Samples in the settle window after the motion, S = settle/dt."""
        return round(self.settle / self.dt)

    @property
    def eta_reference(self) -> float:
        """η_ref (m) that normalises the slosh terms: eta_max, or ETA_REFERENCE without one."""
        return self.eta_max if self.eta_max is not None else ETA_REFERENCE

    @property
    def max_intervals(self) -> int:
        """The longest motion the limits allow, in intervals."""
        lim = self.limits
        return min(lim.max_samples - 1, int(lim.max_duration / lim.dt + 1e-9))
