"""Damp or wait: the active-settling decision after a trial, from the frames seen since it ended.

The scheduler hands over the η the camera measured since the motion stopped (NaN where a frame
was dropped or refused) and how long until the robot can move. The observer estimates the modal
state; if the estimate is poor (the model does not explain the frames, or too few frames came:
the camera went silent), or no damping move beats the free decay, the answer is to wait as
before. Otherwise it is the damping move, planned from the state propagated to its start.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from plans.models import MSDModel
from plans.recipe import Limits
from plans.settling.damping import DampingMove, plan_damping_move
from plans.settling.observer import ModalEstimate, ModalObserver

MIN_FRAMES = 20
"""Fewer trusted frames than this (about 0.1 s at 180 fps) and the estimate is not trusted."""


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
    if not estimate.reliable(max_eta_std_m=threshold_m / 2):
        return SettleDecision(None, f"wait: poor estimate (NIS {estimate.nis:.1f}, η σ "
                                    f"{estimate.eta_std_m * 1e3:.3f} mm)", estimate)
    limits = limits or Limits()
    lead = max(1, round(lead_s / limits.dt))
    _, state = model.simulate(np.zeros(lead + 1), limits.dt, initial_state=estimate.state,
                              return_state=True)
    move = plan_damping_move(model, state, threshold_m=threshold_m / 2, distance=distance,
                             limits=limits)
    if move is None:
        return SettleDecision(None, "wait: no damping move within the limits", estimate)
    if not move.worth_it:
        return SettleDecision(None, "wait: the free decay is as quick", estimate)
    return SettleDecision(move, f"damp: {move.duration_s:.3f} s move instead of "
                                f"{move.free_decay_s:.2f} s of free decay", estimate)
