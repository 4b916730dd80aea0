"""The damping move: a short motion that brings a sloshing liquid to rest (active settling).

Given the modal state at the move's start (from `plans.settling.observer`, propagated to when the
robot can move), find the shortest rest-to-rest move of `distance` (0: return to the same pose;
else to where the next trial starts) after which the model's η stays below `threshold_m`, within
every motion limit, and with the flask never more than `max_excursion` beyond the segment
between the two poses. The move is planned on the exact discretisation
(`plans.ocp.transcription`), with the modes starting from the estimated state instead of rest.
For each candidate length N, a QP minimises the modal energy left at the end (in threshold units,
heavily weighted) plus the slosh cost J of the move; the first N whose terminal state's energy
envelope (a bound on |η| for ever after, see `plans.ocp.result.EtaPrediction`) is below the
threshold is the move.

The move is worth making only when it is shorter than waiting for the free decay; `free_decay_s`
says how long that wait would be.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from pydantic import ValidationError

from plans.models import MSDModel
from plans.ocp.feasibility import shortest_reach
from plans.ocp.prediction import ModalPrediction, hit_endpoints
from plans.ocp.problem import CostWeights, Goal, OCPProblem
from plans.ocp.program import Outcome
from plans.ocp.transcription import (
    EtaBound,
    Layout,
    add_slosh_cost,
    motion_program,
    place,
)
from plans.recipe import Limits, Recipe, integrate

FloatArray = NDArray[np.float64]

SEARCH_STEP = 5
"""Samples between candidate move lengths (20 ms at 4 ms): finer buys little on a 0.3 s period."""

EXCURSION_KEEP = 1.0 - 1e-4
"""The excursion bound as planned: the recipe's exact integration of s may differ from the
solver's by ~1e-7 m, and the bound must hold on the recipe."""

TERMINAL_WEIGHT = 1e3
"""Weight (s) of the terminal modal energy, in threshold units, against the slosh cost J."""


@dataclass(frozen=True)
class DampingMove:
    """The planned move, the model's |η| bound (m) once it has ended, and what waiting costs."""

    recipe: Recipe
    envelope_after_m: float
    free_decay_s: float
    """How long (s) the liquid would take to fall below the threshold by itself."""

    @property
    def duration_s(self) -> float:
        return self.recipe.duration

    @property
    def worth_it(self) -> bool:
        """True if the move ends before the free decay would have."""
        return self.duration_s < self.free_decay_s


def envelope(model: MSDModel, state: FloatArray) -> float:
    """A bound (m) on |η| for all time from modal `state` (n_modes, 2) with the flask at rest."""
    amplitude = np.hypot(state[:, 0], state[:, 1] / model.omega)
    return float(model.eta_gain @ amplitude)


def free_decay_time(model: MSDModel, state: FloatArray, threshold_m: float) -> float:
    """When (s) the envelope of the free decay from `state` falls below `threshold_m`.

    Each mode's envelope decays as e^{−ζω t}; the bound is their sum, found by bisection."""
    amplitude = model.eta_gain * np.hypot(state[:, 0], state[:, 1] / model.omega)
    rate = model.zeta * model.omega
    if amplitude.sum() <= threshold_m:
        return 0.0
    low, high = 0.0, float(np.max(np.log(amplitude.sum() / threshold_m) / rate))
    for _ in range(60):
        mid = 0.5 * (low + high)
        if float(amplitude @ np.exp(-rate * mid)) > threshold_m:
            low = mid
        else:
            high = mid
    return high


def _problem(model: MSDModel, limits: Limits, threshold_m: float) -> OCPProblem:
    # The OCPProblem carries model, limits and weights; its distance is replaced per move (a
    # damping move may return to its pose, which an OCPProblem's distance may not).
    return OCPProblem(goal=Goal.SLOSH, distance=limits.workspace_length / 2, duration=1.0,
                      eta_max=None, settle=0.0, limits=limits, model=model,
                      weights=CostWeights(eta=1.0, eta_rate=0.1, jerk=1e-2))


