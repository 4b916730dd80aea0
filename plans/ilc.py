"""Learning across trials (iterative learning control): repeat one motion, measure, correct.

A plan is only as good as its model: the analytic time-optimal 0.6 m move (1.272 s) measures about
7.6 mm against its 5 mm limit on a flask that sloshes more than the model says. A `LearningLoop`
runs the campaign option `learn = { target = "time", eta_max = 0.005, trials = 5 }`: the first
trial is planned on the model it has; after each trial the measured η updates a correction for
that motion, and the next trial is re-planned with it. Two corrections:

- **error model** (the default): the scalings of the model's frequency, damping and gain, a
  delay, and a crest term (crests that rise higher than troughs sink) that minimise the
  measured-minus-predicted error over every trial so far (least squares on the exact kernel,
  `plans.models.kernel`), and the next motion is planned on the fitted model. For the time goal
  it is planned for the limit whose fitted crest is the band's middle, tightened by how far the
  last fitted plan missed it; it stops when the measured peak is in [(1 − band)·eta_max,
  eta_max]. For slosh at a fixed duration it stops when the measured cost stops falling, and
  runs the best trial's motion again instead of a re-plan from which the fitted model expects
  less than `MIN_EXPECTED_GAIN` (on a flask the model fits, a re-plan adds only the fit's error). A
  non-parametric error series e(t) added to the prediction (classic ILC) was tried first and
  does not converge here: the twin's delay and frequency shift make e depend on the motion.
- **tightened limit** (target "time", `correction = "limit"`): the measured peak is close to
  proportional to the limit the plan was made for, so the next plan's limit is found by a
  secant step on (planned limit, measured peak) towards the middle of the accepted band (a
  ratio step from the first trial). Its plans stay the nominal model's motions, which on a
  flask unlike the model are not the shortest calm ones.

A trial whose measured window has a hole that could hide a crest above eta_max (dropped camera
frames; `hidden_peak`) is learned from but never stopped on.

Every plan goes through the convex planners and `to_recipe`, so every motion limit holds however
large or noisy the measured error is; a correction that leaves no feasible motion keeps the
previous (valid) recipe instead and says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from plans.learnspec import LearnSpec
from plans.models import MSDModel
from plans.models.kernel import Scalings, simulate_scaled
from plans.models.scaled import ScaledMSDModel
from plans.ocp import plan
from plans.ocp.errors import PlanningError
from plans.ocp.problem import OCPProblem
from plans.recipe import Limits, Recipe

FloatArray = NDArray[np.float64]

LIMIT_RANGE = (0.2, 2.0)
"""The planned limit stays within these multiples of eta_max, whatever was measured."""

FIT_RANGE = (0.5, 2.0)
"""Each fitted factor (frequency, damping, gain) stays within these multiples of the model's."""

MAX_DELAY_S = 0.1
"""The longest delay (s) the fit may find."""

MIN_EXPECTED_GAIN = 0.01
"""A slosh re-plan is run only if the fitted model expects it to cut the cost J of the best trial
so far by at least this share; otherwise the best trial's motion runs again. On a flask the model
already fits, a re-plan adds only the fit's error: through the daemon on the default twin, where
the analytic plan is within 0.4 % of the cost of one on the twin's own factors, every loop that
re-planned anyway ended 0.05–0.15 mm above the analytic plan's residual. J is mostly the
motion's own tilt, which no plan of that duration avoids, so a gain worth a re-plan is small in
J: offline, the fitted model expects 0.2–0.4 % on the default twin, and 1.5 % on the sloshier
one with a limit that does not bind, where the re-plan cuts the residual by 13 %."""

MAX_CREST = 0.5
"""The fitted crest term stays within ± this over the tank's fill height (1/m): at most 50 %
higher crests than the model's at an η of the fill height (the twin's is 10 %)."""


@dataclass(frozen=True)
class IterationRecord:
    """One trial of the loop as the journal keeps it (SI units)."""

    index: int
    recipe_name: str
    duration_s: float
    planned_limit_m: float
    predicted_peak_m: float
    measured_peak_m: float
    measured_residual_m: float
    measured_cost: float
    in_band: bool
    action: str


@dataclass(frozen=True)
class Assessment:
    """One trial's measurement as the loop reads it: peak and residual |η| (m) over the window
    and after the motion, the measured cost (s), the largest |η| (m) a hole in the window could
    hide, whether the window is `trusted` to stop on, and `stop` (action, reason) if the loop
    ends."""

    measured: FloatArray
    peak: float
    residual: float
    cost: float
    in_band: bool
    hidden_m: float
    trusted: bool
    stop: tuple[str, str] | None


