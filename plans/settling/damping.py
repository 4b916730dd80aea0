"""The damping move: a short motion that brings a sloshing liquid to rest (active settling).

Given the modal state at the move's start (from `plans.settling.observer`, propagated to when the
liquid first feels the move), find the shortest rest-to-rest move of `distance` (0: return to the
same pose; else to where the next trial starts) that leaves every mode of the model at rest,
within every motion limit, and with the flask never more than `max_excursion` beyond the segment
between the two poses.

The move is planned in closed form. On the exact first-order-hold discretisation the terminal
modal state is linear in the accelerations (z_N = Φᴺz₀ + Σ_j Q_{N−j}·a_j, with
Q_q = Φ^{q−1}G0 + Φ^q G1), and so are the terminal velocity and position. For a candidate length
N the move is the least-jerk acceleration profile (min Σ(Δa)²) with a₀ = a_N = 0 that ends at
rest at `distance` and leaves the first mode exactly at rest; the higher modes, small and quick
to decay, are damped softly (their terminal η weighed against the jerk), since cancelling all of
them exactly would need a far longer move. That is one linear (KKT) solve, reduced to a banded
one. The first N, in steps of `SEARCH_STEP`, whose profile passes the limits and leaves the
model's |η| bound below the threshold is the move. An optimiser per length, as before, spent
0.1–0.5 s of the liquid's time before the move could start; this takes milliseconds.

The move is worth making only when it is shorter than waiting for the free decay; `free_decay_s`
says how long that wait would be.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError
from scipy.linalg import solve_banded

from plans.models import MSDModel
from plans.models.modal_filter import foh_matrices
from plans.ocp.prediction import terminal_map
from plans.recipe import Limits, Recipe, integrate

FloatArray = NDArray[np.float64]

SEARCH_STEP = 5
"""Samples between candidate move lengths (20 ms at 4 ms): finer buys little on a 0.3 s period."""

SHORTEST = 20
"""The shortest move tried (samples): cancelling a 3 Hz mode while returning to the pose takes
a good part of its period, and shorter candidates only fail the limits."""

SOFT_SHARE = 0.1
"""The higher modes' terminal η (a share of the threshold) that costs as much as one jerk-limit
step of Δa: they are small and decay fast, so they are damped softly, the first mode exactly."""


@dataclass(frozen=True)
class DampingMove:
    """The planned move, the model's |η| bound (m) once it has ended, and what waiting costs."""

    recipe: Recipe
    envelope_after_m: float
    free_decay_s: float
    """How long (s) the liquid would take to fall below the threshold by itself."""
    model: MSDModel
    """The model the move was planned on."""
    start_state: FloatArray
    """The modal state (n_modes, 2) it was planned from, when the liquid feels its first
    sample: with `model`, what the liquid would have done without it."""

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


