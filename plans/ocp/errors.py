"""Why a planner returned no recipe: the request is infeasible, or the solver failed.

Both derive from ValueError so that a command-line front end reports them as bad input without a
traceback. Neither is ever raised after a recipe has been emitted: a planner either returns a
recipe that satisfies every constraint or raises one of these.
"""

from __future__ import annotations


class PlanningError(ValueError):
    """A planner could not produce a recipe that satisfies every constraint."""


class InfeasibleError(PlanningError):
    """No motion satisfies the constraints; `constraint` names the one that makes it so.

    `constraint` is "eta_max" (the wave-height limit is too small for the duration), "limits"
    (a_max, j_max, v_max or the workspace cannot cover the distance in the duration) or
    "duration" (a hybrid plan shorter than its shaper's delay).
    """

    def __init__(self, message: str, *, constraint: str) -> None:
        super().__init__(message)
        self.constraint = constraint


class SolverError(PlanningError):
    """The solver stopped without a trustworthy answer, or its answer failed re-verification."""