@dataclass(frozen=True)
class Step:
    """What the loop decided after a trial: the next recipe, or done (and why)."""

    record: IterationRecord
    next_recipe: Recipe | None
    done: bool
    reason: str


@dataclass
class LearningLoop:
    """The state of one learning loop over the trials of one motion."""

    spec: LearnSpec
    model: MSDModel
    limits: Limits = field(default_factory=Limits)
    name: str = "learn"
    records: list[IterationRecord] = field(default_factory=list)
    _recipe: Recipe | None = None
    _limit: float = 0.0
    _trials: list[FitTrial] = field(default_factory=list)
    _history: list[tuple[float, float]] = field(default_factory=list)
    _best_cost: float = math.inf
    _best: tuple[int, Recipe, float] | None = None
    """The slosh loop's cheapest trial within the limit: its iteration, recipe and the limit it
    was planned for."""

    def problem(self, eta_max: float) -> OCPProblem:
        s = self.spec
        return OCPProblem(goal=s.target, distance=s.distance, duration=s.duration,
                          eta_max=eta_max, settle=s.settle, limits=self.limits,
                          model=self.model)

    def first_plan(self) -> Recipe:
        """Trial 1: planned on the model as it is, for the limit itself."""
        self._limit = self.spec.eta_max
        self._recipe = plan(self.problem(self._limit), name=f"{self.name}-1")
        return self._recipe

    @property
    def recipe(self) -> Recipe:
        if self._recipe is None:
            raise RuntimeError("call first_plan() before observe()")
        return self._recipe

    @property
    def planned_limit(self) -> float:
        """The limit (m) the current recipe was planned for (eta_max unless tightened)."""
        return self._limit

    def adopt(self, recipe: Recipe, planned_limit: float | None = None) -> None:
        """Carry on from a recipe planned earlier (the journal's), made for `planned_limit` (m,
        default eta_max): a loop rebuilt after a restart starts here instead of `first_plan`."""
        self._recipe = recipe
        self._limit = self.spec.eta_max if planned_limit is None else planned_limit

    def assess(self, measured_eta: ArrayLike, peak_m: float | None = None) -> Assessment:
        """What the last trial measured and whether the loop stops on it; changes nothing and
        plans nothing, so it is quick enough to decide before the next trial is claimed.

        `peak_m` is the measured peak |η| (m) when it is known better than the window's own:
        the camera's frames themselves, since η follows the acceleration's static tilt within a
        millisecond and a series resampled on the 4 ms grid cuts its sharp corners."""
        recipe = self.recipe
        n_window = recipe.n_samples + round(self.spec.settle / recipe.dt)
        measured = _as_window(measured_eta, n_window)
        peak = float(np.nanmax(np.abs(measured))) if peak_m is None else float(peak_m)
        residual = float(np.nanmax(np.abs(measured[recipe.n_samples:]), initial=0.0))
        cost = measured_cost(self.problem(self.spec.eta_max), measured)
        low = (1.0 - self.spec.band) * self.spec.eta_max
        in_band = low <= peak <= self.spec.eta_max
        hidden = hidden_peak(measured, float(self.model.omega[0]), recipe.dt)
        trusted = hidden <= self.spec.eta_max
        stop: tuple[str, str] | None = None
        if trusted and in_band and self.spec.target == "time":
            stop = ("converged", "measured peak within the band")
        elif trusted and self.spec.target == "slosh" and peak <= self.spec.eta_max \
                and cost >= self._best_cost * 0.99:
            stop = ("converged", "the measured cost stopped falling")
        elif len(self.records) + 1 >= self.spec.trials:
            stop = ("budget spent", f"{self.spec.trials} trials run")
        return Assessment(measured, peak, residual, cost, in_band, hidden, trusted, stop)

    def observe(self, measured_eta: ArrayLike, peak_m: float | None = None,
                mirrored: bool = False) -> Step:
        """Take the measured η (m) of the last trial, on its recipe's grid over the motion and
        the settle window (NaN where no trusted frame) and in the recipe's direction, its peak
        (see `assess`), and whether the trial ran the recipe `mirrored` (the arm shuttling
        back: its crests were the recipe's troughs), and decide the next trial."""
        assessment = self.assess(measured_eta, peak_m)
        if assessment.stop is not None:
            action, reason = assessment.stop
            return Step(self._record(assessment, action), None, True, reason)
        ran, planned_for = self.recipe, self._limit
        index = len(self.records) + 1
        self._learn(assessment, mirrored)
        if self.spec.method == "limit":
            next_recipe, action = self._tighten(index)
        else:
            next_recipe, action = self._identify(index)
        if not assessment.trusted:
            action += (f" (not stopped on: a hole in the measured window could hide "
                       f"{assessment.hidden_m * 1e3:.2f} mm)")
        record = self._record(assessment, action, ran, planned_for)
        self._recipe = next_recipe
        return Step(record, next_recipe, False, action)

    def replay(self, measured_eta: ArrayLike, action: str, next_recipe: Recipe | None,
               next_limit: float | None, peak_m: float | None = None,
               mirrored: bool = False) -> IterationRecord:
        """Take back a trial decided on before (from the journal) without planning again: the
        same bookkeeping as `observe`, with the decision it made then."""
        assessment = self.assess(measured_eta, peak_m)
        if assessment.stop is None:
            self._learn(assessment, mirrored)
        record = self._record(assessment, action)
        if next_recipe is not None:
            self.adopt(next_recipe, next_limit)
        return record

    def _record(self, assessment: Assessment, action: str, recipe: Recipe | None = None,
                planned_for: float | None = None) -> IterationRecord:
        """Keep the trial of `recipe` (default the current one), planned for `planned_for`."""
        recipe = recipe or self.recipe
        planned_for = self._limit if planned_for is None else planned_for
        predicted = float(recipe.meta.get("predicted_eta_peak", math.nan))
        record = IterationRecord(len(self.records) + 1, recipe.name, recipe.duration,
                                 planned_for, predicted, assessment.peak, assessment.residual,
                                 assessment.cost, assessment.in_band, action)
        self.records.append(record)
        return record

    def _learn(self, assessment: Assessment, mirrored: bool) -> None:
        """What a trial the loop carries on from adds to the correction's data. Only a trial
        within the limit can be the slosh loop's best: one above it (the nominal plan on a
        flask that sloshes more) bought its low cost by breaking the limit."""
        if assessment.trusted and assessment.peak <= self.spec.eta_max \
                and assessment.cost < self._best_cost:
            self._best_cost = assessment.cost
            self._best = (len(self.records) + 1, self.recipe, self._limit)
        self._history.append((self._limit, assessment.peak))
        if self.spec.method == "model":
            padded = np.concatenate([np.asarray(self.recipe.a),
                                     np.zeros(len(assessment.measured) - self.recipe.n_samples)])
            self._trials.append(FitTrial(padded, assessment.measured, -1.0 if mirrored else 1.0))

    # ---- the two corrections ------------------------------------------------------------

    def _tighten(self, index: int) -> tuple[Recipe, str]:
        """Re-plan for the limit that should make the last measured peak the band's middle."""
        aim = self._aim
        peak = self._history[-1][1]
        limit = self._limit * aim / peak if peak > 0 else self._limit * LIMIT_RANGE[1]
        if len(self._history) >= 2:
            (l0, p0), (l1, p1) = self._history[-2:]
            proportional = p1 / l1
            # The secant only where its slope is plausible against the proportional one: the
            # grid of durations and the settle window make the peak locally flat or jumpy in
            # the limit, and a secant through two nearly equal peaks would jump far away.
            if l1 != l0 and 0.3 <= ((p1 - p0) / (l1 - l0)) / proportional <= 3.0:
                limit = l1 + (aim - p1) * (l1 - l0) / (p1 - p0)
        low, high = (f * self.spec.eta_max for f in LIMIT_RANGE)
        limit = float(np.clip(limit, low, high))
        try:
            recipe = plan(self.problem(limit), name=f"{self.name}-{index + 1}")
        except PlanningError as exc:
            return self.recipe, f"kept the previous plan: limit {limit * 1e3:.3f} mm ({exc})"
        self._limit = limit
        return recipe, f"re-planned for limit {limit * 1e3:.3f} mm"

    def _identify(self, index: int) -> tuple[Recipe, str]:
        """Fit the model's scalings to every trial so far, and re-plan on the fitted model."""
        fit = identify(self.model, self._trials, self.recipe.dt)
        limit = self._fitted_limit(fit)
        problem = self.problem(limit).model_copy(update={"model": fit.model})
        try:
            recipe = plan(problem, name=f"{self.name}-{index + 1}")
        except PlanningError as exc:
            return self.recipe, f"kept the previous plan: the fitted model has none ({exc})"
        fitted = fit.model
        factors = (f"frequency × {fitted.frequency_scale:.3f}, damping × "
                   f"{fitted.damping_scale:.3f}, gain × {fitted.gain_scale:.3f}, crest "
                   f"{fit.crest_per_m * fitted.tank.fill_height:+.3f}/h")
        if self.spec.target == "slosh" and self._best is not None:
            best_index, best_recipe, best_limit = self._best
            gain = 1.0 - self._fitted_cost(fit, recipe) / self._fitted_cost(fit, best_recipe)
            if gain < MIN_EXPECTED_GAIN:
                self._limit = best_limit
                return best_recipe, (f"kept the plan of iteration {best_index}: the fitted "
                                     f"model ({factors}) expects {gain:.1%} from a re-plan")
        self._limit = limit
        return recipe, f"re-planned on the fitted model: {factors}"

    def _fitted_cost(self, fit: ErrorModelFit, recipe: Recipe) -> float:
        """The η part of J (s) that `fit` predicts for `recipe` over its window."""
        n_window = recipe.n_samples + round(self.spec.settle / recipe.dt)
        acc = np.pad(np.asarray(recipe.a, float), (0, n_window - recipe.n_samples))
        eta = fit.model.simulate(acc, recipe.dt)
        return measured_cost(self.problem(self.spec.eta_max), eta + fit.crest_per_m * eta**2)

    @property
    def _aim(self) -> float:
        """The measured peak (m) a time loop steers for: the band's middle."""
        return (1.0 - self.spec.band / 2) * self.spec.eta_max

    def _fitted_limit(self, fit: ErrorModelFit) -> float:
        """The limit (m) a plan on the fitted model is made for: the one whose fitted crest (or
        trough) is the aim, tightened by how far the last plan on a fitted model missed it
        (the fit is still linear in the motion, and a flask that hardens sloshes at the limit a
        little differently than on average). A time plan aims at the band's middle (it sits on
        its limit, and one fitted to the limit itself lands above it as often as below); a
        slosh plan at eta_max, never loosened beyond it (its limit need not bind)."""
        aim = self._aim if self.spec.target == "time" else self.spec.eta_max
        target = aim
        if len(self._history) >= 2 and self._history[-1][1] > 0:
            # The last trial ran a plan on a fitted model (the first ran the nominal one).
            planned, peak = self._history[-1]
            target = fit.peak_for(planned) * aim / peak
            if self.spec.target == "slosh":
                target = min(target, aim)
        low, high = (f * self.spec.eta_max for f in LIMIT_RANGE)
        return float(np.clip(fit.limit_for(target), low, high))


