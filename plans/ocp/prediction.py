"""Exact linear prediction of the MSD model and of the kinematics on the sample grid.

The acceleration a is linear between samples (the controller interpolates linearly, and the
model's FOH discretisation assumes the same), so every map here is exact, not an approximation:

- modes: ξ_{k+1} = Φ ξ_k + G0 a_k + G1 a_{k+1} (`plans.models.modal_filter.foh_matrices`);
- velocity: v_{k+1} = v_k + dt/2·(a_k + a_{k+1}) (the trapezoid rule is exact for linear a);
- position: s_{k+1} = s_k + dt/2·(v_k + v_{k+1}) + dt²/12·(a_k − a_{k+1}) (trapezoid plus its
  cubic correction), the same rules `plans.recipe.integrate` and `check_limits` apply.

The modal state is scaled so the optimisers see numbers near one: for mode n,
ξ = [gain_n·x_n, gain_n·ẋ_n/ω_n]/η_ref, so η/η_ref = Σ_n ξ_{2n} and
η̇/(ω₁η_ref) = Σ_n (ω_n/ω₁)·ξ_{2n+1}.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import block_diag

from plans.models import MSDModel
from plans.models.modal_filter import foh_matrices

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ModalPrediction:
    """The scaled, exactly discretised modes of one model at one sample period.

    `phi` (n×n), `g0` and `g1` (n,) advance the scaled state one sample; `eta_row` and
    `rate_row` (n,) read η/η_ref and η̇/(ω₁η_ref) from it; `scale` (n,) turns a scaled state back
    into the model's [x_n (m), ẋ_n (m/s)] layout: z = ξ / scale.
    """

    dt: float
    eta_ref: float
    phi: FloatArray
    g0: FloatArray
    g1: FloatArray
    eta_row: FloatArray
    rate_row: FloatArray
    scale: FloatArray

    @classmethod
    def from_model(cls, model: MSDModel, dt: float, eta_ref: float) -> ModalPrediction:
        """Discretise `model` at `dt` (s) with states scaled by `eta_ref` (m)."""
        parts = [foh_matrices(w, z, dt) for w, z in zip(model.omega, model.zeta, strict=True)]
        scale = np.column_stack([model.eta_gain, model.eta_gain / model.omega]).ravel() / eta_ref
        phi = block_diag(*(p for p, _, _ in parts))
        phi = scale[:, None] * phi / scale[None, :]
        g0 = scale * np.concatenate([g for _, g, _ in parts])
        g1 = scale * np.concatenate([g for _, _, g in parts])
        n = 2 * model.n_modes
        eta_row = np.zeros(n)
        eta_row[0::2] = 1.0
        rate_row = np.zeros(n)
        rate_row[1::2] = model.omega / model.omega[0]
        return cls(dt, eta_ref, phi, g0, g1, eta_row, rate_row, scale)

    @property
    def n_state(self) -> int:
        return len(self.g0)

    def free_response(self, rows: FloatArray, n_steps: int) -> FloatArray:
        """rows·Φ^j for j = 1 … n_steps, shape (n_steps, n_state).

        With the robot at rest after the motion (a = 0), the output `rows·ξ` j samples after the
        last one is this matrix's j-th row times the terminal state.
        """
        out = np.empty((n_steps, self.n_state))
        current = rows.copy()
        for j in range(n_steps):
            current = current @ self.phi
            out[j] = current
        return out

    def predict(self, acc: FloatArray) -> FloatArray:
        """Scaled states ξ_k at every sample for accelerations `acc` (m/s²), from rest.

        A plain recursion, used to warm-start the shooting solvers and to check them.
        """
        states = np.zeros((len(acc), self.n_state))
        for k in range(len(acc) - 1):
            states[k + 1] = self.phi @ states[k] + self.g0 * acc[k] + self.g1 * acc[k + 1]
        return states


def terminal_map(n_samples: int, dt: float) -> FloatArray:
    """The 2×n matrix taking the accelerations (m/s²) to the terminal [v_N (m/s), s_N (m)].

    With a linear between samples, v(T) = ∫a dt and s(T) = ∫(T − t)·a(t) dt. Sample j's hat
    function weighs dt in v and dt·(T − t_j) in s; the half hats at the ends weigh dt/2 in v and
    T·dt/2 − dt²/6 (start) or dt²/6 (end) in s.
    """
    duration = (n_samples - 1) * dt
    v_weights = np.full(n_samples, dt)
    v_weights[[0, -1]] = dt / 2
    s_weights = dt * (duration - np.arange(n_samples) * dt)
    s_weights[0] = duration * dt / 2 - dt**2 / 6
    s_weights[-1] = dt**2 / 6
    return np.vstack([v_weights, s_weights])


def hit_endpoints(acc: FloatArray, dt: float, distance: float) -> FloatArray:
    """`acc` with a_0 = a_N = 0, corrected by the least change that makes v_N = 0, s_N = distance.

    Solvers meet equality constraints to their tolerance (about 1e-9, 1e-7 on the learned
    model's dense programs); this makes them hold to rounding, so the recipe ends exactly at rest
    at the requested distance. The change is least in a norm weighted by k·(N − k), so it fades
    to nothing at both ends. There a time-optimal motion leaves and reaches rest at the jerk limit,
    and the plain least change, largest at the first sample (where s_N weighs most), would spend
    the planners' whole margin on the jerk: a 1e-7 m miss is about 1e-4 m/s³ of jerk there.
    """
    a = np.array(acc, dtype=np.float64)
    a[0] = a[-1] = 0.0
    full = terminal_map(len(a), dt)
    interior = full[:, 1:-1]
    k = np.arange(1, len(a) - 1)
    weight = k * (len(a) - 1 - k) / (len(a) - 1) ** 2
    miss = np.array([0.0, distance]) - full @ a
    a[1:-1] += weight * (interior.T @ np.linalg.solve((interior * weight) @ interior.T, miss))
    return a
