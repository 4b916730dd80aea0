"""The recorded prediction and the measured η are on the same motion: through the real simulated
daemon, with a twin whose liquid is the analytic model itself (no transport delay, no mismatch),
the best lag between `/model/eta` and `/slosh/eta` in the MCAP files is about a camera frame,
where it was the whole actuation delay (55 ms, ten frames) before, and the delay the trials
recorded is the RTC FIFO's plus the emulated servo's lag.

The lag left is the feedback's staleness beyond the half cycle `plans.delay` allows for: a
reading the emulator published late looks like a later arm. It grows with the host's load
(-1 to -4 ms on a 2-core VM at load 4, to -8 ms at load 7), and a trial whose emulator stalled
outright (its FIFO ran dry, the arm held) is off by more; so the median trial is held to it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from numpy.typing import NDArray

from drivers.kawasaki.emulator import EmulatorConfig
from labd.config import SIM_BUFFER_DEPTH
from labd.recorder.topics import MODEL_ETA, SLOSH_ETA
from plans import profiles
from tests.daemon_helpers import QUICK_POLICY, item_states, running, wait_for

pytestmark = pytest.mark.slow

FRAME_S = 1 / 180
IDENTITY_TWIN = {"LABD_TWIN__DELAY_S": "0", "LABD_TWIN__DAMPING_SCALE": "1",
                 "LABD_TWIN__GAIN_SCALE": "1", "LABD_TWIN__HARDENING": "0",
                 "LABD_TWIN__CREST_ASYMMETRY": "0"}


def aligned_series(path: Path) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                        NDArray[np.float64], NDArray[np.float64]]:
    """From a trial file: the measured frames' times (s from the prediction's start) and η (m),
    over the prediction's span less 0.1 s at either end, and the prediction's times and η."""
    series: dict[str, list[tuple[int, dict]]] = {MODEL_ETA: [], SLOSH_ETA: []}
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=list(series)):
            series[channel.topic].append((message.log_time, json.loads(message.data)))
    model = sorted(series[MODEL_ETA], key=lambda tm: tm[0])
    t_model = np.array([t for t, _ in model], dtype=np.int64)
    frames = [(t, m["eta_m"]) for t, m in series[SLOSH_ETA] if m["ok"]]
    t_frames = np.array([t for t, _ in frames], dtype=np.int64)
    inside = (t_frames >= t_model[0] + 100_000_000) & (t_frames <= t_model[-1] - 100_000_000)
    return ((t_frames[inside] - t_model[0]) / 1e9, np.array([e for _, e in frames])[inside],
            (t_model - t_model[0]) / 1e9, np.array([m["analytic"] for _, m in model]))


def best_lag_s(trial: tuple[NDArray[np.float64], ...]) -> float:
    """The shift τ (s) of the prediction that best fits the measured frames, in least squares
    on a 0.5 ms grid over ±0.1 s (τ > 0: the measurement lags)."""
    t, eta, t_model, predicted = trial
    lags = np.arange(-0.1, 0.1 + 1e-9, 0.0005)
    sse = [float(np.sum((eta - np.interp(t - lag, t_model, predicted)) ** 2)) for lag in lags]
    return float(lags[int(np.argmin(sse))])


def test_prediction_and_measurement_are_aligned_in_the_recorded_files(tmp_path: Path) -> None:
    recipes = [profiles.cycloidal(0.1, 0.6, name="al-cyc", settle_s=1.0),
               profiles.trapezoid(-0.12, 0.8, name="al-trap", settle_s=1.0),
               profiles.poly345(0.12, 0.7, name="al-345", settle_s=1.0)]
    with running(tmp_path, **IDENTITY_TWIN) as (daemon, client):
        ids = client.add(recipes=recipes, name="align", policy=QUICK_POLICY)["item_ids"]
        wait_for(lambda: set(item_states(client, ids)) <= {"done", "failed", "aborted"}, 300,
                 "the campaign", daemon)
        results = [client.call("queue.get", {"id": i})["results"][-1] for i in ids]
    servo = EmulatorConfig()
    servo_lag = 2 * servo.servo_damping / (2 * np.pi * servo.servo_bandwidth_hz)  # 26.5 ms
    fifo = SIM_BUFFER_DEPTH * 0.004  # 32 ms, the FIFO's depth
    assert [result["status"] for result in results] == ["done"] * 3, results
    actuations = [result["details"]["actuation"] for result in results]
    # A trial whose emulator the loaded VM stalled badly may not be measurable (and falls back).
    delays = [a["delay_s"] for a in actuations if a["measured"]]
    assert len(delays) >= 2, actuations
    # The first sample plays once `depth` have arrived, depth − 1 cycles after it was sent, at a
    # tick half a cycle later on average; the emulator reports the servo's position at the end
    # of each tick's cycle, one cycle early; then the servo's lag: 52.5 ms, within two cycles.
    expected = fifo - 0.004 + 0.002 - 0.004 + servo_lag
    assert float(np.median(delays)) == pytest.approx(expected, abs=0.008), delays
    # The loaded VM's synthetic camera may drop most of a trial's frames: those are not judged.
    trials = [trial for trial in (aligned_series(Path(r["file_path"])) for r in results)
              if trial[0].size >= 60]
    assert len(trials) >= 2, "the camera dropped nearly every frame"
    assert all(np.max(np.abs(eta)) > 1e-3 for _, eta, _, _ in trials)  # the moves sloshed
    lags = [best_lag_s(trial) for trial in trials]
    assert abs(float(np.median(lags))) < 1.5 * FRAME_S, (lags, delays)