@dataclass(frozen=True)
class ErrorModelFit:
    """What `identify` found: the scaled model, and `crest_per_m` (1/m), the measured η's
    departure from it that grows with the square, η ≈ η_model + crest_per_m·η_model² (crests
    that rise higher than troughs sink: positive)."""

    model: ScaledMSDModel
    crest_per_m: float

    def peak_for(self, limit: float) -> float:
        """The larger of crest and trough (m) where the model's η reaches ±`limit` (m)."""
        return limit + abs(self.crest_per_m) * limit**2

    def limit_for(self, peak: float) -> float:
        """The model's limit (m) whose larger extreme is `peak` (m): `peak_for` inverted."""
        # The root of L + c·L² = peak, in the form that stays exact as c goes to zero.
        return 2.0 * peak / (1.0 + math.sqrt(1.0 + 4.0 * abs(self.crest_per_m) * peak))


@dataclass(frozen=True)
class FitTrial:
    """One trial as the fit takes it: the commanded accelerations `acc` (m/s²), the measured
    `eta` (m, NaN where unmeasured), both in the recipe's direction, and `orientation`, +1 if
    the trial ran the recipe as planned and −1 if mirrored: a crest is up whichever way the arm
    moved, so in the recipe's direction a mirrored trial's crest term has the other sign."""

    acc: FloatArray
    eta: FloatArray
    orientation: float = 1.0


