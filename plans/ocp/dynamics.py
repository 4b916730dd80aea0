"""Sloshing dynamics as CasADi functions, for the shooting solvers (IPOPT).

A `ShootingDynamics` advances a state by one sample, z_{k+1} = step(z_k, a_k, a_{k+1}), with the
acceleration linear in between, and reads the outputs η/η_ref and η̇/(ω₁η_ref) from a state. Three
sources fit that shape:

- `exact_msd`: the MSD model's exact FOH matrices (`plans.ocp.prediction`), the reference;
- `from_ode`: any CasADi-expressible ODE ż = f(z, a), integrated by fixed-step RK4 (what a
  nonlinear or enhanced model provides);
- a black box (a neural network in ONNX, say) wrapped as a `casadi.Function` and passed as
  `step` directly, solved with `expand=False`. That path is not exercised by the tests, and a
  Python `casadi.Callback` that leaves derivatives to finite differences is very slow (a few
  IPOPT iterations a minute at N = 200, measured); give it its Jacobian.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from plans.models import MSDModel
from plans.ocp.prediction import ModalPrediction

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ShootingDynamics:
    """One-sample dynamics `step(z, a0, a1) → z⁺` with outputs `eta(z)` and `rate(z)`.

    Outputs are normalised: eta is η/η_ref and rate is η̇/(ω₁η_ref), so costs and bounds stay
    near one whatever the model's own state units are.
    """

    step: ca.Function
    eta: ca.Function
    rate: ca.Function
    n_state: int

    @classmethod
    def exact_msd(cls, prediction: ModalPrediction) -> ShootingDynamics:
        """The linear MSD model's exact discretisation (scaled modal states)."""
        n = prediction.n_state
        z, a0, a1 = ca.SX.sym("z", n), ca.SX.sym("a0"), ca.SX.sym("a1")
        phi, g0, g1 = (ca.DM(x) for x in (prediction.phi, prediction.g0, prediction.g1))
        step = ca.Function("msd_foh", [z, a0, a1], [phi @ z + g0 * a0 + g1 * a1])
        return cls(step, *_readouts(z, prediction), n)

    @classmethod
    def from_ode(cls, rhs: ca.Function, eta: ca.Function, rate: ca.Function, n_state: int,
                 dt: float, substeps: int = 1) -> ShootingDynamics:
        """ż = rhs(z, a) integrated over one sample `dt` (s) by `substeps` RK4 steps.

        The acceleration is interpolated linearly between a0 and a1, as on the controller.
        """
        z, a0, a1 = ca.SX.sym("z", n_state), ca.SX.sym("a0"), ca.SX.sym("a1")
        h = dt / substeps
        state = z
        for i in range(substeps):
            state = rk4(rhs, state, a0 + (a1 - a0) * i / substeps,
                        a0 + (a1 - a0) * (i + 0.5) / substeps,
                        a0 + (a1 - a0) * (i + 1) / substeps, h)
        return cls(ca.Function("ode_rk4", [z, a0, a1], [state]), eta, rate, n_state)

    def rollout(self, acc: FloatArray, initial: FloatArray | None = None) -> FloatArray:
        """States at every sample for accelerations `acc` (m/s²), shape (len(acc), n_state)."""
        z0 = np.zeros(self.n_state) if initial is None else initial
        accumulate = self.step.mapaccum(len(acc) - 1)
        later = np.asarray(accumulate(z0, acc[:-1][None, :], acc[1:][None, :]))
        return np.vstack([z0, later.T])


def rk4(rhs: ca.Function, z: ca.SX, a_start: ca.SX, a_mid: ca.SX, a_end: ca.SX,
        h: float | ca.SX) -> ca.SX:
    """One classic Runge-Kutta step of ż = rhs(z, a) over `h` with the input's three values."""
    k1 = rhs(z, a_start)
    k2 = rhs(z + h / 2 * k1, a_mid)
    k3 = rhs(z + h / 2 * k2, a_mid)
    k4 = rhs(z + h * k3, a_end)
    return z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def msd_rhs(model: MSDModel, eta_ref: float) -> ca.Function:
    """The MSD model as a continuous ODE in the scaled modal states of `ModalPrediction`.

    Per mode, with ξ = [gain·x, gain·ẋ/ω]/η_ref: ξ̇₀ = ω ξ₁ and
    ξ̇₁ = −ω ξ₀ − 2ζω ξ₁ − gain/(ω η_ref)·a.
    """
    n = 2 * model.n_modes
    z, a = ca.SX.sym("z", n), ca.SX.sym("a")
    rows = []
    for m in range(model.n_modes):
        w, zeta, gain = (float(x[m]) for x in (model.omega, model.zeta, model.eta_gain))
        rows += [w * z[2 * m + 1],
                 -w * z[2 * m] - 2 * zeta * w * z[2 * m + 1] - gain / (w * eta_ref) * a]
    return ca.Function("msd_ode", [z, a], [ca.vertcat(*rows)])


def msd_readouts(prediction: ModalPrediction) -> tuple[ca.Function, ca.Function]:
    """The η/η_ref and η̇/(ω₁η_ref) read-outs of the scaled modal state."""
    return _readouts(ca.SX.sym("z", prediction.n_state), prediction)


def _readouts(z: ca.SX, prediction: ModalPrediction) -> tuple[ca.Function, ca.Function]:
    eta = ca.Function("eta", [z], [ca.dot(ca.DM(prediction.eta_row), z)])
    rate = ca.Function("rate", [z], [ca.dot(ca.DM(prediction.rate_row), z)])
    return eta, rate
