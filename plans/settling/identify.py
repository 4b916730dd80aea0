"""The flask that is there: its first mode's frequency, damping, gain and delay, fitted from a
trial's own record (active settling, issue 17).

A damping move cancels the sloshing only if it arrives in phase: on a 3 Hz mode, 30 ms of
unmodelled delay (the twin's liquid lag, or the arm's) turns a move that would cancel the wave
into one that leaves half of it. The nominal model knows neither that delay nor the true
frequency and damping, but every trial measures them: its commanded accelerations are known, the
camera saw the liquid answer, and the recording's tail after the motion is a free decay.

- The tail gives the first mode's frequency and damping: η(t) ≈ e^{−σt}(A cos ω_d t + B sin ω_d t)
  + c, fitted by variable projection (A, B, c linear; ω_d, σ by least squares).
- With those, the whole record gives the gain and the delay: the scaled model's response to the
  commanded acceleration, shifted by τ and scaled by g (plus its square, for crests higher than
  troughs), plus a free decay of whatever was moving at the start, by linear least squares for
  each τ of a grid, refined by a parabola.

`plans.ilc.identify` fits the same scalings for the learning loop, by one least-squares run from
the nominal model over records that start at rest; a settling fit must also give the delay
(which `ScaledMSDModel` leaves out, and a damping move cannot do without), allow a liquid still
moving when the trial began, work on camera frame times, and say when it failed (`r2`), and the
tail-first order keeps the delay's search off the wrong period.

The delay is counted from the moment the first setpoint was sent, so it holds everything between
a setpoint leaving the host and the liquid answering (the RTC buffer, the servo lag, the liquid's
own lag). `FitHistory` keeps the last few good fits of a campaign, and its median is the model the
observer and the damping move use: one noisy trial does not move it much.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from plans.models import MSDModel
from plans.models.scaled import ScaledMSDModel

FloatArray = NDArray[np.float64]

TAIL_SKIP_S = 0.1
"""s after the motion's end (plus the delay searched) before the tail counts as a free decay."""

MIN_TAIL_AMPLITUDE_M = 5e-4
"""A tail whose half peak-to-peak is below this (m) says too little about the mode to fit."""

MIN_TAIL_S = 0.5
"""The shortest tail (s, about 1.5 periods of the first mode) a frequency is fitted from."""

MAX_DELAY_S = 0.16
"""The longest delay (s) searched: half a period of the first mode, beyond which a delay and a
sign cannot be told apart."""

DELAY_STEP_S = 0.002

LINEAR_PEAK = 0.6
"""A record whose |η| stayed within this share of the fill height is one the linear model
describes. Beyond it a shallow fill's first mode hardens (its stiffness grows with (η/h)²):
the large slosh detunes, and the fit takes the smaller answer for a smaller gain; on the twins
a 13 mm slosh in the 17 mm fill fits a gain 10–17 % low, a 24 mm one 42 % low, while records
under 10 mm fit it to 1–2 %."""

MIN_R2 = 0.8
"""A fit that explains less of the record's variance than this is not used."""

SCALE_BOUNDS = (0.7, 1.3)
"""The frequency scalings searched, around the model's first mode."""


@dataclass(frozen=True)
class FlaskFit:
    """The first mode as measured: ω₁ × `frequency_scale`, ζ₁ × `damping_scale`, η gain ×
    `gain_scale`, answering `delay_s` (s) after a setpoint is sent; `r2` is the share of the
    record's variance the fit explains."""

    frequency_scale: float
    damping_scale: float
    gain_scale: float
    delay_s: float
    r2: float
    linear: bool = True
    """False when the record sloshed beyond `LINEAR_PEAK` × the fill height, where a shallow
    fill's first mode hardens and the fitted gain comes out low."""

    def model(self, nominal: MSDModel) -> ScaledMSDModel:
        """`nominal` with these scalings (on every mode: only the first matters here)."""
        base = nominal.model_dump(exclude={"frequency_scale", "damping_scale", "gain_scale"})
        return ScaledMSDModel(**base, frequency_scale=self.frequency_scale,
                              damping_scale=self.damping_scale, gain_scale=self.gain_scale)


