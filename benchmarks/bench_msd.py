"""Benchmark: simulate the seed's whole dataset (9,822 trajectories of 6 s at 4 ms) in one call.

Baselines, measured in the same run on the same batch:
- fixed-step RK4 (the seed's integrator), vectorised across the batch;
- scipy.integrate.solve_ivp per trajectory, timed on a sample and extrapolated;
- scipy.signal.lfilter per mode, with the same exact FOH coefficients;
- the memory floor: one read and one write of the batch (what any single pass must cost).
Accuracy is checked against scipy.signal.lsim (an independent exact FOH solution) on a sample.
Single core: BLAS and OpenMP are pinned to one thread before numpy loads.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402
import scipy.signal as signal  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from plans.models import EXAMPLE_TANK, MSDModel  # noqa: E402
from plans.models.modal_filter import foh_matrices  # noqa: E402

N_TRAJECTORIES = 9_822
DT = 0.004
N_SAMPLES = 1_500  # 6 s
SAMPLE = 12  # trajectories for the accuracy reference
IVP_SAMPLE = 3  # solve_ivp takes seconds per trajectory: time a few and extrapolate


def random_accelerations(rng: np.random.Generator) -> np.ndarray:
    """Smooth random accelerations within ±3 m/s²: low-passed noise, a mix of bandwidths."""
    noise = rng.normal(size=(N_TRAJECTORIES, N_SAMPLES))
    cutoff = rng.uniform(0.5, 15.0, N_TRAJECTORIES)  # Hz
    out = np.empty_like(noise)
    for band in np.unique(np.round(cutoff)):
        rows = np.round(cutoff) == band
        sos = signal.butter(2, max(band, 0.5), fs=1 / DT, output="sos")
        out[rows] = signal.sosfilt(sos, noise[rows], axis=-1)
    out *= 3.0 / np.max(np.abs(out), axis=-1, keepdims=True)
    out[:, 0] = 0.0
    return out


def best_of(fn: Callable[[], object], repeats: int = 3) -> tuple[float, object]:
    best, result = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def rk4(model: MSDModel, acc: np.ndarray) -> np.ndarray:
    """Fixed-step RK4 with the input linearly interpolated at the half step, batch-vectorised."""
    w2 = model.omega**2
    c = 2 * model.zeta * model.omega
    x = np.zeros((acc.shape[0], model.n_modes))
    v = np.zeros_like(x)
    eta = np.empty(acc.shape)
    eta[:, 0] = 0.0
    h = DT
    for k in range(acc.shape[1] - 1):
        a0, a1 = acc[:, k : k + 1], acc[:, k + 1 : k + 2]
        am = 0.5 * (a0 + a1)
        k1x, k1v = v, -w2 * x - c * v - a0
        k2x, k2v = v + 0.5 * h * k1v, -w2 * (x + 0.5 * h * k1x) - c * (v + 0.5 * h * k1v) - am
        k3x, k3v = v + 0.5 * h * k2v, -w2 * (x + 0.5 * h * k2x) - c * (v + 0.5 * h * k2v) - am
        k4x, k4v = v + h * k3v, -w2 * (x + h * k3x) - c * (v + h * k3v) - a1
        x = x + h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
        v = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        eta[:, k + 1] = x @ model.eta_gain
    return eta


def lfilter_per_mode(model: MSDModel, acc: np.ndarray) -> np.ndarray:
    """η from one lfilter call per mode, with the exact FOH transfer function of that mode."""
    eta = np.zeros(acc.shape)
    for w, z, gain in zip(model.omega, model.zeta, model.eta_gain, strict=True):
        phi, g0, g1 = foh_matrices(w, z, DT)
        # X(z)/A(z) = [1 0]·adj(zI − Φ)·(G0 + G1 z) / det(zI − Φ), in powers of z⁻¹.
        b = gain * np.array([
            g1[0],
            g0[0] - phi[1, 1] * g1[0] + phi[0, 1] * g1[1],
            -phi[1, 1] * g0[0] + phi[0, 1] * g0[1],
        ])
        a = np.array([1.0, -np.trace(phi), np.linalg.det(phi)])
        eta += signal.lfilter(b, a, acc, axis=-1)
    return eta


def solve_ivp_one(model: MSDModel, acc: np.ndarray) -> np.ndarray:
    t = np.arange(acc.size) * DT
    w2, c = model.omega**2, 2 * model.zeta * model.omega

    def rhs(time_s: float, y: np.ndarray) -> np.ndarray:
        x, v = y[: model.n_modes], y[model.n_modes :]
        a = np.interp(time_s, t, acc)
        return np.concatenate([v, -w2 * x - c * v - a])

    sol = solve_ivp(rhs, (0, t[-1]), np.zeros(2 * model.n_modes), t_eval=t, rtol=1e-8,
                    atol=1e-12)
    return model.eta_gain @ sol.y[: model.n_modes]


def lsim_one(model: MSDModel, acc: np.ndarray) -> np.ndarray:
    t = np.arange(acc.size) * DT
    eta = np.zeros(acc.size)
    for w, z, gain in zip(model.omega, model.zeta, model.eta_gain, strict=True):
        system = signal.StateSpace([[0, 1], [-w * w, -2 * z * w]], [[0], [-1]], [[gain, 0]], [[0]])
        eta += signal.lsim(system, acc, t)[1]
    return eta


def main() -> None:
    model = MSDModel(tank=EXAMPLE_TANK)
    acc = random_accelerations(np.random.default_rng(2026))
    sample = acc[:SAMPLE]
    reference = np.array([lsim_one(model, a) for a in sample])
    model.simulate(acc[:8], DT)  # build the cached filter outside the timing

    t_labd, eta = best_of(lambda: model.simulate(acc, DT))
    t_floor, _ = best_of(lambda: acc * 1.0)
    t_lfilter, eta_lf = best_of(lambda: lfilter_per_mode(model, acc), repeats=1)
    t_rk4, eta_rk4 = best_of(lambda: rk4(model, acc), repeats=1)
    t_ivp_sample, eta_ivp = best_of(
        lambda: np.array([solve_ivp_one(model, a) for a in sample[:IVP_SAMPLE]]), repeats=1)
    t_ivp = t_ivp_sample / IVP_SAMPLE * N_TRAJECTORIES

    def err(x: np.ndarray) -> float:
        rows = min(len(x), SAMPLE)
        return float(np.max(np.abs(x[:rows] - reference[:rows])))

    print(f"batch: {N_TRAJECTORIES} trajectories × {N_SAMPLES} samples (6 s at 4 ms), "
          f"{model.n_modes} modes, one core")
    print(f"{'method':<40}{'time (s)':>10}{'labd speed-up':>15}{'max |η − ref| (m)':>20}")
    rows = [
        ("labd MSDModel.simulate (one call)", t_labd, err(eta)),
        ("memory floor (one read + write)", t_floor, float("nan")),
        ("lfilter per mode (exact FOH)", t_lfilter, err(eta_lf)),
        ("RK4 fixed step, vectorised", t_rk4, err(eta_rk4)),
        (f"solve_ivp per trajectory (×{N_TRAJECTORIES // IVP_SAMPLE} extrap.)", t_ivp,
         err(eta_ivp)),
    ]
    for name, seconds, error in rows:
        print(f"{name:<40}{seconds:>10.3f}{seconds / t_labd:>14.1f}×{error:>20.2e}")
    print(f"labd is {t_labd / t_floor:.2f}× the memory floor; "
          f"{N_TRAJECTORIES * N_SAMPLES / t_labd / 1e6:.0f} M samples/s")


if __name__ == "__main__":
    main()