def identify(model: MSDModel, trials: list[FitTrial], dt: float) -> ErrorModelFit:
    """The scalings of `model` (frequency, damping, gain, and a delay) and the crest term that
    best explain the measured η of `trials`, by least squares on the exact kernel; each factor
    stays within `FIT_RANGE`, the crest term within ±`MAX_CREST` / fill height. Trials of
    different lengths (a time-optimal loop changes its duration) are padded at rest,
    unmeasured.

    The crest term is fitted because a linear fit splits the difference between crests and
    troughs: on the twin each crest of a 5 mm slosh measures 2–5 % above it and each trough as
    much below, and a time-optimal plan, which touches its limit on both, then measures its
    crests above the limit by that much."""
    n = max(t.acc.size for t in trials)
    acc = np.vstack([np.pad(t.acc, (0, n - t.acc.size)) for t in trials])
    eta = np.vstack([np.pad(t.eta, (0, n - t.eta.size), constant_values=np.nan)
                     for t in trials])
    orientation = np.array([[t.orientation] for t in trials])
    seen = np.isfinite(eta)
    low, high = np.log(FIT_RANGE[0]), np.log(FIT_RANGE[1])
    crest = MAX_CREST / model.tank.fill_height

    def scalings(x: FloatArray) -> Scalings:
        one = np.ones(len(trials))
        return Scalings(np.exp(x[0]) * one, np.exp(x[1]) * one, np.exp(x[2]) * one,
                        x[3] * one, one)

    def residual(x: FloatArray) -> FloatArray:
        predicted = simulate_scaled(model, acc, scalings(x), dt, np)
        predicted = predicted + orientation * x[4] * predicted**2
        return (predicted - np.where(seen, eta, 0.0))[seen] / 1e-3

    # Start off the delay's bound (from exactly on it the trust-region method does not move) and
    # tell it each variable's natural scale.
    fit = least_squares(residual, np.array([0.0, 0.0, 0.0, 0.1 * MAX_DELAY_S, 0.0]),
                        bounds=([low, low, low, 0.0, -crest], [high, high, high, MAX_DELAY_S,
                                                               crest]),
                        x_scale=[0.1, 0.3, 0.1, 0.1 * MAX_DELAY_S, 0.1 * crest])
    return ErrorModelFit(ScaledMSDModel.from_scalings(model, scalings(fit.x)), float(fit.x[4]))


