"""Exact first-order-hold simulation of a bank of damped oscillators, computed blockwise with BLAS.

Each mode obeys ẍ + 2ζω ẋ + ω² x = −a(t) with a(t) linear between samples. For that input the
discretisation (Van Loan's matrix exponential) is exact, so the only error is floating-point
rounding. Written with the feedthrough removed, w_k = z_k − G1·a_k, the recursion is

    w_{k+1} = Φ w_k + Ĝ a_k,        y_k = c·w_k + D a_k,        D = c·G1.

A per-sample recursion is a long chain of dependent scalar operations, so instead time is cut into
blocks of K samples. Inside a block the response is a lower-triangular Toeplitz product of the
block's inputs with the impulse response, plus the free response of the block's starting state;
the starting states follow from a short scan over blocks. Every heavy step is then one matrix
product over the whole batch, which runs close to memory bandwidth.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

TARGET_BLOCK = 64
"""Preferred samples per block: large enough for BLAS to run at speed, small enough that the
Toeplitz product's O(K) work per sample stays near the cost of reading the input."""

BLOCK_RANGE = range(40, 97)
"""Block lengths tried first when they divide the series, which saves padding and a copy."""


def foh_matrices(omega: float, zeta: float, dt: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Exact FOH discretisation of one mode: Φ (2×2), G0 and G1 (2,) with state z = [x, ẋ].

    z_{k+1} = Φ z_k + G0 a_k + G1 a_{k+1} holds exactly when a is linear between the samples.
    """
    a_cont = np.array([[0.0, 1.0], [-(omega**2), -2.0 * zeta * omega]])
    b_cont = np.array([0.0, -1.0])
    augmented = np.zeros((4, 4))
    augmented[:2, :2] = a_cont * dt
    augmented[:2, 2] = b_cont * dt
    augmented[2, 3] = 1.0
    # Imported here: scipy.linalg takes a third of a second to import, and commands that only
    # talk to the daemon (labd status, …) import the model without simulating it.
    from scipy.linalg import expm

    m = expm(augmented)
    phi, gamma_step, gamma_ramp = m[:2, :2], m[:2, 2], m[:2, 3]
    return phi, gamma_step - gamma_ramp, gamma_ramp


def choose_block(n_samples: int) -> int:
    """A block length near TARGET_BLOCK, preferring one that divides `n_samples` exactly."""
    divisors = [k for k in BLOCK_RANGE if n_samples % k == 0]
    if divisors:
        return min(divisors, key=lambda k: abs(k - TARGET_BLOCK))
    return TARGET_BLOCK


class ModalFilter:
    """A bank of FOH-discretised modes at sample period `dt` (s), observed through `gain` (m/m).

    `omega` (rad/s), `zeta` and `gain` hold one entry per mode. The output is η = Σ gain_n·x_n,
    or each gain_n·x_n on its own. The state of mode n is [x_n (m), ẋ_n (m/s)].
    """

    def __init__(self, omega: ArrayLike, zeta: ArrayLike, gain: ArrayLike, dt: float) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive finite sample period in s, got {dt!r}")
        self.omega = np.asarray(omega, dtype=np.float64)
        self.zeta = np.asarray(zeta, dtype=np.float64)
        self.gain = np.asarray(gain, dtype=np.float64)
        self.dt = float(dt)
        parts = [foh_matrices(w, z, self.dt) for w, z in zip(self.omega, self.zeta, strict=True)]
        from scipy.linalg import block_diag  # see foh_matrices

        self.phi: FloatArray = block_diag(*(p for p, _, _ in parts))
        self.g1: FloatArray = np.concatenate([g for _, _, g in parts])
        self.g_hat: FloatArray = self.phi @ self.g1 + np.concatenate([g for _, g, _ in parts])
        self._operators: dict[tuple[int, bool], FloatArray] = {}

    @property
    def n_modes(self) -> int:
        return len(self.omega)

    @cached_property
    def _powers(self) -> FloatArray:
        """Φ^m for m = 0 … max(BLOCK_RANGE, TARGET_BLOCK)."""
        top = max(BLOCK_RANGE.stop, TARGET_BLOCK + 1)
        powers = np.empty((top, *self.phi.shape))
        powers[0] = np.eye(self.phi.shape[0])
        for m in range(1, top):
            powers[m] = powers[m - 1] @ self.phi
        return powers

    def _observers(self, per_mode: bool) -> FloatArray:
        """Output rows c (n_out × 2M): the total η, or each mode's η_n."""
        selector = np.zeros((self.n_modes, 2 * self.n_modes))
        selector[np.arange(self.n_modes), 2 * np.arange(self.n_modes)] = self.gain
        return selector if per_mode else selector.sum(axis=0, keepdims=True)

    def _block_operator(self, k: int, per_mode: bool) -> FloatArray:
        """[[Toeplitz]; [free response]], shape (K + 2M, n_out·K), for blocks of K samples."""
        key = (k, per_mode)
        if key not in self._operators:
            c = self._observers(per_mode)
            markov = np.empty((c.shape[0], k))  # h_0 = c·G1, h_m = c Φ^{m−1} Ĝ
            markov[:, 0] = c @ self.g1
            markov[:, 1:] = np.einsum("os,msr,r->om", c, self._powers[: k - 1], self.g_hat)
            lag = np.arange(k)[None, :] - np.arange(k)[:, None]
            toeplitz = np.where(lag >= 0, markov[:, np.clip(lag, 0, None)], 0.0)
            free = np.einsum("os,msr->orm", c, self._powers[:k])
            stacked = np.concatenate([toeplitz, free], axis=1)
            self._operators[key] = stacked.transpose(1, 0, 2).reshape(k + c.shape[1], -1)
        return self._operators[key]

    def _input_to_state(self, length: int) -> FloatArray:
        """Rows (Φ^{L−1−j} Ĝ)ᵀ, j < L: how a block's L inputs reach the state after it."""
        return self._powers[:length][::-1] @ self.g_hat

    def run(
        self,
        acc: ArrayLike,
        *,
        per_mode: bool = False,
        initial_state: ArrayLike | None = None,
        return_state: bool = False,
    ) -> FloatArray | tuple[FloatArray, FloatArray]:
        """Simulate; `MSDModel.simulate` states the contract."""
        a = as_signal(acc)
        batch_shape, n = a.shape[:-1], a.shape[-1]
        rows = a.reshape(-1, n)
        n_rows, n_state = rows.shape[0], 2 * self.n_modes
        k = choose_block(n)
        n_blocks = -(-n // k)
        z0 = as_modal_state(initial_state, batch_shape, self.n_modes).reshape(n_rows, n_state)

        # Each block row holds [K inputs | the block's starting state], so one product gives it all.
        extended = np.zeros((n_rows, n_blocks, k + n_state))
        inputs = extended[:, :, :k]
        whole = n // k
        inputs[:, :whole] = rows[:, : whole * k].reshape(n_rows, whole, k)
        if whole < n_blocks:
            inputs[:, whole, : n - whole * k] = rows[:, whole * k :]
        block_drive = inputs @ self._input_to_state(k)
        transition = self._powers[k].T
        w = z0 - rows[:, :1] * self.g1
        for b in range(n_blocks):
            extended[:, b, k:] = w
            w = w @ transition + block_drive[:, b]

        out = extended @ self._block_operator(k, per_mode)  # (rows, blocks, n_out·K)
        if per_mode:
            out = out.reshape(n_rows, n_blocks, self.n_modes, k).transpose(0, 2, 1, 3)
            eta = out.reshape(*batch_shape, self.n_modes, n_blocks * k)[..., :n]
        else:
            eta = out.reshape(*batch_shape, n_blocks * k)[..., :n]
        eta = np.ascontiguousarray(eta)
        if not return_state:
            return eta

        last = (n - 1) // k
        offset = n - 1 - last * k
        w_last = extended[:, last, k:] @ self._powers[offset].T
        w_last += inputs[:, last, :offset] @ self._input_to_state(offset)
        z_last = w_last + rows[:, -1:] * self.g1
        return eta, z_last.reshape(*batch_shape, self.n_modes, 2)


def as_signal(acc: ArrayLike, name: str = "acc") -> FloatArray:
    """Validate a time series (last axis is time) as a finite float64 array."""
    a = np.asarray(acc)
    if a.dtype.kind not in "iuf":
        raise TypeError(f"{name} must be a real numeric array, got dtype {a.dtype}")
    if a.ndim == 0:
        raise ValueError(f"{name} must have a time axis (the last axis); got a 0-d scalar")
    if a.size == 0:
        raise ValueError(f"{name} must hold at least one sample, got shape {a.shape}")
    a = a.astype(np.float64, copy=False)
    finite = np.isfinite(a)
    if not finite.all():
        bad = tuple(int(i) for i in np.argwhere(~finite)[0])
        raise ValueError(f"{name} must be finite; sample {bad} is {a[bad]}")
    return a


def as_modal_state(
    state: ArrayLike | None, batch_shape: tuple[int, ...], n_modes: int
) -> FloatArray:
    """Validate an initial modal state, broadcast to (*batch_shape, n_modes, 2); zero if None."""
    shape = (*batch_shape, n_modes, 2)
    if state is None:
        return np.zeros(shape)
    s = np.asarray(state)
    if s.dtype.kind not in "iuf":
        raise TypeError(f"initial_state must be a real numeric array, got dtype {s.dtype}")
    try:
        s = np.broadcast_to(s.astype(np.float64), shape)
    except ValueError:
        raise ValueError(
            f"initial_state must broadcast to (..., n_modes, 2) = {shape}, got shape {s.shape}"
        ) from None
    if not np.isfinite(s).all():
        raise ValueError("initial_state must be finite")
    return s
