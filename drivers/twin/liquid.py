"""The digital twin's liquid "truth": how the simulated flask really sloshes.

It is the analytic MSD model (`plans.models.MSDModel`) with the flaws the seed found in its real
flask (seed §4.1) put back in, so that validating the analytic model against the twin has a real
mismatch to find:

- a phase lag: a transport delay on the acceleration (and, if configured, shifted natural
  frequencies);
- peaks that the model overestimates: a modal gain below one;
- slower decay than predicted: less damping than the ζ law gives;
- a mild amplitude nonlinearity: a hardening spring on the first mode (shallow fill, h/L below
  0.3368, hardens) and crests that rise higher than troughs sink.

Each mode obeys

    ẍ_n + 2ζ'ω'_n ẋ_n + ω'_n² (1 + κ_n (η_0/h)²) x_n = −a(t − τ)

with ω' = frequency_scale·ω, ζ' = damping_scale·ζ, κ only on mode 0, and the wall height is
η_lin = gain_scale·Σ η_n,  η = η_lin + γ·η_lin²/h. Integrated with fixed-step RK4 (input linear
between samples); SI units throughout.

`LiquidTruth.simulate` runs a whole acceleration record (batch, offline); `LiquidTwin` follows
position samples online, as the servo reports them, and answers η at any later host time.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from functools import cached_property
from operator import itemgetter

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field

from plans.models import MSDModel
from plans.models.modal_filter import as_signal

FloatArray = NDArray[np.float64]


class LiquidTruthConfig(BaseModel):
    """How the twin's liquid departs from the analytic model. All 1 / 0 gives the model back.

    The defaults are calibrated so that the analytic model against the twin, on a mixed set of
    profiles, lands near the seed's Table 1 (see `drivers.twin.calibration`).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    frequency_scale: float = Field(default=1.0, gt=0.5, le=2.0, allow_inf_nan=False,
                                   description="true ω_n / model ω_n")
    damping_scale: float = Field(default=0.55, ge=0.0, le=10.0, allow_inf_nan=False,
                                 description="true ζ / model ζ (below 1: slower decay)")
    gain_scale: float = Field(default=0.93, gt=0.0, le=2.0, allow_inf_nan=False,
                              description="true η per mode / model η per mode")
    delay_s: float = Field(default=0.03, ge=0.0, le=0.5, allow_inf_nan=False,
                           description="transport delay on the acceleration (s)")
    hardening: float = Field(default=0.22, ge=-0.5, le=5.0, allow_inf_nan=False,
                             description="κ: first-mode stiffness grows by κ·(η_0/h)²")
    crest_asymmetry: float = Field(default=0.1, ge=-1.0, le=1.0, allow_inf_nan=False,
                                   description="γ: η = η_lin + γ·η_lin²/h")
    max_step_s: float = Field(default=0.002, gt=0.0, le=0.01, allow_inf_nan=False,
                              description="longest RK4 step (s)")


