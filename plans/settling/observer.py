"""The modal-state observer: a Kalman filter on the MSD model, driven by the measured η.

After a trial the liquid is still moving. To damp it actively the planner needs the modal state
[x_n (m), ẋ_n (m/s)] of every mode, which no sensor gives: the camera sees only η = Σ gain_n·x_n.
The MSD model makes the state observable from the η series (each mode rings at its own
frequency), and a Kalman filter estimates it: exact FOH prediction with the known acceleration
(zero once the robot has stopped), then an update with each trusted frame. Dropped or refused
frames (NaN) are predicted through without an update.

The filter also says whether to trust it: the normalised innovations e²/S of a consistent filter
average 1, so a mean far above that over the last frames means the model does not explain the
measurement (another liquid, a camera fault) and the caller should fall back to waiting.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import block_diag

from plans.models import MSDModel
from plans.models.modal_filter import foh_matrices

FloatArray = NDArray[np.float64]

CONSISTENT_NIS = 4.0
"""Mean normalised innovation squared (expected 1) above which the estimate counts as poor."""


@dataclass(frozen=True)
class ModalEstimate:
    """The estimated modal state at the last sample, its covariance and how well it fits.

    `state` has shape (n_modes, 2) like `MSDModel.simulate`'s states; `covariance` is the
    (2·n_modes)² covariance of that state flattened mode by mode; `eta_std_m` the standard
    deviation (m) of η predicted from it; `nis` the mean normalised innovation squared over the
    last `window` updates; `updates` how many frames were used.
    """

    state: FloatArray
    covariance: FloatArray
    eta_m: float
    eta_std_m: float
    nis: float
    updates: int

    def reliable(self, max_eta_std_m: float) -> bool:
        """True if the filter is consistent with the data and η is known to `max_eta_std_m`."""
        return (self.updates > 0 and self.nis <= CONSISTENT_NIS
                and self.eta_std_m <= max_eta_std_m)


class ModalObserver:
    """A Kalman filter on `model`'s modes at sample period `dt` (s).

    `measurement_std_m` is the camera's η noise (m, one sigma). `process_std` (m/s² per mode,
    one sigma) is an unmodelled acceleration on each mode over a sample: it covers the model's
    errors (the real liquid's damping and frequencies differ) and keeps the filter listening.
    """

    def __init__(self, model: MSDModel, dt: float, *, measurement_std_m: float = 1e-4,
                 process_std: float = 0.02, window: int = 90) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive sample period in s, got {dt!r}")
        if measurement_std_m <= 0:
            raise ValueError(f"measurement_std_m must be positive, got {measurement_std_m!r}")
        self.model = model
        self.dt = float(dt)
        self.window = window
        parts = [foh_matrices(w, z, self.dt) for w, z in zip(model.omega, model.zeta,
                                                            strict=True)]
        self.phi: FloatArray = block_diag(*(p for p, _, _ in parts))
        self.g0: FloatArray = np.concatenate([g for _, g, _ in parts])
        self.g1: FloatArray = np.concatenate([g for _, _, g in parts])
        n = 2 * model.n_modes
        self.c: FloatArray = np.zeros(n)
        self.c[0::2] = model.eta_gain
        self.r = measurement_std_m**2
        # The disturbance enters like the acceleration does: through G0 + G1 over a sample.
        drive = self.g0 + self.g1
        per_mode = [np.outer(drive[2 * m: 2 * m + 2], drive[2 * m: 2 * m + 2])
                    for m in range(model.n_modes)]
        self.q: FloatArray = process_std**2 * block_diag(*per_mode)

    def initial_covariance(self, eta_scale_m: float = 0.01) -> FloatArray:
        """A vague prior: each mode's η amplitude of order `eta_scale_m` (m)."""
        diagonal = []
        for w, gain in zip(self.model.omega, self.model.eta_gain, strict=True):
            x = eta_scale_m / gain
            diagonal += [x**2, (w * x) ** 2]
        return np.diag(diagonal)

    def run(self, eta: ArrayLike, acc: ArrayLike | None = None, *,
            initial_state: ArrayLike | None = None,
            initial_covariance: FloatArray | None = None) -> ModalEstimate:
        """Filter the measured η (m) sampled every dt (NaN where no trusted frame), with the
        container's acceleration `acc` (m/s², same samples; at rest when None)."""
        y = np.asarray(eta, dtype=np.float64)
        if y.ndim != 1 or y.size == 0:
            raise ValueError(f"eta must be a non-empty 1-d series, got shape {y.shape}")
        a = np.zeros_like(y) if acc is None else np.asarray(acc, dtype=np.float64)
        if a.shape != y.shape:
            raise ValueError(f"acc has shape {a.shape}, eta {y.shape}: they must match")
        if not np.isfinite(a).all():
            raise ValueError("acc must be finite")
        n = 2 * self.model.n_modes
        z = np.zeros(n) if initial_state is None else np.asarray(
            initial_state, dtype=np.float64).reshape(n)
        p = self.initial_covariance() if initial_covariance is None else initial_covariance
        nis: list[float] = []
        for k in range(len(y)):
            if k > 0:
                z = self.phi @ z + self.g0 * a[k - 1] + self.g1 * a[k]
                p = self.phi @ p @ self.phi.T + self.q
            if not np.isfinite(y[k]):
                continue
            s = float(self.c @ p @ self.c) + self.r
            innovation = y[k] - float(self.c @ z)
            gain = p @ self.c / s
            z = z + gain * innovation
            # Joseph form: stays symmetric positive definite over thousands of updates.
            i_kc = np.eye(n) - np.outer(gain, self.c)
            p = i_kc @ p @ i_kc.T + self.r * np.outer(gain, gain)
            nis.append(innovation**2 / s)
        recent = nis[-self.window:]
        return ModalEstimate(
            state=z.reshape(self.model.n_modes, 2), covariance=p,
            eta_m=float(self.c @ z), eta_std_m=float(np.sqrt(self.c @ p @ self.c)),
            nis=float(np.mean(recent)) if recent else float("inf"), updates=len(nis))