class _ModalMaps:
    """Per mode, Φ^p for p = 0…n and Q_q = Φ^{q−1}G0 + Φ^q G1 for q = 1…n: the terminal state
    of a move of N intervals is Φᴺz₀ + Σ_j Q_{N−j}·a_j over its interior samples j."""

    def __init__(self, model: MSDModel, dt: float, n: int) -> None:
        modes = model.n_modes
        self.powers = np.empty((n + 1, modes, 2, 2))
        self.q = np.zeros((n + 1, modes, 2))
        p = np.arange(n + 1)
        for m in range(modes):
            phi, g0, g1 = foh_matrices(float(model.omega[m]), float(model.zeta[m]), dt)
            # Φ^p for every p at once through Φ's eigenvalues (a complex pair: ζ < 1).
            values, vectors = np.linalg.eig(phi)
            inverse = np.linalg.inv(vectors)
            self.powers[:, m] = np.einsum("ij,pj,jk->pik", vectors, values[None, :] ** p[:, None],
                                          inverse).real
            self.q[1:, m] = self.powers[:-1, m] @ g0 + self.powers[1:, m] @ g1

    def terminal(self, n: int, state: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(2·modes × (n−1)) map from the interior accelerations, and the free terminal state."""
        columns = self.q[n - 1: 0: -1]  # q = N−j for j = 1 … N−1
        matrix = columns.reshape(n - 1, -1).T
        free = np.einsum("mij,mj->mi", self.powers[n], state).reshape(-1)
        return matrix, free


def _least_jerk(n: int, exact: FloatArray, targets: FloatArray, soft: FloatArray,
                soft_free: FloatArray, soft_weight: float) -> FloatArray | None:
    """The interior accelerations a₁…a_{N−1} (a₀ = a_N = 0) minimising
    Σ(Δa)² + `soft_weight`·|`soft`·a + `soft_free`|² subject to `exact`·a = `targets`; None if
    the exact rows cannot be met (too short a move for them to be independent).

    With y = soft·a + soft_free as extra variables, the Hessian is tridiagonal in a and
    diagonal in y, so the KKT system reduces through a banded solve to its small Schur
    complement, one row per constraint: milliseconds, and no multithreaded BLAS on a busy
    machine."""
    interior = n - 1
    rows_a = np.vstack([exact, -soft])  # [exact; −soft]·a + [0; I]·y = [targets; soft_free]
    c = np.concatenate([targets, soft_free])
    banded = np.zeros((3, interior))  # 2·DᵀD: 4 on the diagonal, −2 beside it
    banded[0, 1:], banded[1], banded[2, :-1] = -2.0, 4.0, -2.0
    h_inv_at = solve_banded((1, 1), banded, rows_a.T)
    schur = rows_a @ h_inv_at
    n_exact = exact.shape[0]
    schur[n_exact:, n_exact:] += np.eye(soft.shape[0]) / (2.0 * soft_weight)
    try:
        multipliers = np.linalg.solve(schur, -c)
    except np.linalg.LinAlgError:
        return None
    a = -h_inv_at @ multipliers
    scale = np.max(np.abs(targets)) if targets.size else 0.0
    if not np.all(np.abs(exact @ a - targets) <= 1e-6 * max(scale, 1e-12)):
        return None
    return a


def _within(s: FloatArray, v: FloatArray, a: FloatArray, limits: Limits, distance: float,
            max_excursion: float) -> bool:
    """The profile keeps the motion limits and stays near the segment between the poses."""
    dt = limits.dt
    return bool(np.max(np.abs(a)) <= limits.a_max
                and np.max(np.abs(np.diff(a))) <= limits.j_max * dt
                and np.max(np.abs(v)) <= limits.v_max
                and s.max() <= max(0.0, distance) + max_excursion
                and s.min() >= min(0.0, distance) - max_excursion)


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
    dt = limits.dt
    longest = int(max_duration / dt)
    maps = _ModalMaps(model, dt, longest)
    # η amplitude per unit of each mode's terminal [x, ẋ]: the soft terms are in metres of η.
    to_eta = np.column_stack([model.eta_gain, model.eta_gain / model.omega]).reshape(-1)
    weight = (limits.j_max * dt / (SOFT_SHARE * threshold_m)) ** 2
    for n in range(SHORTEST, longest + 1, SEARCH_STEP):
        modal, free = maps.terminal(n, state)
        modal, free = modal * to_eta[:, None], free * to_eta
        kinematic = terminal_map(n + 1, dt)[:, 1:-1]
        exact = np.vstack([modal[:2], kinematic])
        targets = np.concatenate([-free[:2], [0.0, distance]])
        interior = _least_jerk(n, exact, targets, modal[2:], free[2:], weight)
        if interior is None:
            continue
        a = np.concatenate([[0.0], interior, [0.0]])
        s, v = integrate(a, dt)
        if not _within(s, v, a, limits, distance, max_excursion):
            continue
        move = _as_move(model, state, a, s, v, limits, distance, threshold_m, name)
        if move is not None and move.envelope_after_m <= threshold_m:
            return move
    return None


def _as_move(model: MSDModel, state: FloatArray, a: FloatArray, s: FloatArray, v: FloatArray,
             limits: Limits, distance: float, threshold_m: float,
             name: str) -> DampingMove | None:
    """The profile as a validated recipe, with the model's |η| bound after it."""
    v[-1], s[-1] = 0.0, distance
    _, end = model.simulate(a, limits.dt, initial_state=state, return_state=True)
    bound = envelope(model, end)
    meta = {"generator": "damping", "threshold_m": threshold_m, "envelope_after_m": bound,
            "initial_envelope_m": envelope(model, state), "distance_m": distance,
            "model": model.model_dump(mode="json")}
    try:
        recipe = Recipe.from_arrays(name, s, v, a, dt=limits.dt, settle_s=0.0, meta=meta,
                                    limits=limits)
    except ValidationError:
        # Rounding at the edge of a limit: this length is not offered, and the recipe check
        # keeps a move that breaks a limit from ever leaving the planner.
        return None
    return DampingMove(recipe, bound, free_decay_time(model, state, threshold_m), model, state)
