"""The analytical MSD model against closed forms, physics identities and independent solvers."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal as signal
from pydantic import ValidationError

from plans.models import EXAMPLE_TANK, Fluid, MSDModel, Tank

DT = 0.004
G = 9.81


@pytest.fixture(scope="module")
def model() -> MSDModel:
    return MSDModel(tank=EXAMPLE_TANK)


def lsim_reference(model: MSDModel, acc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """η and the final modal states from scipy's lsim, mode by mode (linear input interpolation)."""
    t = np.arange(acc.size) * dt
    eta = np.zeros(acc.size)
    final = np.zeros((model.n_modes, 2))
    for n in range(model.n_modes):
        w, z, gain = model.omega[n], model.zeta[n], model.eta_gain[n]
        system = signal.StateSpace([[0, 1], [-w * w, -2 * z * w]], [[0], [-1]], [[gain, 0]], [[0]])
        _, y, x = signal.lsim(system, acc, t)
        eta += y
        final[n] = x[-1]
    return eta, final


def test_example_tank_matches_architecture_figures(model: MSDModel) -> None:
    assert model.frequency[0] == pytest.approx(3.02, abs=0.005)
    assert model.zeta[0] == pytest.approx(0.0317, abs=5e-5)


def test_frequencies_match_the_dispersion_relation(model: MSDModel) -> None:
    L, h = EXAMPLE_TANK.length, EXAMPLE_TANK.fill_height
    for n in range(model.n_modes):
        k = (2 * n + 1) * np.pi / L
        assert model.omega[n] ** 2 == pytest.approx(G * k * np.tanh(k * h), rel=1e-12)
    assert np.all(np.diff(model.omega) > 0)


def test_mass_bookkeeping(model: MSDModel) -> None:
    t = EXAMPLE_TANK
    assert model.m_fluid == pytest.approx(1000 * t.length * t.width * t.fill_height)
    assert model.m_rigid == pytest.approx(model.m_fluid * (1 - model.mass_ratio.sum()))
    assert 0 < model.m_rigid < model.m_fluid
    assert model.stiffness == pytest.approx(model.omega**2 * model.mass_ratio * model.m_fluid)


def test_static_tilt_identity_over_all_modes() -> None:
    """Σ_n η_n/x_n / ω_n² = L/(2g): a constant acceleration tilts the surface by −a·L/(2g)."""
    many = MSDModel(tank=EXAMPLE_TANK, n_modes=64)
    assert np.sum(many.eta_gain / many.omega**2) == pytest.approx(EXAMPLE_TANK.length / (2 * G),
                                                                  rel=1e-6)


def test_constant_acceleration_settles_to_the_static_tilt(model: MSDModel) -> None:
    a0 = 1.7
    t = np.arange(0, 60.0, DT)
    acc = a0 * np.minimum(t / 0.5, 1.0)  # ramp in, then hold for ~18 decay times
    eta = model.simulate(acc, DT)
    static = -a0 * EXAMPLE_TANK.length / (2 * G)
    four_mode_share = np.sum(model.eta_gain / model.omega**2) / (EXAMPLE_TANK.length / (2 * G))
    assert 0.9996 < four_mode_share < 1.0
    assert eta[-1] == pytest.approx(static * four_mode_share, rel=1e-9)
    assert eta[-1] == pytest.approx(static, rel=4e-4)


def test_free_decay_logarithmic_decrement_gives_zeta() -> None:
    one_mode = MSDModel(tank=EXAMPLE_TANK, n_modes=1)
    w, zeta = one_mode.omega[0], one_mode.zeta[0]
    per_period = 250
    dt = 2 * np.pi / (w * np.sqrt(1 - zeta**2)) / per_period  # the damped period is 250 samples
    eta = one_mode.simulate(np.zeros(10 * per_period), dt, initial_state=[[0.002, 0.0]])
    # Peaks one damped period apart: δ = ln(η_k/η_{k+1}) and ζ = δ/√(4π² + δ²).
    peaks = eta[::per_period]
    delta = np.log(peaks[:-1] / peaks[1:])
    measured = delta / np.sqrt(4 * np.pi**2 + delta**2)
    assert measured == pytest.approx(np.full_like(measured, zeta), rel=1e-9)


def test_agrees_with_lsim_on_random_inputs(model: MSDModel) -> None:
    rng = np.random.default_rng(7)
    for length in (1, 2, 63, 64, 65, 777, 1500):
        acc = rng.uniform(-3, 3, length)
        eta, final = model.simulate(acc, DT, return_state=True)
        eta_ref, final_ref = lsim_reference(model, acc, DT)
        assert np.max(np.abs(eta - eta_ref)) < 1e-13
        assert np.max(np.abs(final - final_ref)) < 1e-12


def test_first_sample_is_the_initial_state_even_if_acceleration_starts_nonzero(
    model: MSDModel,
) -> None:
    eta = model.simulate(np.full(10, 2.5), DT)
    assert eta[0] == 0.0 or abs(eta[0]) < 1e-18


