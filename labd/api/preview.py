"""`plan.preview`: what the sloshing model predicts for a recipe before it runs.

The model is simulated over the motion and a rest tail; the reply holds the peak |η|, the
residual slosh amplitude left when the motion ends, and the series decimated for plotting.
"""

from __future__ import annotations

import numpy as np
from pydantic import JsonValue

from plans.models import MSDModel
from plans.recipe import Recipe


def residual_amplitudes(model: MSDModel, state: np.ndarray) -> np.ndarray:
    """Envelope amplitude of each mode's free oscillation from modal state [x_n, ẋ_n] (m, m/s),
    in η (m): once a = 0, η_n(t) = e^{-ζωt}·A_n·cos(ω_d t − φ_n), so A_n bounds |η_n| after it."""
    x, xdot = state[..., 0], state[..., 1]
    omega, zeta = model.omega, model.zeta
    omega_d = omega * np.sqrt(1.0 - zeta**2)
    return np.abs(model.eta_gain) * np.hypot(x, (xdot + zeta * omega * x) / omega_d)


def preview(model: MSDModel, recipe: Recipe, *, points: int = 500,
            tail_s: float | None = None) -> dict[str, JsonValue]:
    """Predicted η for `recipe` with `tail_s` (s, default `recipe.settle_s`) of rest after it.

    `peak_m` is the largest |η| (m) over motion and tail, at `peak_time_s` from the start;
    `residual_m` is Σ_n A_n at the end of the motion, an upper bound on |η| from then on. The
    series `t_s`, `eta_m` has at most `points` samples, first and last included; peaks come from
    the full-rate series, not the decimated one."""
    tail_s = recipe.settle_s if tail_s is None else tail_s
    _, _, a = recipe.arrays
    eta_motion, state = model.simulate(a, recipe.dt, return_state=True)
    n_tail = round(tail_s / recipe.dt)
    eta_tail = model.simulate(np.zeros(n_tail + 1), recipe.dt, initial_state=state)[1:]
    eta = np.concatenate([eta_motion, eta_tail])
    t = np.arange(eta.size) * recipe.dt
    peak = int(np.argmax(np.abs(eta)))
    residual = residual_amplitudes(model, state)
    keep = np.unique(np.linspace(0, eta.size - 1, min(points, eta.size)).round().astype(int))
    return {
        "recipe": recipe.name,
        "dt_s": recipe.dt,
        "duration_s": recipe.duration,
        "tail_s": n_tail * recipe.dt,
        "peak_m": float(abs(eta[peak])),
        "peak_time_s": float(t[peak]),
        "residual_m": float(residual.sum()),
        "residual_by_mode_m": residual.tolist(),
        "model": {"n_modes": model.n_modes, "f1_hz": float(model.frequency[0]),
                  "zeta": float(model.zeta[0])},
        "t_s": t[keep].tolist(),
        "eta_m": eta[keep].tolist(),
    }
