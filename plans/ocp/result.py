"""A planner's accelerations → a verified `Recipe`, with the solve recorded in its meta.

Nothing leaves a planner without passing through `to_recipe`: it ends the motion exactly at rest
at the distance, integrates v and s exactly, re-simulates η with the model (its own exact FOH
simulation, independent of the optimiser's transcription), checks |η| ≤ eta_max over the motion
and the settle window, and builds the Recipe, whose validation checks every motion limit. A
violation anywhere raises SolverError, so a recipe that breaks a constraint is never emitted.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from pydantic import JsonValue, ValidationError

from plans.ocp import hybrid
from plans.ocp.errors import SolverError
from plans.ocp.prediction import ModalPrediction, hit_endpoints
from plans.ocp.problem import OCPProblem
from plans.recipe import Recipe, integrate

FloatArray = NDArray[np.float64]

ETA_TOLERANCE = 1e-12
"""Absolute slack (m) on |η| ≤ eta_max in the final check: rounding, not solver tolerance."""


@dataclass(frozen=True)
class SolveReport:
    """How a motion was found: solver name, its status, iterations, wall time (s), objective."""

    solver: str
    status: str
    iterations: int
    solve_time: float
    objective: float
    details: dict[str, JsonValue] = field(default_factory=dict)


@dataclass(frozen=True)
class EtaPrediction:
    """The model's η (m) over the motion followed by the settle window, and its summary."""

    eta: FloatArray
    n_motion: int
    envelope_after: float
    """A bound (m) on |η| at every instant after the settle window.

    At rest each mode's energy ω²x² + ẋ² can only decay (its rate is −4ζωẋ²), so
    |η_n| ≤ gain_n·√(x_n² + ẋ_n²/ω_n²) from the window's end on, and the sum over modes bounds
    |η| for ever after.
    """

    @property
    def peak(self) -> float:
        """Largest |η| over the motion and the settle window (m)."""
        return float(np.max(np.abs(self.eta)))

    @property
    def residual(self) -> float:
        """Largest |η| after the motion has ended (m); 0 with no settle window."""
        tail = self.eta[self.n_motion:]
        return float(np.max(np.abs(tail))) if tail.size else 0.0


def predict_eta(problem: OCPProblem, acc: FloatArray) -> EtaPrediction:
    """Simulate the problem's model for `acc` (m/s²) followed by the settle window at rest."""
    model = problem.model
    padded = np.concatenate([acc, np.zeros(problem.settle_samples)])
    eta, state = model.simulate(padded, problem.dt, return_state=True)
    amplitude = np.hypot(state[:, 0], state[:, 1] / model.omega)
    return EtaPrediction(eta, len(acc), float(model.eta_gain @ amplitude))


def slosh_cost(problem: OCPProblem, acc: FloatArray) -> float:
    """The multi-objective J (s) of `acc`, evaluated exactly (see `CostWeights`).

    Independent of any optimiser, so solutions from different solvers compare on equal terms.
    """
    w, dt = problem.weights, problem.dt
    prediction = ModalPrediction.from_model(problem.model, dt, problem.eta_reference)
    padded = np.concatenate([acc, np.zeros(problem.settle_samples)])
    states = prediction.predict(padded)
    eta, rate = states @ prediction.eta_row, states @ prediction.rate_row
    jerk = np.diff(acc) / (dt * problem.limits.j_max)
    return float(dt * (w.eta * eta @ eta + w.eta_rate * rate @ rate + w.jerk * jerk @ jerk))


def mixing_rate(problem: OCPProblem, acc: FloatArray) -> float:
    """Mean squared free-surface rate over the motion, (η̇/(ω₁η_ref))² averaged (dimensionless)."""
    prediction = ModalPrediction.from_model(problem.model, problem.dt, problem.eta_reference)
    rate = prediction.predict(np.asarray(acc)) @ prediction.rate_row
    return float(np.mean(rate**2))


def to_recipe(problem: OCPProblem, acc: FloatArray, report: SolveReport,
              name: str | None = None, *,
              planned_on: Callable[[FloatArray], FloatArray] | None = None,
              extra_meta: dict[str, JsonValue] | None = None) -> Recipe:
    """Verify the motion `acc` (m/s², on the problem's grid) and return it as a Recipe.

    `planned_on` is the model the motion was planned on when it is not the problem's own (a
    learned one): it maps the accelerations followed by the settle window at rest to η (m), and
    it is then what eta_max is checked against. Raises SolverError if the motion breaks any
    constraint once re-simulated.
    """
    dt = problem.dt
    a = hit_endpoints(acc, dt, problem.distance)
    s, v = integrate(a, dt)
    # The ends are already exact to rounding (~1e-17); state them exactly, as rest and the goal.
    v[-1], s[-1] = 0.0, problem.distance
    predicted = predict_eta(problem, a)
    checked = predicted.eta if planned_on is None else planned_on(
        np.concatenate([a, np.zeros(problem.settle_samples)]))
    if problem.eta_max is not None:
        over = np.flatnonzero(np.abs(checked) > problem.eta_max + ETA_TOLERANCE)
        if over.size:
            k = int(over[0])
            raise SolverError(
                f"{report.solver} returned a motion whose re-simulated η[{k}] = "
                f"{checked[k]:.6g} m exceeds eta_max = {problem.eta_max:g} m; "
                "no recipe emitted")
    duration = (len(a) - 1) * dt
    meta: dict[str, JsonValue] = {
        "generator": "ocp",
        "problem": problem.model_dump(mode="json", exclude={"model", "limits"}),
        "model": problem.model.model_dump(mode="json"),
        "solver": report.solver,
        "status": report.status,
        "iterations": report.iterations,
        "solve_time_s": report.solve_time,
        "objective": report.objective,
        "slosh_cost": slosh_cost(problem, a),
        "predicted_eta_peak": predicted.peak,
        "predicted_eta_residual": predicted.residual,
        "predicted_eta_bound_after_settle": predicted.envelope_after,
        "duration_s": duration,
        **report.details,
        **(hybrid.describe(problem, len(a) - 1) if problem.hybrid else {}),
        **(extra_meta or {}),
    }
    label = name or f"ocp-{problem.goal}-{round(duration * 1000)}ms"
    try:
        return Recipe.from_arrays(label, s, v, a, dt=dt, settle_s=problem.settle, meta=meta,
                                  limits=problem.limits)
    except ValidationError as exc:
        raise SolverError(f"{report.solver} returned a motion that fails the recipe check, "
                          f"no recipe emitted: {exc.errors()[0]['msg']}") from exc
