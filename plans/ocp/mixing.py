"""Mixing maximisation (goal "mixing"): the fastest free-surface motion that keeps |η| ≤ η_lim.

The objective, the mean of (η̇/(ω₁η_ref))² over the motion, is convex, and maximising it is not a
convex problem. The seed's two passes:

1. a convex pass (Clarabel): maximise the objective's tangent at a resonant reference,
   Σ r_k·η̇_k with r_k = sin(ω_d t_k) on the first mode, under every constraint. Because a convex
   function lies above its tangents, this is one minorise-maximise step: its optimum is feasible
   and already rocks the liquid at resonance up to the η bound;
2. a refinement (IPOPT, multiple shooting on the exact model) of the true objective from there,
   which converges to a local maximum (a KKT point); no global guarantee is claimed.

The jerk term of `CostWeights` regularises both passes (it keeps the refined motion smooth).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from plans.ocp.dynamics import ShootingDynamics
from plans.ocp.errors import SolverError
from plans.ocp.feasibility import diagnose, prediction_for
from plans.ocp.problem import OCPProblem
from plans.ocp.program import Outcome
from plans.ocp.result import SolveReport, mixing_rate
from plans.ocp.shooting import MultipleShooting
from plans.ocp.transcription import EtaBound, difference, motion_program, place

FloatArray = NDArray[np.float64]


def resonant_pass(problem: OCPProblem) -> tuple[FloatArray, SolveReport]:
    """Pass 1: the convex tangent problem around a first-mode resonant reference."""
    n, dt = problem.n_intervals, problem.dt
    prediction = prediction_for(problem)
    program, layout = motion_program(problem, n, prediction=prediction, eta=EtaBound.LIMIT)
    model = problem.model
    omega_d = model.omega[0] * np.sqrt(1 - model.zeta[0] ** 2)
    reference = np.sin(omega_d * np.arange(n + 1) * dt)
    gradient = np.zeros(layout.n_vars)
    gradient[layout.xi] = -(reference[:, None] * prediction.rate_row[None, :]).ravel() / (n + 1)
    program.minimise_linear(gradient)
    jerk = place(difference(n + 1) / (dt * problem.limits.j_max), layout.a, layout.n_vars)
    program.minimise_quadratic(2 * problem.weights.jerk * dt * (jerk.T @ jerk))
    result = program.solve()
    if result.outcome is Outcome.INFEASIBLE:
        raise diagnose(problem, n)
    if result.outcome is not Outcome.OPTIMAL:
        raise SolverError(f"Clarabel stopped on the mixing warm start with status "
                      f"{result.status}; no recipe emitted")
    return result.x[layout.a], SolveReport("clarabel", result.status, result.iterations,
                                           result.solve_time, result.objective)


def mixing_objective(nlp: MultipleShooting) -> ca.MX:
    """−mean((η̇/(ω₁η_ref))²) over the motion, plus the jerk regulariser (to minimise)."""
    motion_rate = nlp.rate[: nlp.n_intervals + 1]
    dt, w = nlp.problem.dt, nlp.problem.weights
    return -ca.sumsqr(motion_rate) / (nlp.n_intervals + 1) + w.jerk * dt * ca.sumsqr(nlp.jerk)


def solve_mixing(problem: OCPProblem) -> tuple[FloatArray, SolveReport]:
    """Both passes; the report's objective is the achieved mean normalised rate² (larger is
    more mixing), and its details keep the warm start's value beside it."""
    warm, first = resonant_pass(problem)
    dynamics = ShootingDynamics.exact_msd(prediction_for(problem))
    nlp = MultipleShooting(problem, problem.n_intervals, dynamics)
    acc, refined = nlp.solve(mixing_objective(nlp), warm,
                             solver_name="clarabel warm start + ipopt (multiple shooting)")
    details = {**refined.details, "warm_start_rate": mixing_rate(problem, warm),
               "warm_start_iterations": first.iterations,
               "warm_start_time_s": first.solve_time}
    return acc, SolveReport(refined.solver, refined.status, first.iterations + refined.iterations,
                            first.solve_time + refined.solve_time, mixing_rate(problem, acc),
                            details)
