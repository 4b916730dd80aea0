"""The campaign option `learn = {...}`: repeat one motion and learn from each trial.

Kept apart from `plans.ilc` (which plans, and so loads the convex solvers) so that a campaign can
be read and validated anywhere, the API's boundary and the CLI included.
"""

from __future__ import annotations

from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator


class LearnSpec(BaseModel):
    """The campaign option `learn = {...}`: what to learn, for which limit, with how many trials.

    `band` is the accepted fraction below eta_max: the loop has converged when the measured peak
    lies in [(1 − band)·eta_max, eta_max]. `eta_max` and `distance` in m; `duration` (s) is
    required for target "slosh" only; `settle` (s) is the window after the motion that eta_max
    also bounds, and that each trial records for the loop to learn from. `correction` is how a
    trial corrects the next plan: "model" (the default) fits the model to the trials and plans
    on the fit; "limit" (target "time" only) keeps the model and tightens the limit it plans
    for.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    target: Literal["time", "slosh"] = "time"
    eta_max: float = Field(default=0.005, gt=0, le=0.05, allow_inf_nan=False)
    trials: int = Field(default=5, ge=1, le=50)
    band: float = Field(default=0.05, gt=0, lt=1, allow_inf_nan=False)
    distance: float = Field(default=0.6, gt=0, le=2.0, allow_inf_nan=False)
    duration: float | None = Field(default=None, gt=0, le=60, allow_inf_nan=False)
    settle: float = Field(default=1.0, ge=0, le=60, allow_inf_nan=False)
    correction: Literal["limit", "model"] | None = None

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        if self.target == "slosh" and self.duration is None:
            raise ValueError("learn.duration is required for target 'slosh'")
        if self.target == "time" and self.duration is not None:
            raise ValueError("learn.duration must not be given for target 'time'")
        if self.target == "slosh" and self.correction == "limit":
            raise ValueError("learn.correction 'limit' needs target 'time' (a slosh plan at a "
                             "fixed duration has no limit to move)")
        return self

    @property
    def method(self) -> str:
        """The correction used: "model" unless set. For the time goal it measured within 3 % of
        the shortest calm duration through the daemon, where "limit", whose plans stay the
        nominal model's motions, lands 4 % above it."""
        return self.correction or "model"