def _scaled(model: MSDModel, prediction: ModalPrediction, state: FloatArray) -> FloatArray:
    """The state (n_modes, 2) in the prediction's scaled layout."""
    return state.reshape(-1) * prediction.scale


def _program(problem: OCPProblem, prediction: ModalPrediction, n: int, distance: float,
             start: FloatArray, max_excursion: float) -> tuple[object, Layout]:
    program, layout = motion_program(problem, n, prediction=prediction, eta=EtaBound.NONE,
                                     distance=distance, initial_state=start)
    # Keep the flask between the two poses, or at most max_excursion beyond either.
    positions = place(sp.identity(layout.n_samples), layout.s, layout.n_vars)
    program.at_most(positions, max(0.0, distance) + max_excursion * EXCURSION_KEEP)
    program.at_most(-positions, max_excursion * EXCURSION_KEEP - min(0.0, distance))
    return program, layout


def plan_damping_move(model: MSDModel, state: FloatArray, *, threshold_m: float,
                      distance: float = 0.0, limits: Limits | None = None,
                      max_excursion: float = 0.05, max_duration: float = 3.0,
                      name: str = "damping") -> DampingMove | None:
    """The shortest damping move from modal `state` (n_modes, 2; [x (m), ẋ (m/s)]), or None if
    none within `max_duration` (s) leaves the model's η below `threshold_m` (m).

    The move goes `distance` (m) along the flask axis and never more than `max_excursion` (m)
    beyond the segment between its two poses; its recipe passes every motion limit of `limits`.
    """
    limits = limits or Limits()
    state = np.asarray(state, dtype=np.float64).reshape(model.n_modes, 2)
    problem = _problem(model, limits, threshold_m)
    prediction = ModalPrediction.from_model(model, limits.dt, threshold_m)
    start = _scaled(model, prediction, state)
    dt = limits.dt
    first = SEARCH_STEP * 2
    if distance != 0:
        # No move of that distance is shorter than the limits' own minimum.
        reach = problem.model_copy(update={"distance": distance})
        first = max(first, shortest_reach(reach)[0].n_intervals)
    for n in range(first, int(max_duration / dt) + 1, SEARCH_STEP):
        move = _calmest(problem, prediction, n, distance, start, max_excursion, model, state,
                        threshold_m, name)
        if move is not None and move.envelope_after_m <= threshold_m:
            return move
    return None


def _calmest(problem: OCPProblem, prediction: ModalPrediction, n: int, distance: float,
             start: FloatArray, max_excursion: float, model: MSDModel, state: FloatArray,
             threshold_m: float, name: str) -> DampingMove | None:
    """The move in `n` intervals that minimises the terminal modal energy (heavily weighted)
    plus the slosh cost J; None if the limits cannot make the move in `n`."""
    program, layout = _program(problem, prediction, n, distance, start, max_excursion)
    terminal = place(sp.identity(layout.n_state), layout.xi_last, layout.n_vars)
    program.minimise_quadratic(2 * TERMINAL_WEIGHT * (terminal.T @ terminal))
    add_slosh_cost(program, layout, problem, prediction)
    result = program.solve()
    if result.outcome is not Outcome.OPTIMAL:
        return None
    dt = problem.dt
    a = hit_endpoints(result.x[layout.a], dt, distance)
    s, v = integrate(a, dt)
    v[-1], s[-1] = 0.0, distance
    _, end = model.simulate(a, dt, initial_state=state, return_state=True)
    bound = envelope(model, end)
    meta = {"generator": "damping", "threshold_m": threshold_m, "envelope_after_m": bound,
            "initial_envelope_m": envelope(model, state), "distance_m": distance,
            "model": model.model_dump(mode="json")}
    try:
        recipe = Recipe.from_arrays(name, s, v, a, dt=dt, settle_s=0.0, meta=meta,
                                    limits=problem.limits)
    except ValidationError:
        # An inaccurate solve at the edge of feasibility: this length is not offered, and the
        # recipe check keeps a move that breaks a limit from ever leaving the planner.
        return None
    return DampingMove(recipe, bound, free_decay_time(model, state, threshold_m))
