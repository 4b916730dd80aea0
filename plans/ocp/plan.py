"""One entry point: an `OCPProblem` in, a verified `Recipe` out."""

from __future__ import annotations

from plans.ocp.fixed_time import solve_slosh
from plans.ocp.mixing import solve_mixing
from plans.ocp.problem import Goal, OCPProblem
from plans.ocp.result import to_recipe
from plans.ocp.time_optimal import solve_time_optimal
from plans.recipe import Recipe


def plan(problem: OCPProblem, name: str | None = None) -> Recipe:
    """Solve `problem` and return its recipe (see `plans.ocp` for the goals and solvers).

    Raises InfeasibleError (naming the constraint) or SolverError; never returns a recipe
    that breaks a constraint.
    """
    if problem.goal is Goal.TIME:
        acc, report = solve_time_optimal(problem)
    elif problem.goal is Goal.MIXING:
        acc, report = solve_mixing(problem)
    else:
        acc, report = solve_slosh(problem, problem.n_intervals)
    return to_recipe(problem, acc, report, name)
