"""Hybrid control (seed §4.4): optimise a motion shorter by the shaper's delay, then apply ZV.

The shaper (`plans.shaping.zv` on the first mode) lengthens a motion by its delay, n samples on
the grid. The inner problem is therefore planned with n fewer samples, so that the shaped motion
meets the requested duration exactly (goal slosh), or is the inner time-optimum plus the delay
(goal time). Shaping keeps every constraint, which is why the inner problem needs no new ones:

- a shaper's amplitudes are non-negative and sum to 1, so the shaped a, jerk and v are convex
  combinations of the inner ones and stay within the limits, and the distance is unchanged;
- the model is linear and time-invariant on the grid, so the shaped η is the same combination of
  delayed copies of the inner η: |η_shaped| ≤ eta_max wherever the inner |η| ≤ eta_max. The inner
  settle window is lengthened by the delay, so it covers the shaped motion's whole settle window.

The η bound is thus conservative for the shaped motion (the shaper lowers peaks further); the
recipe is re-simulated and verified as every other planner result is.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from plans.ocp.errors import InfeasibleError
from plans.ocp.fixed_time import solve_slosh
from plans.ocp.problem import Goal, OCPProblem
from plans.ocp.result import SolveReport
from plans.ocp.time_optimal import solve_time_optimal
from plans.shaping import Shaper, shape_signal, zv

FloatArray = NDArray[np.float64]


def first_mode_zv(problem: OCPProblem) -> Shaper:
    """The ZV shaper of the model's first mode (seed Eq. 13)."""
    return zv(float(problem.model.omega[0]), float(problem.model.zeta[0]))


def solve_hybrid(problem: OCPProblem) -> tuple[FloatArray, SolveReport]:
    """The shaped motion (accelerations, m/s²) and the inner solve's report."""
    shaper = first_mode_zv(problem)
    offsets, _ = shaper.on_grid(problem.dt)
    delay = offsets[-1]
    inner = problem.model_copy(update={"hybrid": None,
                                       "settle": problem.settle + delay * problem.dt})
    if problem.goal is Goal.TIME:
        acc, report = solve_time_optimal(inner)
    else:
        n_inner = problem.n_intervals - delay
        if n_inner < 2:
            raise InfeasibleError(
                f"duration = {problem.duration:g} s is shorter than the ZV delay "
                f"{delay * problem.dt:g} s plus two samples", constraint="duration")
        inner = inner.model_copy(update={"duration": n_inner * problem.dt})
        acc, report = solve_slosh(inner, n_inner)
    shaped = shape_signal(acc, problem.dt, shaper)
    details = {**report.details, "shaper": shaper.describe(problem.dt),
               "base_duration": (len(acc) - 1) * problem.dt}
    return shaped, SolveReport(f"{report.solver} + zv", report.status, report.iterations,
                               report.solve_time, report.objective, details)
