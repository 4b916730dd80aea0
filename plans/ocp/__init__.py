"""Optimal control of sloshing (seed §3.2): time-optimal, fixed-time slosh minimisation, mixing
maximisation, and the hybrid with ZV input shaping.

The MSD model is linear and discretised exactly (first-order hold on the 4 ms grid), so the
time-optimal and slosh problems are convex and are solved to their global optimum on the grid:
the slosh goal as one sparse QP (Clarabel), the time goal by bisection on the number of samples
over always-feasible LPs, and the hybrid by optimising through the ZV shaper's convolution.
Mixing is non-convex and is refined by CasADi + IPOPT (multiple shooting) from a convex warm
start; the same shooting solver takes any CasADi-expressible or wrapped black-box dynamics. The
seed's own method, single shooting with RK4 and IPOPT, is kept as the baseline.

    from plans.ocp import OCPProblem, plan
    recipe = plan(OCPProblem(goal="time", distance=0.6, eta_max=0.005))

Modules: `problem` (the validated request), `prediction` (exact linear maps), `program`
(Clarabel), `transcription` (the sparse convex program), `feasibility` (reach and min-peak
probes, bisection), `fixed_time`, `time_optimal`, `hybrid`, `dynamics` and `shooting` (CasADi),
`mixing`, `baseline` (the seed's method), `result` (verification and the Recipe), `plan`.
"""

from typing import TYPE_CHECKING, Any

from plans.ocp.errors import InfeasibleError, PlanningError, SolverError
from plans.ocp.problem import CostWeights, Goal, OCPProblem

if TYPE_CHECKING:
    from plans.ocp.plan import plan


def __getattr__(name: str) -> Any:
    # `plan` brings the solvers (Clarabel, CasADi, scipy.sparse), a second of imports: it loads
    # on first use, so describing a problem or listing the goals (every `labd` command builds
    # its parser with them) does not pay for it.
    if name == "plan":
        from plans.ocp.plan import plan as planner

        globals()["plan"] = planner  # the import just bound the submodule to this name
        return planner
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["CostWeights", "Goal", "InfeasibleError", "OCPProblem", "PlanningError",
           "SolverError", "plan"]
