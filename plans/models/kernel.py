"""The MSD model as one convolution kernel per trajectory, for models whose modal parameters are
scaled per trajectory (the learned parameter-tuning model, seed §2.3).

With the scalings constant over a trajectory, the modes are a linear time-invariant system, so η is
the acceleration convolved with one kernel, and an FFT computes it in O(T log T) for a whole batch,
differentiably. The kernel is exact for an acceleration linear between samples (first-order hold,
like `ModalFilter`): sample j's "hat" basis function (r(t+dt) − 2r(t) + r(t−dt))/dt, with r the
unit ramp, gives the kernel as a second difference of each mode's closed-form ramp response. A
transport delay τ shifts the hats, so it is exact too, and differentiable in τ.

The functions take an array namespace `xp` (numpy, or torch in training) so that inference in labd
and training compute the same thing. Float64 throughout: the ramp response grows like t/ω², and its
second difference cancels most of it. Sample 0's hat reaches back to −dt, so `acc[..., 0]` should be
zero (the flask at rest, as recipes and datasets start).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from plans.models.msd import MSDModel

Array = Any  # a numpy array or a torch tensor, as `xp` makes them


class Scalings(NamedTuple):
    """Per-trajectory departures from the nominal model, each of shape (B,).

    `frequency`, `damping`, `gain`: factors on ω_n, ζ and η_n (1 is nominal); `delay`: transport
    delay on the acceleration (s, 0 nominal); `fill_height`: factor on the tank's fill height h,
    which moves every ω_n and η gain through tanh(k_n·h) (a geometry correction).
    """

    frequency: Array
    damping: Array
    gain: Array
    delay: Array
    fill_height: Array


SCALING_NAMES: tuple[str, ...] = Scalings._fields
NOMINAL = (1.0, 1.0, 1.0, 0.0, 1.0)
"""The scalings that give the analytic model back, in `SCALING_NAMES` order."""


def _constant(values: np.ndarray, like: Array, xp: Any) -> Array:
    """`values` as an array of `xp` on the device of `like` (numpy's arrays are all on "cpu")."""
    return xp.asarray(values, device=like.device)


def ramp_response(t: Array, omega: Array, zeta: Array, xp: Any) -> Array:
    """Displacement x(t) (m) of ẍ + 2ζωẋ + ω²x = r(t), r the unit ramp (m/s² per s) from rest at
    t = 0, and 0 for t < 0. Underdamped modes only (ζ < 1)."""
    sigma = zeta * omega
    omega_d = omega * xp.sqrt(1.0 - zeta**2)
    tc = xp.where(t > 0, t, 0.0 * t)
    free = xp.exp(-sigma * tc) * (
        2.0 * zeta / omega**3 * xp.cos(omega_d * tc)
        + (2.0 * zeta**2 - 1.0) / (omega**2 * omega_d) * xp.sin(omega_d * tc)
    )
    response = tc / omega**2 - 2.0 * zeta / omega**3 + free
    return xp.where(t > 0, response, 0.0 * response)


def modal_parameters(model: MSDModel, scalings: Scalings, xp: Any) -> tuple[Array, Array, Array]:
    """ω_n (rad/s), ζ_n and η gains (m/m) under `scalings`, each of shape (B, n_modes)."""
    like = scalings.delay
    k = _constant(model.wavenumber, like, xp)[None, :]
    h = model.tank.fill_height * scalings.fill_height[:, None]
    tanh_kh = xp.tanh(k * h)
    omega = scalings.frequency[:, None] * xp.sqrt(model.g * k * tanh_kh)
    zeta = _constant(model.zeta, like, xp)[None, :] * scalings.damping[:, None]
    odd = _constant(2.0 * np.arange(model.n_modes) + 1.0, like, xp)[None, :]
    # η_n/x_n = (6h/L)·m_n/m_F = 48·tanh(k_n h)/(π³(2n+1)³): h enters only through tanh.
    gain = scalings.gain[:, None] * 48.0 * tanh_kh / (np.pi**3 * odd**3)
    return omega, zeta, gain


def kernel(model: MSDModel, scalings: Scalings, n_samples: int, dt: float, xp: Any) -> Array:
    """η (m) per unit acceleration sample (m/s²) at lags 0 … n_samples−1, shape (B, n_samples)."""
    omega, zeta, gain = (p[:, :, None] for p in modal_parameters(model, scalings, xp))
    # The hat's three ramps are the same response one sample apart: evaluate it once on lags
    # −dt … T·dt (minus the delay) and take the second difference by slicing.
    lags = (_constant(np.arange(-1, n_samples + 1) * dt, scalings.delay, xp)[None, None, :]
            - scalings.delay[:, None, None])
    ramp = ramp_response(lags, omega, zeta, xp)
    second_difference = (ramp[..., 2:] - 2.0 * ramp[..., 1:-1] + ramp[..., :-2]) / dt
    # The modes are driven by −a.
    return -(gain * second_difference).sum(axis=1)


def convolve(acc: Array, kern: Array, xp: Any) -> Array:
    """Causal convolution of `acc` (B, T) with `kern` (B, T) along time, by FFT."""
    n = acc.shape[-1]
    size = 2 * n
    spectrum = xp.fft.rfft(acc, n=size) * xp.fft.rfft(kern, n=size)
    return xp.fft.irfft(spectrum, n=size)[..., :n]


def simulate_scaled(model: MSDModel, acc: Array, scalings: Scalings, dt: float, xp: Any) -> Array:
    """η (m) for accelerations `acc` (B, T) in m/s² every `dt` s, each row with its own scalings."""
    return convolve(acc, kernel(model, scalings, acc.shape[-1], dt, xp), xp)
