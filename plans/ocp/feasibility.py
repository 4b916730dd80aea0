"""Feasibility on the grid, asked as always-feasible convex programs.

Instead of handing the solver a possibly infeasible program and trusting its infeasibility
certificate near the boundary, each question is asked as an optimisation that always has a
solution, and the answer is compared with the requirement:

- `reach(N)`: the farthest the motion limits can carry the flask in N intervals and stop (LP).
  The reachable terminal positions form an interval symmetric about 0 (the set is convex and
  a ↦ −a maps it to itself), so D is reachable iff |D| ≤ reach(N).
- `min_peak(N)`: the smallest max|η| over the motion and the settle window that any move of D in
  N intervals can have (LP). η_lim is achievable iff min_peak(N) ≤ η_lim.

Both improve monotonically with N: a move in N intervals, delayed by one sample at rest, is a
move in N+1 intervals with the same η (shifted) and the same limits. So the shortest feasible N
is found by bisection, and it is the global optimum on the grid.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from plans.ocp import hybrid
from plans.ocp.errors import InfeasibleError, PlanningError, SolverError
from plans.ocp.prediction import ModalPrediction
from plans.ocp.problem import OCPProblem
from plans.ocp.program import Outcome, ProgramResult
from plans.ocp.transcription import LIMIT_MARGIN, EtaBound, motion_of, motion_program

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Probe:
    """One answered question: the value found at `n_intervals`, the motion that attains it
    (accelerations, m/s²) and the solve behind it."""

    n_intervals: int
    value: float
    acc: FloatArray
    result: ProgramResult


def prediction_for(problem: OCPProblem) -> ModalPrediction:
    """The problem's model, discretised and scaled for the convex programs."""
    return ModalPrediction.from_model(problem.model, problem.dt, problem.eta_reference)


def _checked(result: ProgramResult, what: str) -> ProgramResult:
    if result.outcome is not Outcome.OPTIMAL:
        raise SolverError(f"Clarabel could not solve the {what} program: status "
                          f"{result.status} after {result.iterations} iterations")
    return result


def reach(problem: OCPProblem, n_intervals: int) -> Probe:
    """How far (m, ≥ 0) the limits can move the flask, rest to rest, in `n_intervals`."""
    program, layout = motion_program(problem, n_intervals, prediction=None, eta=EtaBound.NONE,
                                     fixed_distance=False)
    gradient = np.zeros(layout.n_vars)
    gradient[layout.s.stop - 1] = -1.0
    program.minimise_linear(gradient)
    result = _checked(program.solve(), "reach")
    return Probe(n_intervals, -result.objective, motion_of(problem, layout, result.x), result)


def min_peak(problem: OCPProblem, n_intervals: int,
             prediction: ModalPrediction | None = None) -> Probe:
    """The smallest achievable max|η| (m) over motion and settle window in `n_intervals`.

    Requires the distance to be reachable in `n_intervals` (check `reach` first).
    """
    prediction = prediction or prediction_for(problem)
    program, layout = motion_program(problem, n_intervals, prediction=prediction,
                                     eta=EtaBound.PEAK)
    gradient = np.zeros(layout.n_vars)
    gradient[layout.peak] = 1.0
    program.minimise_linear(gradient)
    result = _checked(program.solve(), "min-peak")
    return Probe(n_intervals, result.objective * prediction.eta_ref,
                 motion_of(problem, layout, result.x), result)


def reach_gap(problem: OCPProblem, probe: Probe) -> float:
    """How far (m) the reach falls short of the distance; ≤ 0 means reachable."""
    return abs(problem.distance) - probe.value


def calm_gap(problem: OCPProblem, probe: Probe) -> float:
    """log(min peak / tightened eta_max); ≤ 0 means eta_max can be met."""
    if problem.eta_max is None:
        raise ValueError("calm_gap needs a problem with eta_max")
    return float(np.log(probe.value / (problem.eta_max * (1.0 - LIMIT_MARGIN))))