class LiquidTruth:
    """The truth model of one tank: the analytic `model`'s modes, altered by `config`."""

    def __init__(self, model: MSDModel, config: LiquidTruthConfig | None = None) -> None:
        self.model = model
        self.config = config or LiquidTruthConfig()
        c = self.config
        self.omega: FloatArray = model.omega * c.frequency_scale
        self.zeta: FloatArray = model.zeta * c.damping_scale
        self.gain: FloatArray = model.eta_gain * c.gain_scale
        self.kappa: FloatArray = np.zeros(model.n_modes)
        self.kappa[0] = c.hardening
        self._h = model.tank.fill_height

    @cached_property
    def n_modes(self) -> int:
        return self.model.n_modes

    def zero_state(self, batch: tuple[int, ...] = ()) -> FloatArray:
        """Liquid at rest: modal state [x_n (m), ẋ_n (m/s)], shape (*batch, n_modes, 2)."""
        return np.zeros((*batch, self.n_modes, 2))

    def eta(self, state: FloatArray) -> FloatArray:
        """Wall height η (m) of modal states of shape (..., n_modes, 2)."""
        linear = np.einsum("...m,m->...", state[..., 0], self.gain)
        return linear + self.config.crest_asymmetry * linear**2 / self._h

    def _derivative(self, state: FloatArray, acc: FloatArray) -> FloatArray:
        x, v = state[..., 0], state[..., 1]
        eta0 = self.model.eta_gain[0] * x[..., :1]
        stiffness = self.omega**2 * (1.0 + self.kappa * (eta0 / self._h) ** 2)
        dv = -2.0 * self.zeta * self.omega * v - stiffness * x - acc[..., None]
        return np.stack((v, dv), axis=-1)

    def step(self, state: FloatArray, a0: ArrayLike, a1: ArrayLike, dt: float) -> FloatArray:
        """Advance `state` by `dt` s with the (already delayed) acceleration going linearly from
        `a0` to `a1` (m/s²). Steps longer than `max_step_s` are split."""
        n = max(1, math.ceil(dt / self.config.max_step_s - 1e-9))
        h = dt / n
        a0 = np.asarray(a0, dtype=np.float64)
        da = (np.asarray(a1, dtype=np.float64) - a0) / n
        for i in range(n):
            lo = a0 + i * da
            mid, hi = lo + 0.5 * da, lo + da
            k1 = self._derivative(state, lo)
            k2 = self._derivative(state + 0.5 * h * k1, mid)
            k3 = self._derivative(state + 0.5 * h * k2, mid)
            k4 = self._derivative(state + h * k3, hi)
            state = state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return state

    def simulate(self, acc: ArrayLike, dt: float) -> FloatArray:
        """True η (m) for accelerations `acc` (m/s², last axis time) sampled every `dt` s, liquid at
        rest before the first sample. Leading axes are a batch."""
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive finite sample period in s, got {dt!r}")
        a = delayed(as_signal(acc), dt, self.config.delay_s)
        state = self.zero_state(a.shape[:-1])
        out = np.empty_like(a)
        out[..., 0] = self.eta(state)
        for k in range(1, a.shape[-1]):
            state = self.step(state, a[..., k - 1], a[..., k], dt)
            out[..., k] = self.eta(state)
        return out


class _ScalarModes:
    """`LiquidTruth.step` for one state, on Python floats: the online twin integrates a 4-mode
    state in 2 ms steps for every camera frame, where numpy's per-call overhead made it cost
    0.3 ms a frame (12 % of the daemon's GIL time, the most of anything simulated). The same
    arithmetic in the same order, so it agrees with `step` to rounding."""

    def __init__(self, truth: LiquidTruth) -> None:
        self.omega2 = (truth.omega**2).tolist()
        self.damping = (2.0 * truth.zeta * truth.omega).tolist()
        self.kappa = truth.kappa.tolist()
        self.eta0_gain = float(truth.model.eta_gain[0])
        self.inverse_h = 1.0 / truth._h
        self.max_step_s = truth.config.max_step_s

    def _derivative(self, x: list[float], v: list[float],
                    acc: float) -> tuple[list[float], list[float]]:
        ratio = self.eta0_gain * x[0] * self.inverse_h
        ratio2 = ratio * ratio
        dv = [-c * vn - w2 * (1.0 + k * ratio2) * xn - acc
              for c, w2, k, xn, vn in zip(self.damping, self.omega2, self.kappa, x, v,
                                          strict=True)]
        return v, dv

    def step(self, x: list[float], v: list[float], a0: float, a1: float,
             dt: float) -> tuple[list[float], list[float]]:
        """Positions `x` and velocities `v` of the modes after `dt` s (see `LiquidTruth.step`)."""
        n = max(1, math.ceil(dt / self.max_step_s - 1e-9))
        h = dt / n
        da = (a1 - a0) / n
        for i in range(n):
            lo = a0 + i * da
            mid, hi = lo + 0.5 * da, lo + da
            k1x, k1v = self._derivative(x, v, lo)
            k2x, k2v = self._derivative([a + 0.5 * h * b for a, b in zip(x, k1x, strict=True)],
                                        [a + 0.5 * h * b for a, b in zip(v, k1v, strict=True)],
                                        mid)
            k3x, k3v = self._derivative([a + 0.5 * h * b for a, b in zip(x, k2x, strict=True)],
                                        [a + 0.5 * h * b for a, b in zip(v, k2v, strict=True)],
                                        mid)
            k4x, k4v = self._derivative([a + h * b for a, b in zip(x, k3x, strict=True)],
                                        [a + h * b for a, b in zip(v, k3v, strict=True)], hi)
            x = [a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                 for a, b1, b2, b3, b4 in zip(x, k1x, k2x, k3x, k4x, strict=True)]
            v = [a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                 for a, b1, b2, b3, b4 in zip(v, k1v, k2v, k3v, k4v, strict=True)]
        return x, v


