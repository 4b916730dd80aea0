"""Optimal control on a learned sloshing model (`plans.models.learned`): goals time and slosh,
plain or hybrid.

The convex planners are globally optimal for the model they are given; the seed's NN-tuned plan
sloshed to 7.29 mm against its 5 mm limit because its model under-predicted (§4.3). Planning on
what was learned takes one of two routes, by architecture:

- **tuning**: the network predicts scalings of the MSD model's ω, ζ, gains and fill height for a
  whole trajectory. For fixed scalings the dynamics are linear (`plans.models.scaled`), so the
  convex planners stay exact. Fixed-point iteration: plan on the scaled model, ask the network
  for the scalings of the planned profile, re-plan, until the scalings stop changing.
- **residual** and **blackbox**: η is not linear in the motion. Sequential convex programming:
  linearise the learned model around the current plan (the Jacobian by finite differences, one
  batched onnxruntime call), solve the convex program with |η_lin| bounded inside a trust region
  |a − a_k| ≤ r, and accept the step only if it passes the recipe's limit check (the solver's
  tolerance on these dense programs can eat the limits' margin) and the learned model itself,
  re-run on the new motion, confirms the improvement (ratio test; the region grows on a good
  step and shrinks on a bad one). The time goal bisects on the number of samples over SCP
  min-peak probes, then polishes the motion at the shortest duration by SCP on the slosh cost.

Every recipe is verified against the learned model (|η| ≤ eta_max over motion and settle window)
and the motion limits before it is returned, and its meta holds the iterations and the peak η
that each model predicts for the final profile.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from pydantic import JsonValue, ValidationError
from scipy.linalg import toeplitz

from plans.models import MSDModel
from plans.models.kernel import Scalings, convolve, kernel
from plans.models.learned import LearnedModel
from plans.models.resample import upsample
from plans.models.scaled import ScaledMSDModel
from plans.ocp.errors import InfeasibleError, PlanningError, SolverError
from plans.ocp.feasibility import (
    Probe,
    calm_gap,
    min_peak,
    prediction_for,
    shortest,
    shortest_reach,
)
from plans.ocp.fixed_time import solve_slosh
from plans.ocp.prediction import hit_endpoints
from plans.ocp.problem import Goal, OCPProblem
from plans.ocp.program import ConvexProgram, Outcome, ProgramResult
from plans.ocp.result import SolveReport, predict_eta, to_recipe
from plans.ocp.time_optimal import solve_time_optimal
from plans.ocp.transcription import (
    LIMIT_MARGIN,
    EtaBound,
    Layout,
    motion_of,
    motion_program,
    place,
)
from plans.recipe import Recipe

FloatArray = NDArray[np.float64]

RECORD_S = 6.0
"""s: the record a learned model judges, motion then rest (the datasets' window). The tuning
networks average over the whole record, so its length is part of what they were trained on."""

FD_STEP = 0.01
"""Finite-difference step of the Jacobian, as a fraction of a_max: large against the float32
rounding of the network (~1e-7 relative), small against the motion."""

ACTIVE_FRACTION = 0.5
"""η samples below this fraction of the bound around the current plan are left out of a step's
program (see `_eta_rows`)."""


@dataclass(frozen=True)
class Iteration:
    """One step of the outer loop: its `stage` ("fixed point", "min peak" or "slosh"), the
    duration (s) planned, the learned model's peak (m) for it, whether the step was kept, and what
    moved (scalings, or the trust radius in m/s² and the learned objective: None for a step
    refused outright, over eta_max on the learned model or failing the recipe check)."""

    stage: str
    index: int
    duration_s: float
    learned_peak_m: float
    accepted: bool
    detail: dict[str, float | None]


@dataclass(frozen=True)
class LearnedPlan:
    """A recipe planned on a learned model, how it was found, and every model's predicted peak."""

    recipe: Recipe
    method: str
    iterations: list[Iteration]
    converged: bool
    peaks_m: dict[str, float]
    planning_time_s: float


class LearnedJudge:
    """The learned model's η over a problem's motion and settle window, and its linearisation."""

    def __init__(self, problem: OCPProblem, model: LearnedModel, record_s: float = RECORD_S):
        model.card.check_station(tank=problem.model.tank, fluid=problem.model.fluid,
                                 dt=problem.dt)
        self.problem = problem
        self.model = model
        self.record_samples = round(record_s / problem.dt)

    def _window(self, n_motion: int) -> int:
        return n_motion + self.problem.settle_samples

    def padded(self, acc: FloatArray) -> FloatArray:
        """Accelerations (..., n) followed by rest up to the record length (or the window)."""
        n = acc.shape[-1]
        total = max(self._window(n), self.record_samples)
        pad = np.zeros((*acc.shape[:-1], total - n))
        return np.concatenate([acc, pad], axis=-1)

    def eta(self, acc: FloatArray) -> FloatArray:
        """η (m) over the motion and the settle window for accelerations (..., n) in m/s²."""
        n = acc.shape[-1]
        return self.model.simulate(self.padded(acc), self.problem.dt)[..., : self._window(n)]

    def eta_of_window(self, padded_acc: FloatArray) -> FloatArray:
        """η (m) for a motion already followed by its settle window (`to_recipe`'s check)."""
        n = len(padded_acc) - self.problem.settle_samples
        return self.eta(padded_acc[:n])

    def peak(self, acc: FloatArray) -> float:
        return float(np.max(np.abs(self.eta(acc))))

    def linearise(self, acc: FloatArray) -> tuple[FloatArray, FloatArray]:
        """η(acc) (m) and its Jacobian ∂η/∂a (m per m/s², window × n). The end samples are fixed
        at rest, so their columns are 0.

        The network is differentiated by forward differences, all perturbed motions in one
        batched onnxruntime call. For the tuning and residual architectures the exact MSD part is
        not re-run per perturbation: by the chain rule ∂η/∂a = K(s) + ∂η/∂s·∂s/∂a (+ ∂Δη/∂a),
        with K(s) the Toeplitz matrix of the kernel at the plan's scalings s and ∂η/∂s from five
        more kernel evaluations.
        """
        n = len(acc)
        window = self._window(n)
        step = FD_STEP * self.problem.limits.a_max
        free = np.arange(1, n - 1)
        padded = self.padded(acc)
        batch = np.repeat(padded[None, :], len(free) + 1, axis=0)
        batch[1 + np.arange(len(free)), free] += step
        jacobian = np.zeros((window, n))
        if self.model.card.architecture == "blackbox":
            eta = self.model.simulate(batch, self.problem.dt)[:, :window]
            jacobian[:, free] = ((eta[1:] - eta[0]) / step).T
            return eta[0], jacobian
        outputs = self.model.network(batch)
        scalings = outputs["scalings"]
        base = self._msd(padded, scalings[0])
        eta = base[:window].copy()
        kern = self._kernel(scalings[0], len(padded))
        jacobian[:, :] = toeplitz(kern[:window], np.zeros(n))
        ds_da = (scalings[1:] - scalings[0]) / step  # (free, 5)
        deta_ds = np.empty((window, scalings.shape[1]))
        for i in range(scalings.shape[1]):
            nudged = scalings[0].copy()
            h = 1e-6 * max(abs(nudged[i]), 1e-2)
            nudged[i] += h
            deta_ds[:, i] = (self._msd(padded, nudged)[:window] - base[:window]) / h
        jacobian[:, free] += deta_ds @ ds_da.T
        if "delta_eta" in outputs:
            factor = self.model.card.decimation
            delta = upsample(outputs["delta_eta"], factor, len(padded), np)[:, :window]
            eta += delta[0]
            jacobian[:, free] += ((delta[1:] - delta[0]) / step).T
        jacobian[:, [0, n - 1]] = 0.0
        return eta, jacobian

    def _kernel(self, scalings: FloatArray, n_samples: int) -> FloatArray:
        s = Scalings(*(np.array([v]) for v in scalings))
        return kernel(self.model.analytic, s, n_samples, self.problem.dt, np)[0]

    def _msd(self, padded: FloatArray, scalings: FloatArray) -> FloatArray:
        """The analytic part of η (m): the padded motion through the kernel at `scalings`."""
        kern = self._kernel(scalings, len(padded))
        return convolve(padded[None, :], kern[None, :], np)[0]


def plan_on_learned(problem: OCPProblem, model: LearnedModel, name: str | None = None, *,
                    max_iter: int = 8, record_s: float = RECORD_S,
                    compare: tuple[LearnedModel, ...] = ()) -> LearnedPlan:
    """Plan `problem` (goal time or slosh, optionally hybrid) on the learned `model`.

    `compare` are further models whose predicted peak for the final profile is reported beside
    the analytic model's and the planning model's. Raises PlanningError (InfeasibleError,
    SolverError) when no recipe satisfies the learned model; never returns one that breaks a
    constraint.
    """
    if problem.goal is Goal.MIXING:
        raise PlanningError("planning on a learned model covers goals 'time' and 'slosh'")
    start = time.perf_counter()
    judge = LearnedJudge(problem, model, record_s)
    if model.card.architecture == "tuning":
        recipe, iterations, converged = _fixed_point(problem, judge, name, max_iter)
        method = "fixed-point iteration on the tuned MSD model"
    else:
        recipe, iterations, converged = _sequential_convex(problem, judge, name, max_iter)
        method = "sequential convex programming with a trust region"
    elapsed = time.perf_counter() - start
    acc = np.asarray(recipe.a)
    peaks = {"analytic": predict_eta(problem, acc).peak}
    for other in (model, *compare):
        peaks[other.name] = LearnedJudge(problem, other, record_s).peak(acc)
    meta: dict[str, JsonValue] = {
        **recipe.meta,
        "learned_model": {"name": model.name, "architecture": model.card.architecture,
                          "source": model.source},
        "learned_method": method,
        "learned_converged": converged,
        "learned_iterations": [asdict(it) for it in iterations],
        "predicted_peaks_m": peaks,
        "planning_time_s": elapsed,
    }
    # Validated afresh, meta included, as `queue.add` will validate it.
    try:
        recipe = Recipe.from_arrays(recipe.name, recipe.s, recipe.v, recipe.a, dt=recipe.dt,
                                    settle_s=recipe.settle_s, meta=meta, limits=problem.limits)
    except ValidationError as exc:
        raise SolverError(f"the plan on {model.name!r} fails the recipe check, no recipe "
                          f"emitted: {exc.errors()[0]['msg']}") from exc
    return LearnedPlan(recipe, method, iterations, converged, peaks, elapsed)


# ---- tuning models: fixed-point iteration ----------------------------------------------------

def _solve_convex(problem: OCPProblem) -> tuple[FloatArray, SolveReport]:
    if problem.goal is Goal.TIME:
        return solve_time_optimal(problem)
    return solve_slosh(problem, problem.n_intervals)


SCALINGS_TOLERANCE = 1e-3
"""Largest |log| change of any scaling between the plan's model and the network's scalings for
the plan at which the fixed point is reached (0.1 %, which moves the peak by about as much: 5 µm
at 5 mm). The network speaks float32 and a time-optimal duration moves on the 4 ms grid, so the
scalings of a trained model jitter by a few 1e-4 between iterates that agree: with 1e-5 the
9,822-trial tuning model sat at 1.220 s for five iterations, changes 3e-4 to 7e-4, and was
declared unconverged."""


def _fixed_point(problem: OCPProblem, judge: LearnedJudge, name: str | None, max_iter: int,
                 tolerance: float = SCALINGS_TOLERANCE) -> tuple[Recipe, list[Iteration], bool]:
    """Plan on the scaled model until the network's scalings for the plan are those planned with.

    Without convergence (a time-optimal duration can flip between two grid samples), the
    shortest iterate that the learned model keeps within eta_max is emitted.
    """
    nominal = problem.model
    planned_with: ScaledMSDModel | None = None
    iterations: list[Iteration] = []
    candidates: list[tuple[OCPProblem, FloatArray, SolveReport, float]] = []
    converged = False
    for index in range(max_iter):
        sub = problem if planned_with is None else problem.model_copy(
            update={"model": planned_with})
        acc, report = _solve_convex(sub)
        acc = hit_endpoints(acc, problem.dt, problem.distance)
        found = ScaledMSDModel.from_scalings(nominal, judge.model.scalings(judge.padded(acc)))
        gap = _gap(planned_with, found, nominal)
        peak = judge.peak(acc)
        duration = (len(acc) - 1) * problem.dt
        iterations.append(Iteration("fixed point", index, duration, peak, True, {
            "frequency_scale": found.frequency_scale, "damping_scale": found.damping_scale,
            "gain_scale": found.gain_scale,
            "fill_height_scale": found.tank.fill_height / nominal.tank.fill_height,
            "scalings_change": gap}))
        candidates.append((sub, acc, report, peak))
        if gap <= tolerance:
            converged = True
            break
        planned_with = found
    if converged:
        sub, acc, report, _ = candidates[-1]
    else:
        limit = math.inf if problem.eta_max is None else problem.eta_max
        within = [c for c in candidates if c[3] <= limit]
        if not within:
            raise SolverError(f"the fixed-point iteration on {judge.model.name!r} did not "
                              f"converge in {max_iter} iterations, and no iterate keeps the "
                              "learned model within eta_max; no recipe emitted")
        sub, acc, report, _ = min(within, key=lambda c: (len(c[1]), c[3]))
    recipe = to_recipe(sub, acc, report, name)
    return recipe, iterations, converged


def _gap(planned: ScaledMSDModel | None, found: ScaledMSDModel, nominal: MSDModel) -> float:
    """Largest |log| ratio between the factors planned with (nominal when None) and found."""
    h0 = nominal.tank.fill_height

    def factors(m: ScaledMSDModel | None) -> FloatArray:
        if m is None:
            return np.ones(4)
        return np.array([m.frequency_scale, m.damping_scale, m.gain_scale,
                         m.tank.fill_height / h0])
    return float(np.max(np.abs(np.log(factors(found) / factors(planned)))))


# ---- residual and black-box models: sequential convex programming ----------------------------

@dataclass(frozen=True)
class Linearised:
    """η ≈ offset + jacobian·a (m) around one motion, over the motion and settle window."""

    offset: FloatArray
    jacobian: FloatArray

    @classmethod
    def around(cls, judge: LearnedJudge, acc: FloatArray) -> Linearised:
        eta, jac = judge.linearise(acc)
        return cls(eta - jac @ acc, jac)

    def eta(self, acc: FloatArray) -> FloatArray:
        return self.offset + self.jacobian @ acc


def _with_trust_region(program: ConvexProgram, layout: Layout, centre: FloatArray,
                       radius: float) -> None:
    """|a − centre| ≤ radius (m/s²), sample by sample."""
    rows = sp.identity(layout.n_samples, format="csr")
    block = place(rows, layout.a, layout.n_vars)
    program.at_most(block, centre + radius)
    program.at_most(-block, radius - centre)


def _eta_rows(lin: Linearised, layout: Layout, eta_ref: float, around: FloatArray,
              floor: float) -> tuple[sp.csr_matrix, FloatArray]:
    """The linearised η/η_ref as rows on the variables, and its offset, at the samples where
    |η| (m) around the current motion reaches `floor`.

    The rows are dense (a causal model couples each sample to every earlier input), so only
    those that can bind are kept; a step that breaks the bound at a sample left out is refused
    by the learned model's own check, and the trust region then shrinks.
    """
    keep = np.flatnonzero(np.abs(lin.eta(around)) >= floor)
    rows = sp.csr_matrix(lin.jacobian[keep] / eta_ref)
    return place(rows, layout.a, layout.n_vars), lin.offset[keep] / eta_ref


def _solve_or_raise(program: ConvexProgram, what: str) -> ProgramResult:
    result = program.solve()
    if result.outcome is not Outcome.OPTIMAL:
        raise SolverError(f"Clarabel could not solve the {what} program: status "
                          f"{result.status} after {result.iterations} iterations")
    return result


def passes_recipe_check(problem: OCPProblem, acc: FloatArray) -> bool:
    """Whether the motion `acc` (m/s², ending at rest at the distance) passes the recipe's limit
    check: the one `queue.add` and the stream layer apply, to rounding."""
    try:
        Recipe.from_acceleration("candidate", acc, settle_s=problem.settle,
                                 limits=problem.limits)
    except ValidationError:
        return False
    return True


def _trust_region(value: Callable[[FloatArray], float],
                  model_step: Callable[[FloatArray, float], tuple[FloatArray, float,
                                                                  ProgramResult]],
                  start: FloatArray, max_iter: int, radius: float,
                  log: list[Iteration], stage: str, duration: float,
                  peak_of: Callable[[FloatArray], float],
                  admissible: Callable[[FloatArray], bool]) -> tuple[FloatArray, float,
                                                                     ProgramResult | None]:
    """Minimise `value` (the learned model's objective) from `start` by convex model steps.

    `model_step(a, r)` solves the linearised program around `a` within radius `r` and returns the
    new motion, the value the linear model predicts for it, and the solve. A step is kept only if
    it is `admissible` (the recipe check) and `value` (re-run on the learned model) falls; the
    ratio of actual to predicted decrease adapts the radius. Returns the best motion, its value
    and the last solve.

    The recipe check is asked of every step because the programs' margin on the limits is only
    as good as the solver's tolerance, which on these dense programs is far looser than on the
    analytic ones: a step the solver left a hair over a limit is refused like one the learned
    model refuses, so whatever this returns is a motion `start` or a checked step.
    """
    a, current, last = start, value(start), None
    for _ in range(max_iter):
        candidate, predicted, last = model_step(a, radius)
        actual = value(candidate) if admissible(candidate) else math.inf
        expected = current - predicted
        accepted = actual < current and expected > 0
        log.append(Iteration(stage, len(log), duration, peak_of(candidate), accepted,
                             {"trust_radius": radius,
                              "objective": actual if math.isfinite(actual) else None}))
        if accepted:
            ratio = (current - actual) / expected
            improvement = (current - actual) / max(abs(current), 1e-12)
            a, current = candidate, actual
            if ratio > 0.75:
                radius *= 2.0
            elif ratio < 0.25:
                radius /= 2.0
            if improvement < 1e-4:
                break
        else:
            radius /= 4.0
            if radius < 1e-4:
                break
    return a, current, last


def _scp_min_peak(problem: OCPProblem, judge: LearnedJudge, n_intervals: int,
                  start: FloatArray, max_iter: int, log: list[Iteration]) -> Probe:
    """The smallest learned-model peak (m) of a move in `n_intervals`, found by SCP from `start`."""
    eta_ref = problem.eta_reference

    def model_step(a: FloatArray, radius: float) -> tuple[FloatArray, float, ProgramResult]:
        lin = Linearised.around(judge, a)
        program, layout = motion_program(problem, n_intervals, prediction=None,
                                         eta=EtaBound.PEAK)
        rows, offset = _eta_rows(lin, layout, eta_ref, a,
                                 ACTIVE_FRACTION * np.max(np.abs(lin.eta(a))))
        peak = place(np.ones((rows.shape[0], 1)), layout.peak, layout.n_vars)
        program.at_most(rows - peak, -offset)
        program.at_most(-rows - peak, offset)
        _with_trust_region(program, layout, a, radius)
        gradient = np.zeros(layout.n_vars)
        gradient[layout.peak] = 1.0
        program.minimise_linear(gradient)
        result = _solve_or_raise(program, "learned min-peak")
        candidate = hit_endpoints(motion_of(problem, layout, result.x), problem.dt,
                                  problem.distance)
        return candidate, float(np.max(np.abs(lin.eta(candidate)))), result

    radius = 0.25 * problem.limits.a_max
    duration = n_intervals * problem.dt
    a, peak, result = _trust_region(judge.peak, model_step, start, max_iter, radius, log,
                                    "min peak", duration, judge.peak,
                                    lambda acc: passes_recipe_check(problem, acc))
    if result is None:
        raise SolverError("the learned min-peak SCP made no step")
    return Probe(n_intervals, peak, a, result)


def _learned_cost(problem: OCPProblem, eta: FloatArray, acc: FloatArray) -> float:
    """The slosh cost J (s) of `CostWeights`, with η (and its rate by differences) from the
    learned model over motion and settle window."""
    w, dt = problem.weights, problem.dt
    eta_ref = problem.eta_reference
    omega1 = float(problem.model.omega[0])
    scaled = eta / eta_ref
    rate = np.diff(eta) / (dt * omega1 * eta_ref)
    jerk = np.diff(acc) / (dt * problem.limits.j_max)
    return float(dt * (w.eta * scaled @ scaled + w.eta_rate * rate @ rate
                       + w.jerk * jerk @ jerk))


def _scp_slosh(problem: OCPProblem, judge: LearnedJudge, n_intervals: int, start: FloatArray,
               max_iter: int, log: list[Iteration]) -> tuple[FloatArray, float]:
    """Minimise the learned slosh cost in `n_intervals`, |η| ≤ eta_max on the linearisation, by
    SCP from `start` (which should keep the learned model within eta_max)."""
    dt, eta_ref, w = problem.dt, problem.eta_reference, problem.weights
    omega1 = float(problem.model.omega[0])

    def model_step(a: FloatArray, radius: float) -> tuple[FloatArray, float, ProgramResult]:
        lin = Linearised.around(judge, a)
        program, layout = motion_program(problem, n_intervals, prediction=None,
                                         eta=EtaBound.NONE)
        na, nv = layout.n_samples, layout.n_vars
        e_mat, e_off = lin.jacobian / eta_ref, lin.offset / eta_ref
        diff = np.diff(np.eye(e_mat.shape[0]), axis=0) / (dt * omega1)
        r_mat, r_off = diff @ e_mat, diff @ e_off
        jerk = np.diff(np.eye(na), axis=0) / (dt * problem.limits.j_max)
        hessian = 2 * dt * (w.eta * e_mat.T @ e_mat + w.eta_rate * r_mat.T @ r_mat
                            + w.jerk * jerk.T @ jerk)
        gradient = 2 * dt * (w.eta * e_mat.T @ e_off + w.eta_rate * r_mat.T @ r_off)
        program.minimise_quadratic(sp.block_diag([sp.csr_matrix(hessian),
                                                  sp.csr_matrix((nv - na, nv - na))]))
        program.minimise_linear(np.concatenate([gradient, np.zeros(nv - na)]))
        if problem.eta_max is not None:
            rows, offset = _eta_rows(lin, layout, eta_ref, a,
                                     ACTIVE_FRACTION * problem.eta_max)
            bound = problem.eta_max / eta_ref * (1.0 - LIMIT_MARGIN)
            program.at_most(rows, bound - offset)
            program.at_most(-rows, bound + offset)
        _with_trust_region(program, layout, a, radius)
        result = _solve_or_raise(program, "learned slosh")
        candidate = hit_endpoints(motion_of(problem, layout, result.x), dt, problem.distance)
        return candidate, _learned_cost(problem, lin.eta(candidate), candidate), result

    def value(acc: FloatArray) -> float:
        eta = judge.eta(acc)
        if problem.eta_max is not None and np.max(np.abs(eta)) > problem.eta_max:
            return math.inf  # never accept a step the learned model puts over the limit
        return _learned_cost(problem, eta, acc)

    radius = 0.25 * problem.limits.a_max
    a, cost, _ = _trust_region(value, model_step, start, max_iter, radius, log,
                               "slosh", n_intervals * dt, judge.peak,
                               lambda acc: passes_recipe_check(problem, acc))
    return a, cost


def _sequential_convex(problem: OCPProblem, judge: LearnedJudge, name: str | None,
                       max_iter: int) -> tuple[Recipe, list[Iteration], bool]:
    log: list[Iteration] = []
    started = time.perf_counter()
    prediction = prediction_for(problem)
    if problem.goal is Goal.TIME:
        kinematic, _ = shortest_reach(problem)
        n_kin = kinematic.n_intervals

        def ask(n: int) -> Probe:
            warm = min_peak(problem, n, prediction).acc
            return _scp_min_peak(problem, judge, n, hit_endpoints(warm, problem.dt,
                                                                  problem.distance),
                                 max_iter, log)

        if problem.eta_max is None:
            best = Probe(n_kin, judge.peak(kinematic.acc), kinematic.acc, kinematic.result)
        else:
            try:
                best, _ = shortest(ask, lambda p: calm_gap(problem, p), n_kin - 1,
                                   problem.max_intervals, first_step=max(1, n_kin // 8))
            except LookupError:
                raise InfeasibleError(
                    f"eta_max = {problem.eta_max:g} m cannot be met on the learned model "
                    f"{judge.model.name!r} within max_duration = "
                    f"{problem.limits.max_duration:g} s", constraint="eta_max") from None
        n_intervals, start = best.n_intervals, best.acc
    else:
        n_intervals = problem.n_intervals
        warm, _ = solve_slosh(problem, n_intervals, prediction)
        start = hit_endpoints(warm, problem.dt, problem.distance)
        if problem.eta_max is not None and judge.peak(start) > problem.eta_max:
            probe = _scp_min_peak(problem, judge, n_intervals, start, max_iter, log)
            if calm_gap(problem, probe) > 0:
                raise InfeasibleError(
                    f"eta_max = {problem.eta_max * 1e3:g} mm is too small for duration = "
                    f"{problem.duration:g} s on the learned model {judge.model.name!r}: its "
                    f"smallest peak found is {probe.value * 1e3:.4g} mm",
                    constraint="eta_max")
            start = probe.acc
    acc, cost = _scp_slosh(problem, judge, n_intervals, start, max_iter, log)
    elapsed = time.perf_counter() - started
    report = SolveReport("clarabel (sequential convex, trust region)", "converged",
                         len(log), elapsed, cost, {"n_intervals": n_intervals})
    recipe = to_recipe(problem, acc, report, name, planned_on=judge.eta_of_window)
    converged = any(it.accepted for it in log) or not log
    return recipe, log, converged
