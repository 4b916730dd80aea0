"""Time-optimal planning (goal "time"): the fewest samples in which every constraint can hold.

First the fewest intervals the motion limits need to cover the distance (the jerk-limited
time-optimal bound), then, with eta_max, the fewest in which the min-peak LP meets it; both are
bisections over always-feasible LPs (`plans.ocp.feasibility`), so the duration found is the
global optimum on the grid. The motion emitted at that duration is the slosh QP's optimum, which
picks the calmest among the fastest motions.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pydantic import JsonValue

from plans.ocp.feasibility import (
    Probe,
    calm_gap,
    min_peak,
    prediction_for,
    shortest_calm,
    shortest_reach,
)
from plans.ocp.fixed_time import solve_slosh
from plans.ocp.problem import OCPProblem
from plans.ocp.result import SolveReport

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Shortest:
    """N* (`n_intervals`), the kinematic bound N_kin, and the probes that prove both."""

    n_intervals: int
    n_kinematic: int
    reach_probes: list[Probe]
    calm_probes: list[Probe]

    def one_sample_shorter(self) -> dict[str, float]:
        """The evidence that N* − 1 fails: its reach (m) or its min peak (m), when probed."""
        evidence: dict[str, float] = {}
        for key, probes in (("reach_one_sample_shorter_m", self.reach_probes),
                            ("min_peak_one_sample_shorter_m", self.calm_probes)):
            for p in probes:
                if p.n_intervals == self.n_intervals - 1:
                    evidence[key] = p.value
        return evidence


def shortest_intervals(problem: OCPProblem) -> Shortest:
    """The fewest intervals in which every constraint can hold (global on the grid)."""
    kinematic, reach_probes = shortest_reach(problem)
    n_kin = kinematic.n_intervals
    if problem.eta_max is None:
        return Shortest(n_kin, n_kin, reach_probes, [])
    prediction = prediction_for(problem)
    first = min_peak(problem, n_kin, prediction)
    if calm_gap(problem, first) <= 0:
        return Shortest(n_kin, n_kin, reach_probes, [first])
    calm, calm_probes = shortest_calm(problem, n_kin, prediction)
    return Shortest(calm.n_intervals, n_kin, reach_probes, [first, *calm_probes])


def solve_time_optimal(problem: OCPProblem) -> tuple[FloatArray, SolveReport]:
    """The time-optimal motion (accelerations, m/s²) and its report; objective = T (s)."""
    start = time.perf_counter()
    best = shortest_intervals(problem)
    a, final = solve_slosh(problem, best.n_intervals)
    elapsed = time.perf_counter() - start
    probes = best.reach_probes + best.calm_probes
    dt = problem.dt
    details: dict[str, JsonValue] = {
        "n_intervals": best.n_intervals,
        "kinematic_bound_s": best.n_kinematic * dt,
        "convex_solves": len(probes) + 1,
        **best.one_sample_shorter(),
        **{k: v for k, v in final.details.items() if k == "fallback"},
    }
    iterations = final.iterations + sum(p.result.iterations for p in probes)
    return a, SolveReport("clarabel (bisection over LPs)", final.status, iterations, elapsed,
                          best.n_intervals * dt, details)