def delayed(acc: FloatArray, dt: float, delay_s: float) -> FloatArray:
    """`acc` (last axis time, period `dt`) delayed by `delay_s`, linear between samples, and zero
    before the record starts."""
    if delay_s == 0.0:
        return acc
    t = np.arange(acc.shape[-1]) * dt
    rows = acc.reshape(-1, acc.shape[-1])
    shifted = np.stack([np.interp(t - delay_s, t, row, left=0.0) for row in rows])
    return shifted.reshape(acc.shape)


class LiquidTwin:
    """The truth model following the flask's measured position online.

    `add_motion(t_ns, s_m)` takes the flask's position s along its axis (m) at host monotonic time
    `t_ns`, as the servo reports it. The acceleration is estimated by a least-squares parabola
    through the last `window` samples, which tolerates uneven sample times, and is assigned to the
    window's centre; the truth's own delay (at least half a window) keeps that causal.
    `eta_at(t_ns)` integrates the liquid up to `t_ns` and returns η (m). Both may be called from
    different threads. Before any motion the flask is at rest.

    With `wait_for_motion_s` > 0, `eta_at` first waits up to that long (s) for the motion to
    cover `t_ns`. A host stall holds the emulator's tick thread, and a camera frame asked for
    meanwhile would otherwise show the liquid under the last acceleration held for the whole
    stall: through the daemon, one such frame at the end of a deceleration read 7.4 mm where
    the motion's true peak was 4.8 mm.
    """

    def __init__(self, truth: LiquidTruth, *, window: int = 7,
                 wait_for_motion_s: float = 0.0) -> None:
        if window < 3 or window % 2 == 0:
            raise ValueError(f"window must be an odd number of samples ≥ 3, got {window}")
        if not 0.0 <= wait_for_motion_s <= 10.0:
            raise ValueError(f"wait_for_motion_s must be within [0, 10] s, got {wait_for_motion_s}")
        self.truth = truth
        self._modes = _ScalarModes(truth)
        self.wait_for_motion_s = wait_for_motion_s
        self._lock = threading.Condition()
        self._positions: deque[tuple[int, float]] = deque(maxlen=window)
        self._acc: deque[tuple[int, float]] = deque()
        self._state = truth.zero_state()
        self._t_ns: int | None = None
        self._delay_ns = round(truth.config.delay_s * 1e9)
        self._step_ns = max(1, round(truth.config.max_step_s * 1e9))

    def add_motion(self, t_ns: int, s_m: float) -> None:
        """One position sample of the flask (m) at host monotonic time `t_ns` (ns)."""
        if not math.isfinite(s_m):
            raise ValueError(f"s_m must be finite, got {s_m!r}")
        with self._lock:
            if self._positions and t_ns <= self._positions[-1][0]:
                return  # a repeated or out-of-order sample carries nothing new
            if not self._positions:
                self._acc.append((t_ns, 0.0))
                if self._t_ns is None:
                    self._t_ns = t_ns
            self._positions.append((t_ns, s_m))
            if len(self._positions) == self._positions.maxlen:
                self._acc.append(self._centre_acceleration())
                self._lock.notify_all()

    def _centre_acceleration(self) -> tuple[int, float]:
        """Twice the curvature of the least-squares parabola through the window, at its centre.
        Solved in closed form (normal equations, Cramer's rule) on times scaled to the window
        and positions taken from the centre's: np.polyfit's SVD, at every 4 ms tick, held the
        tick thread's GIL for 4 % of the daemon's."""
        samples = self._positions
        centre_t, centre_s = samples[len(samples) // 2]
        span = max(abs(t - centre_t) for t, _ in samples) * 1e-9
        s0 = s1 = s2 = s3 = s4 = t0 = t1 = t2 = 0.0
        for t, x in samples:
            u = (t - centre_t) * 1e-9 / span
            y = x - centre_s
            u2 = u * u
            s0 += 1.0
            s1 += u
            s2 += u2
            s3 += u2 * u
            s4 += u2 * u2
            t0 += y
            t1 += y * u
            t2 += y * u2
        # [s4 s3 s2; s3 s2 s1; s2 s1 s0]·[c2 c1 c0] = [t2 t1 t0]: c2 by Cramer's rule.
        det = s4 * (s2 * s0 - s1 * s1) - s3 * (s3 * s0 - s1 * s2) + s2 * (s3 * s1 - s2 * s2)
        num = t2 * (s2 * s0 - s1 * s1) - s3 * (t1 * s0 - s1 * t0) + s2 * (t1 * s1 - s2 * t0)
        return centre_t, 2.0 * num / det / (span * span)

    def eta_at(self, t_ns: int) -> float:
        """True η (m) at host monotonic time `t_ns`.

        The liquid's state is committed only as far as the motion is known (the last acceleration
        estimate plus the delay), so it is a function of the motion samples alone, whenever they
        arrive. Beyond that horizon the answer is a prediction with the last acceleration held.
        Times before the committed state return that state (the liquid cannot be rewound).
        """
        with self._lock:
            if self.wait_for_motion_s > 0 and self._acc:
                self._lock.wait_for(lambda: self._horizon_ns() >= t_ns,
                                    timeout=self.wait_for_motion_s)
            if self._t_ns is None:
                self._t_ns = t_ns
            known = t_ns if not self._acc else min(t_ns, self._horizon_ns())
            # Commit whole steps only: a fixed step grid keeps the committed state independent
            # of when it was asked for.
            commit_to = self._t_ns + (known - self._t_ns) // self._step_ns * self._step_ns
            if commit_to > self._t_ns:
                self._state = self._integrate(self._state, self._t_ns, commit_to)
                self._t_ns = commit_to
                # Keep only the estimates the next step can still need.
                while len(self._acc) > 2 and self._acc[1][0] <= commit_to - self._delay_ns:
                    self._acc.popleft()
            state = self._state
            if t_ns > self._t_ns:
                state = self._integrate(state, self._t_ns, t_ns)
            return float(self.truth.eta(state))

    def _horizon_ns(self) -> int:
        """How far (ns) the motion known so far determines the liquid: the last acceleration
        estimate plus the delay. Call with the lock held and an estimate present."""
        return self._acc[-1][0] + self._delay_ns

    def _acc_at(self, t_ns: int) -> float:
        """The delayed acceleration a(t − τ), linear between estimates, held after the last."""
        target = t_ns - self._delay_ns
        acc = self._acc
        if not acc or target <= acc[0][0]:
            return 0.0
        if target >= acc[-1][0]:
            return acc[-1][1]
        # A search, not a scan: while nobody asks for η (a camera outage) the estimates pile
        # up, and the next call integrates them all while holding the lock that the
        # emulator's tick thread needs for every sample.
        after = bisect.bisect_right(acc, target, key=itemgetter(0))
        (t0, a0), (t1, a1) = acc[after - 1], acc[after]
        return a0 + (a1 - a0) * (target - t0) / (t1 - t0)

    def _integrate(self, state: FloatArray, start_ns: int, end_ns: int) -> FloatArray:
        t, a_prev = start_ns, self._acc_at(start_ns)
        x, v = state[:, 0].tolist(), state[:, 1].tolist()
        while t < end_ns:
            t_next = min(t + self._step_ns, end_ns)
            a_next = self._acc_at(t_next)
            x, v = self._modes.step(x, v, a_prev, a_next, (t_next - t) * 1e-9)
            t, a_prev = t_next, a_next
        return np.column_stack((x, v))