def test_superposition_and_time_invariance(model: MSDModel) -> None:
    rng = np.random.default_rng(1)
    a1, a2 = rng.normal(size=(2, 900))
    a1[0] = 0.0  # a delayed copy starts from rest, so must the original
    combined = model.simulate(2.0 * a1 - 0.5 * a2, DT)
    separate = 2.0 * model.simulate(a1, DT) - 0.5 * model.simulate(a2, DT)
    assert np.max(np.abs(combined - separate)) < 1e-15

    shift = 37
    delayed = model.simulate(np.concatenate([np.zeros(shift), a1]), DT)
    assert np.max(np.abs(delayed[shift:] - model.simulate(a1, DT))) < 1e-15
    assert np.all(delayed[:shift] == 0)


def test_batch_equals_one_by_one(model: MSDModel) -> None:
    rng = np.random.default_rng(2)
    acc = rng.normal(size=(3, 4, 333))
    batch = model.simulate(acc, DT)
    assert batch.shape == acc.shape
    for idx in np.ndindex(3, 4):
        assert np.max(np.abs(batch[idx] - model.simulate(acc[idx], DT))) < 1e-17


def test_per_mode_outputs_sum_to_the_total(model: MSDModel) -> None:
    acc = np.random.default_rng(3).normal(size=(2, 500))
    per_mode = model.simulate(acc, DT, per_mode=True)
    assert per_mode.shape == (2, model.n_modes, 500)
    assert np.max(np.abs(per_mode.sum(axis=-2) - model.simulate(acc, DT))) < 1e-16
    # The first mode carries the energy (seed §2.3).
    assert np.abs(per_mode[:, 0]).max() > 10 * np.abs(per_mode[:, 1:]).max()


def test_chained_trials_equal_one_long_simulation(model: MSDModel) -> None:
    acc = np.random.default_rng(4).normal(size=1200)
    cut = 500
    first, state = model.simulate(acc[: cut + 1], DT, return_state=True)
    second = model.simulate(acc[cut:], DT, initial_state=state)
    whole = model.simulate(acc, DT)
    assert np.max(np.abs(np.concatenate([first, second[1:]]) - whole)) < 1e-15


def test_initial_state_broadcasts_over_a_batch(model: MSDModel) -> None:
    state = np.array([[1e-3, 0.0]] * model.n_modes)
    eta = model.simulate(np.zeros((5, 100)), DT, initial_state=state)
    assert np.allclose(eta, eta[0])
    assert eta[0, 0] == pytest.approx(float(np.sum(model.eta_gain) * 1e-3))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"length": 0.0, "width": 0.1, "fill_height": 0.01}, "length"),
        ({"length": 0.06, "width": -1.0, "fill_height": 0.01}, "width"),
        ({"length": 0.06, "width": 0.1, "fill_height": 0.0}, "fill_height"),
        ({"length": float("nan"), "width": 0.1, "fill_height": 0.01}, "length"),
        ({"length": 0.06, "width": float("inf"), "fill_height": 0.01}, "width"),
    ],
)
def test_bad_tank_names_the_parameter(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(ValidationError, match=field):
        Tank(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"n_modes": 0}, "n_modes"), ({"g": 0.0}, "g"), ({"c1": float("nan")}, "c1")],
)
def test_bad_model_parameters_name_the_parameter(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(ValidationError, match=field):
        MSDModel(tank=EXAMPLE_TANK, **kwargs)


def test_bad_fluid_names_the_parameter() -> None:
    with pytest.raises(ValidationError, match="viscosity"):
        Fluid(viscosity=0.0)


@pytest.mark.parametrize(
    ("acc", "dt", "error", "match"),
    [
        (np.zeros(10), 0.0, ValueError, "dt"),
        (np.zeros(10), -0.004, ValueError, "dt"),
        (np.zeros(10), float("nan"), ValueError, "dt"),
        (np.array([]), DT, ValueError, "acc"),
        (np.zeros((3, 0)), DT, ValueError, "acc"),
        (np.float64(1.0), DT, ValueError, "acc"),
        (np.array([0.0, np.nan]), DT, ValueError, "acc"),
        (np.array([0.0, np.inf]), DT, ValueError, "acc"),
        (np.array([1 + 1j, 0]), DT, TypeError, "acc"),
        (np.array(["a", "b"]), DT, TypeError, "acc"),
    ],
)
def test_bad_simulation_input_is_a_clear_error(model, acc, dt, error, match) -> None:
    with pytest.raises(error, match=match):
        model.simulate(acc, dt)


def test_bad_initial_state_is_a_clear_error(model: MSDModel) -> None:
    with pytest.raises(ValueError, match="initial_state"):
        model.simulate(np.zeros(10), DT, initial_state=np.zeros(3))
    with pytest.raises(ValueError, match="initial_state"):
        model.simulate(np.zeros(10), DT, initial_state=np.full((4, 2), np.nan))