@dataclass(frozen=True)
class FreeDecay:
    """A damped oscillation fitted to frames: η(t) = e^{−σt}(A cos ω_d t + B sin ω_d t) + c,
    t in s from the first frame (`omega_d`, `sigma` in rad/s and 1/s; A, B, c in m); `r2` is
    the share of the frames' variance it explains."""

    omega_d: float
    sigma: float
    cos_m: float
    sin_m: float
    offset_m: float
    amplitude_m: float
    """Half the frames' peak-to-peak (m)."""
    r2: float

    @property
    def omega(self) -> float:
        """The undamped natural frequency (rad/s)."""
        return float(np.hypot(self.omega_d, self.sigma))

    @property
    def zeta(self) -> float:
        return self.sigma / self.omega

    def oscillation_at(self, t: float) -> tuple[float, float]:
        """The oscillating part's η (m) and dη/dt (m/s) at `t` s from the first frame."""
        decay = np.exp(-self.sigma * t)
        c, s = np.cos(self.omega_d * t), np.sin(self.omega_d * t)
        eta = decay * (self.cos_m * c + self.sin_m * s)
        rate = decay * ((self.sin_m * self.omega_d - self.sigma * self.cos_m) * c
                        - (self.cos_m * self.omega_d + self.sigma * self.sin_m) * s)
        return float(eta), float(rate)


def fit_decay(times_s: ArrayLike, eta_m: ArrayLike, omega_guess: float,
              sigma_guess: float) -> FreeDecay | None:
    """The damped oscillation in the frames (`times_s` s, `eta_m` m, finite), its frequency
    searched within `SCALE_BOUNDS` of `omega_guess` (rad/s); None if there is too little of it
    (fewer than 20 frames, shorter than `MIN_TAIL_S`, or smaller than `MIN_TAIL_AMPLITUDE_M`)."""
    t = np.asarray(times_s, dtype=np.float64)
    y = np.asarray(eta_m, dtype=np.float64)
    if t.size < 20 or t[-1] - t[0] < MIN_TAIL_S:
        return None
    amplitude = 0.5 * float(np.ptp(y))
    if amplitude < MIN_TAIL_AMPLITUDE_M:
        return None
    t = t - t[0]

    def basis(params: FloatArray) -> FloatArray:
        omega_d, sigma = params
        decay = np.exp(-sigma * t)
        return np.column_stack([decay * np.cos(omega_d * t), decay * np.sin(omega_d * t),
                                np.ones_like(t)])

    def residual(params: FloatArray) -> FloatArray:
        columns = basis(params)
        coef, *_ = np.linalg.lstsq(columns, y, rcond=None)
        return columns @ coef - y

    low, high = SCALE_BOUNDS
    start = np.array([omega_guess, sigma_guess])
    # A coarse scan first: least squares from the nominal frequency alone can lock onto a
    # neighbouring local minimum when the true frequency is several % away.
    grid = np.linspace(low * omega_guess, high * omega_guess, 41)
    costs = [float(np.sum(residual(np.array([w, sigma_guess])) ** 2)) for w in grid]
    start[0] = grid[int(np.argmin(costs))]
    fit = least_squares(residual, start, bounds=([low * omega_guess, 0.0],
                                                 [high * omega_guess, 20.0 * sigma_guess]))
    if not fit.success:
        return None
    coef, *_ = np.linalg.lstsq(basis(fit.x), y, rcond=None)
    total = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum(residual(fit.x) ** 2)) / total if total > 0 else 0.0
    return FreeDecay(float(fit.x[0]), float(fit.x[1]), *(float(c) for c in coef), amplitude, r2)


