"""Fixed-time slosh minimisation (goal "slosh") as one sparse QP solved by Clarabel.

The model is linear and exactly discretised, the constraints are linear and J is a convex
quadratic, so the QP's optimum is the global optimum on the grid.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from plans.ocp.errors import SolverError
from plans.ocp.feasibility import (
    calm_gap,
    diagnose,
    min_peak,
    prediction_for,
    reach,
    reach_gap,
)
from plans.ocp.prediction import ModalPrediction
from plans.ocp.problem import OCPProblem
from plans.ocp.program import Outcome
from plans.ocp.result import SolveReport, slosh_cost
from plans.ocp.transcription import EtaBound, add_slosh_cost, motion_of, motion_program

FloatArray = NDArray[np.float64]


def solve_slosh(problem: OCPProblem, n_intervals: int,
                prediction: ModalPrediction | None = None) -> tuple[FloatArray, SolveReport]:
    """Minimise J for a move of the problem's distance in `n_intervals` (accelerations, m/s²).

    Raises InfeasibleError naming the constraint when no motion exists, SolverError when
    Clarabel gives no answer. When the feasible set is so thin that the QP's interior-point
    iterations stall but the min-peak LP still meets eta_max, the LP's motion is returned: it is
    feasible, only not J-optimal, and the report says so.
    """
    prediction = prediction or prediction_for(problem)
    eta = EtaBound.NONE if problem.eta_max is None else EtaBound.LIMIT
    program, layout = motion_program(problem, n_intervals, prediction=prediction, eta=eta)
    add_slosh_cost(program, layout, problem, prediction)
    result = program.solve()
    details = {"n_intervals": n_intervals, "problem_size": layout.n_vars}
    if result.outcome is Outcome.OPTIMAL:
        report = SolveReport("clarabel", result.status, result.iterations, result.solve_time,
                             result.objective, details)
        return motion_of(problem, layout, result.x), report
    reachable = reach_gap(problem, reach(problem, n_intervals)) <= 0
    if reachable and problem.eta_max is not None:
        calm = min_peak(problem, n_intervals, prediction)
        if calm_gap(problem, calm) <= 0:
            details["fallback"] = f"min-peak LP (the slosh QP ended {result.status})"
            return calm.acc, SolveReport("clarabel", calm.result.status,
                                         result.iterations + calm.result.iterations,
                                         result.solve_time + calm.result.solve_time,
                                         slosh_cost(problem, calm.acc), details)
    if result.outcome is Outcome.INFEASIBLE:
        raise diagnose(problem, n_intervals)
    raise SolverError(f"Clarabel stopped on the slosh QP with status {result.status} after "
                      f"{result.iterations} iterations; no recipe emitted")