def shortest(ask: Callable[[int], Probe], gap: Callable[[Probe], float], low: int, high: int,
             first_step: int = 1) -> tuple[Probe, list[Probe]]:
    """The smallest N in (low, high] with gap(ask(N)) ≤ 0, for gap non-increasing in N.

    `low` is known to fail (or is a floor). The search first grows a step from `low` until a
    probe passes, then closes the bracket [fail, pass] to adjacent samples. Inside the bracket it
    guesses by interpolating the gap linearly and also probes the guess's neighbour towards the
    other end, so a good guess closes the bracket in two probes; after two such rounds it falls
    back to plain bisection, which bounds the work. Returns the passing probe and every probe
    made. Raises LookupError if even `high` fails.
    """
    probes: list[Probe] = []

    def probe_at(n: int) -> tuple[Probe, float]:
        p = ask(n)
        probes.append(p)
        return p, gap(p)

    lo, lo_gap, step = low, None, max(1, first_step)
    while True:
        n = min(lo + step, high)
        passing, hi_gap = probe_at(n)
        if hi_gap <= 0:
            hi = n
            break
        if n == high:
            raise LookupError(high)
        lo, lo_gap, step = n, hi_gap, step * 2

    def narrow(n: int) -> bool:
        """Probe n inside the bracket and move the matching end; True if n passed."""
        nonlocal passing, lo, lo_gap, hi, hi_gap
        p, g = probe_at(n)
        if g <= 0:
            passing, hi, hi_gap = p, n, g
            return True
        lo, lo_gap = n, g
        return False

    rounds = 0
    while hi - lo > 1:
        rounds += 1
        if lo_gap is None or rounds > 2:
            narrow((lo + hi) // 2)
            continue
        guess = lo + round((hi - lo) * lo_gap / (lo_gap - hi_gap))
        passed = narrow(min(max(guess, lo + 1), hi - 1))
        # A good guess lands beside the boundary; its neighbour across then closes the bracket.
        neighbour = hi - 1 if passed else lo + 1
        if lo < neighbour < hi:
            narrow(neighbour)
    return passing, probes


def jerk_limited_time(problem: OCPProblem) -> float:
    """The continuous-time optimum (s) for the distance under v_max, a_max and j_max alone.

    The classic rest-to-rest S-curve: jerk ±j_max, acceleration saturating at a_max if the peak
    velocity allows, cruising at v_max if the distance allows. Piecewise-linear accelerations on
    the grid are a subset of the continuous ones, so no grid motion is faster than this.
    """
    lim, distance = problem.limits, abs(problem.distance)
    a, j = lim.a_max, lim.j_max

    def ramp_time(v: float) -> float:
        """Time to go from rest to velocity v and back to zero acceleration (s)."""
        return v / a + a / j if v >= a * a / j else 2 * np.sqrt(v / j)

    if distance >= lim.v_max * ramp_time(lim.v_max):
        return 2 * ramp_time(lim.v_max) + (distance - lim.v_max * ramp_time(lim.v_max)) / lim.v_max
    peak = (distance**2 * j / 4) ** (1 / 3)
    if peak >= a * a / j:
        peak = a / 2 * (-a / j + np.sqrt((a / j) ** 2 + 4 * distance / a))
    return 2 * ramp_time(peak)


def shortest_reach(problem: OCPProblem, floor: int | None = None) -> tuple[Probe, list[Probe]]:
    """The fewest intervals in which the motion limits alone can cover the distance.

    Without a `floor` known to fail, the search starts just below the continuous S-curve time,
    which no grid motion can beat.
    """
    if floor is None:
        floor = max(1, int(np.ceil(jerk_limited_time(problem) / problem.dt - 1e-9)) - 1)
        if problem.hybrid:
            floor = max(floor, hybrid.delay_samples(problem) + 1)
    try:
        return shortest(lambda n: reach(problem, n), lambda p: reach_gap(problem, p),
                        floor, problem.max_intervals)
    except LookupError:
        raise InfeasibleError(
            f"limits: a_max = {problem.limits.a_max:g} m/s², j_max = {problem.limits.j_max:g} "
            f"m/s³, v_max = {problem.limits.v_max:g} m/s cannot cover distance = "
            f"{problem.distance:g} m within max_duration = {problem.limits.max_duration:g} s",
            constraint="limits") from None


def shortest_calm(problem: OCPProblem, floor: int,
                  prediction: ModalPrediction) -> tuple[Probe, list[Probe]]:
    """The fewest intervals (more than `floor`) in which |η| ≤ eta_max is achievable."""
    try:
        return shortest(lambda n: min_peak(problem, n, prediction),
                        lambda p: calm_gap(problem, p), floor, problem.max_intervals,
                        first_step=max(1, floor // 8))
    except LookupError:
        raise InfeasibleError(
            f"eta_max = {problem.eta_max:g} m cannot be met by any move of distance = "
            f"{problem.distance:g} m within max_duration = {problem.limits.max_duration:g} s",
            constraint="eta_max") from None


def diagnose(problem: OCPProblem, n_intervals: int) -> PlanningError:
    """Explain why a move of the problem's distance in `n_intervals` is infeasible.

    The answer comes from the always-feasible probes, not from the solver's certificate; if the
    probes find the move feasible after all, the solver is at fault and a SolverError says so.
    """
    duration = n_intervals * problem.dt
    far = reach(problem, n_intervals)
    if reach_gap(problem, far) > 0:
        best, _ = shortest_reach(problem, n_intervals)
        return InfeasibleError(
            f"limits: in duration = {duration:g} s the limits (a_max = "
            f"{problem.limits.a_max:g} m/s², j_max = {problem.limits.j_max:g} m/s³, v_max = "
            f"{problem.limits.v_max:g} m/s) reach at most {far.value:.6g} m < distance = "
            f"{abs(problem.distance):g} m; the shortest feasible duration is "
            f"{best.n_intervals * problem.dt:g} s", constraint="limits")
    prediction = prediction_for(problem)
    calm = min_peak(problem, n_intervals, prediction)
    if problem.eta_max is None or calm_gap(problem, calm) <= 0:
        return SolverError(f"Clarabel reported a move in duration = {duration:g} s infeasible, "
                           "but the reach and min-peak programs find one; no recipe emitted")
    best, _ = shortest_calm(problem, n_intervals, prediction)
    return InfeasibleError(
        f"eta_max = {problem.eta_max * 1e3:g} mm is too small for duration = {duration:g} s: "
        f"the smallest achievable peak |η| over the motion and the {problem.settle:g} s settle "
        f"window is {calm.value * 1e3:.4g} mm; eta_max is first met at duration = "
        f"{best.n_intervals * problem.dt:g} s", constraint="eta_max")