def fit_flask(model: MSDModel, acc: ArrayLike, dt: float, frame_times_s: ArrayLike,
              frame_eta_m: ArrayLike, motion_end_s: float) -> FlaskFit | None:
    """Fit the first mode from one trial: its commanded accelerations `acc` (m/s², every `dt`
    s, the first sent at t = 0) and the camera's trusted frames (times in s from that send, η
    in m) through the motion and its tail (after `motion_end_s`). None when the record is too
    quiet or too short to say, or the fit explains too little of it."""
    a = np.asarray(acc, dtype=np.float64)
    t = np.asarray(frame_times_s, dtype=np.float64)
    y = np.asarray(frame_eta_m, dtype=np.float64)
    keep = np.isfinite(y) & (t >= 0.0)
    t, y = t[keep], y[keep]
    tail = t > motion_end_s + MAX_DELAY_S + TAIL_SKIP_S
    omega1, zeta1 = float(model.omega[0]), float(model.zeta[0])
    decay = fit_decay(t[tail], y[tail], omega1, zeta1 * omega1)
    if decay is None:
        return None
    omega, zeta = decay.omega, decay.zeta
    shape = FlaskFit(omega / omega1, zeta / zeta1, 1.0, 0.0, 0.0).model(model)
    # The scaled model's response to the commanded motion, on the command grid, far enough to
    # cover every frame once shifted.
    n = max(a.size, int(np.ceil(t[-1] / dt)) + 2)
    grid = np.arange(n) * dt
    forced = shape.simulate(np.pad(a, (0, n - a.size)), dt)
    sigma, omega_d = zeta * omega, omega * np.sqrt(max(1.0 - zeta**2, 0.0))
    free = np.column_stack([np.exp(-sigma * t) * np.cos(omega_d * t),
                            np.exp(-sigma * t) * np.sin(omega_d * t), np.ones_like(t)])
    delays = np.arange(0.0, MAX_DELAY_S + DELAY_STEP_S / 2, DELAY_STEP_S)
    costs, gains = [], []
    for tau in delays:
        response = np.interp(t - tau, grid, forced, left=0.0)
        # The square term takes up crests that rise higher than troughs sink, which would
        # otherwise bias the gain on a large slosh.
        columns = np.column_stack([response, response**2, free])
        coef, *_ = np.linalg.lstsq(columns, y, rcond=None)
        r = columns @ coef - y
        costs.append(float(r @ r))
        gains.append(float(coef[0]))
    best = int(np.argmin(costs))
    tau = float(delays[best])
    if 0 < best < len(delays) - 1:  # the parabola through the best three
        c0, c1, c2 = costs[best - 1: best + 2]
        curvature = c0 - 2 * c1 + c2
        if curvature > 0:
            tau += 0.5 * DELAY_STEP_S * (c0 - c2) / curvature
    gain = gains[best]
    total = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - costs[best] / total if total > 0 else 0.0
    if gain <= 0 or r2 < MIN_R2:
        return None
    linear = float(np.max(np.abs(y))) <= LINEAR_PEAK * model.tank.fill_height
    return FlaskFit(omega / omega1, zeta / zeta1, gain, tau, r2, linear)


MOVE_GAIN_BOUNDS = (0.5, 2.0)
"""The share of its planned effect a damping move may be measured to have, to count: beyond it
the estimate the move was planned from, not the flask's gain, is what was wrong."""

MAX_MOVE_SHIFT_S = 0.04
"""The longest timing error (s) the response fit's first-order shift term stands for."""

MIN_MOVE_R2 = 0.8
"""A move's scaled, shifted planned effect must explain this share of what it changed."""


@dataclass(frozen=True)
class MoveResponse:
    """What a damping move did to η against what it was planned to do: its effect measured
    `gain_ratio` × the planned one (the flask's gain against the model's), answering
    `shift_s` s later than planned; `r2` is the share of the change it explains."""

    gain_ratio: float
    shift_s: float
    r2: float


