"""Damp or wait: the active-settling decision after a trial, from the frames seen since it ended.

The scheduler hands over the η the camera measured since the motion stopped (NaN where a frame
was dropped or refused) and how long until the robot can move. The observer estimates the modal
state; if the estimate is poor (the model does not explain the frames, or too few frames came:
the camera went silent), or no damping move beats the free decay, the answer is to wait as
before. Otherwise it is the damping move, planned from the state propagated to its start.

A large slosh is the exception to "poor means wait". A shallow fill's first mode hardens with
amplitude (on the twin, a 30 mm wave in a 17 mm fill rings 10 % faster than a small one), so
the linear model cannot explain the frames until the wave has decayed, which takes most of the
passive wait. Its frames are still one clean damped oscillation, though, and its own free-decay
fit (frequency, damping, amplitude and phase, `plans.settling.identify.fit_decay`) gives the
first mode's state and the frequency it rings at now. A move planned on that cancels most of the
wave; the wave it leaves is small enough for the linear model, and the scheduler's next round
damps it as usual. Only a fit that explains the frames almost entirely (`DECAY_R2`) is used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from plans.models import MSDModel
from plans.models.scaled import ScaledMSDModel
from plans.recipe import Limits
from plans.settling.damping import DampingMove, plan_damping_move
from plans.settling.identify import fit_decay
from plans.settling.observer import ModalEstimate, ModalObserver

MIN_FRAMES = 20
"""Fewer trusted frames than this (about 0.1 s at 180 fps) and the estimate is not trusted."""

DECAY_R2 = 0.98
"""A large slosh's free-decay fit must explain this share of its frames' variance to be damped
on (a camera fault or a liquid that is not one clean mode explains far less)."""

LARGE_SLOSH = 10.0
"""A poor estimate is damped on its free-decay fit only if the wave's half peak-to-peak is at
least this many times the threshold: below that, the linear model's trouble is not the size."""


@dataclass(frozen=True)
class SettleDecision:
    """`move` to run (None: wait for the liquid as before) and why."""

    move: DampingMove | None
    reason: str
    estimate: ModalEstimate | None = None


def decide(model: MSDModel, eta: ArrayLike, camera_dt: float, *, threshold_m: float,
           lead_s: float, distance: float = 0.0, limits: Limits | None = None,
           measurement_std_m: float = 1e-4) -> SettleDecision:
    """Damp or wait, from the measured η (m) every `camera_dt` s since the motion ended.

    `lead_s` is the time (s) from the last frame until the damping move can start; `distance`
    (m) is where it must end (0: the same pose). The move is planned to leave the model's η
    below half the threshold, a margin for the model's own error, which the camera then checks.
    """
    frames = np.asarray(eta, dtype=np.float64)
    trusted = int(np.isfinite(frames).sum()) if frames.size else 0
    if trusted < MIN_FRAMES:
        return SettleDecision(None, f"wait: only {trusted} trusted frames (camera silent?)")
    observer = ModalObserver(model, camera_dt, measurement_std_m=measurement_std_m)
    estimate = observer.run(frames)
    state_now, how = estimate.state, "damp"
    if not estimate.reliable(max_eta_std_m=threshold_m / 2):
        large = _large_slosh(model, frames, camera_dt, threshold_m)
        if large is None:
            return SettleDecision(None, f"wait: poor estimate (NIS {estimate.nis:.1f}, η σ "
                                        f"{estimate.eta_std_m * 1e3:.3f} mm)", estimate)
        model, state_now = large
        how = f"damp on the free decay (ω₁ × {model.frequency_scale:.3f})"
    limits = limits or Limits()
    lead = max(1, round(lead_s / limits.dt))
    _, state = model.simulate(np.zeros(lead + 1), limits.dt, initial_state=state_now,
                              return_state=True)
    move = plan_damping_move(model, state, threshold_m=threshold_m / 2, distance=distance,
                             limits=limits)
    if move is None:
        return SettleDecision(None, "wait: no damping move within the limits", estimate)
    if not move.worth_it:
        return SettleDecision(None, "wait: the free decay is as quick", estimate)
    return SettleDecision(move, f"{how}: {move.duration_s:.3f} s move instead of "
                                f"{move.free_decay_s:.2f} s of free decay", estimate)


def _large_slosh(model: MSDModel, frames: np.ndarray, camera_dt: float,
                 threshold_m: float) -> tuple[ScaledMSDModel, np.ndarray] | None:
    """For a wave too large for the linear model: `model` retuned to the frequency the frames
    ring at, and the first mode's state (n_modes, 2) at the last frame from their free-decay
    fit (the other modes at rest: they have decayed). None unless the frames are a large,
    clean damped oscillation."""
    t = np.arange(frames.size) * camera_dt
    finite = np.isfinite(frames)
    omega1 = float(model.omega[0])
    decay = fit_decay(t[finite], frames[finite], omega1, float(model.zeta[0]) * omega1)
    if decay is None or decay.r2 < DECAY_R2 or decay.amplitude_m < LARGE_SLOSH * threshold_m:
        return None
    scales = {name: getattr(model, name, 1.0)
              for name in ("frequency_scale", "damping_scale", "gain_scale")}
    scales["frequency_scale"] *= decay.omega / omega1
    base = model.model_dump(exclude=set(scales))
    retuned = ScaledMSDModel(**base, **scales)
    eta, rate = decay.oscillation_at(float(t[-1] - t[finite][0]))
    state = np.zeros((retuned.n_modes, 2))
    state[0] = np.array([eta, rate]) / retuned.eta_gain[0]
    return retuned, state
