"""The models' η on the trial's time base, and the seed's Table 1 metrics against the camera."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from plans.metrics import compare

MIN_FRAMES_FOR_METRICS = 10


@dataclass(frozen=True)
class Prediction:
    """Predicted η (m) at host monotonic times `times_ns`: one per setpoint, then the tail."""

    times_ns: NDArray[np.int64]
    eta_m: NDArray[np.float64]

    @property
    def peak_m(self) -> float:
        return float(np.max(np.abs(self.eta_m))) if self.eta_m.size else 0.0

    def at(self, times_ns: NDArray[np.int64]) -> NDArray[np.float64]:
        """η interpolated at other host times (held at the ends)."""
        t0 = self.times_ns[0]
        return np.interp((times_ns - t0) / 1e9, (self.times_ns - t0) / 1e9, self.eta_m)


class EtaModel(Protocol):
    """What predicts η: `MSDModel` and `LearnedModel` alike."""

    def simulate(self, acc: NDArray[np.float64], dt: float) -> NDArray[np.float64]: ...


def predict(model: EtaModel, acc: NDArray[np.float64], dt: float, start_ns: int,
            tail_s: float) -> Prediction:
    """η for the commanded accelerations `acc` (m/s², one per setpoint from `start_ns`), with the
    arm at rest for `tail_s` seconds after."""
    tail = np.zeros(max(1, round(tail_s / dt)))
    full = np.concatenate([acc, tail])
    times = start_ns + np.round(np.arange(full.size) * dt * 1e9).astype(np.int64)
    return Prediction(times, model.simulate(full, dt))


def trial_metrics(prediction: Prediction, times_ns: NDArray[np.int64],
                  measured_m: NDArray[np.float64]) -> dict[str, float] | None:
    """MAE, RMSE, max error (m) and P2P (%) over the frames inside the predicted window, or None
    with too few trusted frames."""
    inside = (times_ns >= prediction.times_ns[0]) & (times_ns <= prediction.times_ns[-1])
    if np.count_nonzero(inside) < MIN_FRAMES_FOR_METRICS:
        return None
    measured = measured_m[inside]
    if not np.any(measured):
        return None
    figures = compare(measured, prediction.at(times_ns[inside]))
    return {name: float(value) for name, value in figures.items()}