def fit_move_response(model: MSDModel, state: ArrayLike, acc: ArrayLike, dt: float,
                      times_s: ArrayLike, eta_m: ArrayLike, *,
                      move_start_s: float = 0.0) -> MoveResponse | None:
    """The measured response of one damping move, from the frames through and after it.

    The move was planned on `model` from modal `state` (n_modes, 2) at the instant the liquid
    was to feel its first sample; `times_s` count from that instant, and the move's
    accelerations `acc` (m/s², every `dt` s) in fact began `move_start_s` s after it (the
    arm's start-up error, measured). Without the move the liquid would have followed the
    model's free decay from `state`; what the frames differ from it by is the move's effect,
    fitted as g·e(t − τ) ≈ g·e(t) − g·τ·ė(t) on the model's planned effect e, by linear least
    squares. On a linear liquid with the right frequency g is the flask's gain over the
    model's: a gain the model has 20 % low leaves 20 % of every wave it damps, the wrong way
    round. None when the frames say too little (the effect under `MIN_TAIL_AMPLITUDE_M`, or a
    fit outside `MOVE_GAIN_BOUNDS`, `MAX_MOVE_SHIFT_S` or `MIN_MOVE_R2`)."""
    a = np.asarray(acc, dtype=np.float64)
    t = np.asarray(times_s, dtype=np.float64)
    y = np.asarray(eta_m, dtype=np.float64)
    keep = np.isfinite(y) & (t >= 0.0)
    t, y = t[keep], y[keep]
    if t.size < 20:
        return None
    n = int(np.ceil((t[-1] + abs(move_start_s)) / dt)) + 2
    grid = np.arange(n) * dt
    initial = np.asarray(state, dtype=np.float64).reshape(model.n_modes, 2)
    free = np.interp(t, grid, model.simulate(np.zeros(n), dt, initial_state=initial))
    planned = model.simulate(np.pad(a, (0, max(0, n - a.size)))[:n], dt)
    effect = np.interp(t - move_start_s, grid, planned, left=0.0)
    if 0.5 * float(np.ptp(effect)) < MIN_TAIL_AMPLITUDE_M:
        return None
    rate = np.interp(t - move_start_s, grid, np.gradient(planned, dt), left=0.0)
    change = y - free
    columns = np.column_stack([effect, rate])
    (gain, lag), *_ = np.linalg.lstsq(columns, change, rcond=None)
    residual = columns @ np.array([gain, lag]) - change
    total = float(change @ change)
    r2 = 1.0 - float(residual @ residual) / total if total > 0 else 0.0
    low, high = MOVE_GAIN_BOUNDS
    if not low <= gain <= high:
        return None
    shift = -float(lag) / float(gain)
    if abs(shift) > MAX_MOVE_SHIFT_S or r2 < MIN_MOVE_R2:
        return None
    return MoveResponse(float(gain), shift, r2)


@dataclass
class FitHistory:
    """The last `keep` good fits of a campaign; `current` is their median, parameter by
    parameter (None before the first).

    Fits of records the linear model describes (`FlaskFit.linear`) are kept apart from the
    rough ones, and only they count once there is one. A large slosh detunes a hardening first
    mode, and the fit takes the smaller answer for a smaller gain: on the sloshier twin, a
    trapezoid's 24 mm slosh fits gain 0.69 against the 1.18 that small records give, and a
    damping move planned on it leaves 70 % of the wave. While only rough fits exist, their
    median stands, but with the nominal model's own gain (1), which is nearer on both twins."""

    keep: int = 5
    fits: deque[FlaskFit] = field(default_factory=deque)
    rough: deque[FlaskFit] = field(default_factory=deque)

    def add(self, fit: FlaskFit) -> None:
        kept = self.fits if fit.linear else self.rough
        kept.append(fit)
        while len(kept) > self.keep:
            kept.popleft()

    @property
    def empty(self) -> bool:
        return not (self.fits or self.rough)

    @property
    def current(self) -> FlaskFit | None:
        used = self.fits or self.rough
        if not used:
            return None
        columns = np.array([[f.frequency_scale, f.damping_scale, f.gain_scale, f.delay_s, f.r2]
                            for f in used])
        fit = FlaskFit(*(float(v) for v in np.median(columns, axis=0)))
        return fit if self.fits else replace(fit, gain_scale=1.0, linear=False)