def hidden_peak(eta: FloatArray, omega: float, dt: float) -> float:
    """The largest |η| (m) the holes of a measured series (NaN where no trusted frame, every
    `dt` s) could hide, if the liquid oscillates at `omega` (rad/s) between the frames either
    side: a crest centred in a hole h s long shows at its edges as A·cos(ωh/2), so it is at
    most the larger edge over that cosine (without bound from half a period). A hole at either
    end is taken as twice as long, its one edge on both sides. 0 without holes."""
    lost = np.concatenate([[0], np.isnan(eta).astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(lost))
    hidden = 0.0
    for start, end in zip(edges[::2], edges[1::2], strict=True):
        sides = [abs(float(eta[k])) for k in (start - 1, end) if 0 <= k < eta.size]
        if not sides:
            return math.inf
        span = (end - start + 1) * dt * (1 if len(sides) == 2 else 2)
        half = 0.5 * omega * span
        hidden = max(hidden, math.inf if half >= 0.5 * math.pi else max(sides) / math.cos(half))
    return hidden


def _as_window(eta: ArrayLike, n_window: int) -> FloatArray:
    y = np.asarray(eta, dtype=np.float64).reshape(-1)
    if y.size < n_window:
        raise ValueError(f"measured_eta has {y.size} samples, the motion and settle window "
                         f"need {n_window}")
    y = y[:n_window]
    if not np.isfinite(y).any():
        raise ValueError("measured_eta has no finite sample: nothing was measured")
    if np.isinf(y).any():
        raise ValueError("measured_eta must not hold ±inf")
    return y


def measured_cost(problem: OCPProblem, eta: FloatArray) -> float:
    """The η part of J (s) from a measured series over the motion and the settle window: the
    mean of (η/η_ref)² over the measured samples (NaN where no trusted frame) times the whole
    window's length. Summed over the measured samples alone, a trial whose camera lost frames
    (a third of them, in one daemon run on a loaded VM) looked that much calmer, and the slosh
    loop compares trials by this cost."""
    scaled = eta[np.isfinite(eta)] / problem.eta_reference
    return float(problem.dt * problem.weights.eta * eta.size * np.mean(scaled**2))
