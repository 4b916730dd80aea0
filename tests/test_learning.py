"""The learned models (seed §2.3): training on twin data, ONNX export, inference with onnxruntime.

Small data (a few dozen twin trajectories, 4 s), a few epochs, one torch thread: the machine is
shared. The physics of the per-trajectory MSD kernel is checked against the exact `MSDModel`.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from learning_data import LINEAR_TWIN

from plans.learning.dataset import Dataset, load_dataset
from plans.learning.networks import Hyperparameters, predict
from plans.learning.pipeline import Fitted, fit
from plans.learning.train import TrainSettings, train
from plans.models import EXAMPLE_TANK, Fluid, MSDModel
from plans.models.kernel import Scalings, simulate_scaled
from plans.models.learned import LearnedModel, ModelCardError
from plans.models.modal_filter import ModalFilter
from plans.models.resample import decimate, upsample

torch.set_num_threads(1)

SMALL = Hyperparameters(hidden=12, batch_size=8, learning_rate=1e-2)


@pytest.fixture(scope="module")
def twin_data(twin_dataset: Path) -> Dataset:
    return load_dataset(twin_dataset)


@pytest.fixture(scope="module")
def trained(twin_data: Dataset, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Fitted]:
    out = tmp_path_factory.mktemp("models")
    return {arch: fit(TrainSettings(arch, SMALL, max_epochs=4, progress=False), twin_data,
                      out / arch)
            for arch in ("tuning", "residual", "blackbox")}


def _scalings(batch: int, **values: float) -> Scalings:
    nominal = {"frequency": 1.0, "damping": 1.0, "gain": 1.0, "delay": 0.0, "fill_height": 1.0}
    return Scalings(**{k: np.full(batch, values.get(k, v)) for k, v in nominal.items()})


def _random_acc(batch: int, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    acc = np.zeros((batch, n))
    acc[:, 1:n // 3] = np.cumsum(rng.normal(0.0, 0.2, (batch, n // 3 - 1)), axis=-1)
    return acc


def test_the_kernel_at_nominal_scalings_is_the_exact_msd_model() -> None:
    model = MSDModel(tank=EXAMPLE_TANK)
    acc = _random_acc(3, 900)
    eta = simulate_scaled(model, acc, _scalings(3), 0.004, np)
    assert np.max(np.abs(eta - model.simulate(acc, 0.004))) < 1e-12


def test_the_kernel_under_constant_acceleration_gives_the_static_tilt() -> None:
    model = MSDModel(tank=EXAMPLE_TANK, n_modes=32)
    dt, a = 0.004, 0.8
    # A ramp up to a constant acceleration, held for long enough that the modes settle.
    acc = np.minimum(np.arange(20000) * dt / 0.2, 1.0)[None, :] * a
    eta = simulate_scaled(model, acc, _scalings(1, damping=20.0), dt, np)
    assert eta[0, -1] == pytest.approx(-a * EXAMPLE_TANK.length / (2 * 9.81), rel=1e-4)


def test_scalings_act_as_the_twin_would_change_the_model() -> None:
    tank = EXAMPLE_TANK
    acc = _random_acc(2, 800, seed=3)
    fill = 1.1
    taller = MSDModel(tank=tank.model_copy(update={"fill_height": tank.fill_height * fill}))
    eta = simulate_scaled(MSDModel(tank=tank), acc, _scalings(2, fill_height=fill), 0.004, np)
    assert np.max(np.abs(eta - taller.simulate(acc, 0.004))) < 1e-12
    delayed = simulate_scaled(MSDModel(tank=tank), acc, _scalings(2, delay=0.012, gain=0.9),
                              0.004, np)
    assert np.allclose(delayed[:, 3:], 0.9 * MSDModel(tank=tank).simulate(acc, 0.004)[:, :-3],
                       atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(frequency=st.floats(0.75, 1.35), damping=st.floats(0.25, 4.0), gain=st.floats(0.6, 1.6))
def test_any_modal_scaling_is_the_exact_filter_of_the_scaled_modes(frequency: float,
                                                                    damping: float,
                                                                    gain: float) -> None:
    model = MSDModel(tank=EXAMPLE_TANK)
    acc = _random_acc(2, 600, seed=5)
    eta = simulate_scaled(model, acc, _scalings(2, frequency=frequency, damping=damping,
                                                gain=gain), 0.004, np)
    exact = ModalFilter(model.omega * frequency, model.zeta * damping, model.eta_gain * gain,
                        0.004).run(acc)
    assert np.max(np.abs(eta - exact)) < 1e-11


def test_decimate_then_upsample_keeps_a_ramp_inside_the_record() -> None:
    fine = np.arange(100, dtype=float)[None, :]
    back = upsample(decimate(fine, 5, np), 5, 100, np)
    assert np.allclose(back[0, 2:-3], fine[0, 2:-3])


@pytest.mark.parametrize("arch", ["tuning", "residual", "blackbox"])
def test_the_training_loss_falls(trained: dict[str, Fitted], arch: str) -> None:
    """Training improves on its first epoch where it is judged: the selection RMSE it keeps the
    best epoch by. Not the epochs' mean training loss: on ten training trials in two batches that
    is as noisy as the trials are unlike, and which trials train is decided by their recipes'
    hashes, so any change in a planner's last bits redraws it (reshaping the end-point correction
    of `hit_endpoints` by less than 1e-6 m/s² turned 0.0061 → 0.0050 into 0.0087 → 0.0111)."""
    history = trained[arch].result.history
    assert len(history) == 4
    first, *later = (epoch["selection_rmse_m"] for epoch in history)
    assert min(later) < first
    assert trained[arch].result.best_selection_rmse_m == min(first, *later)


@pytest.mark.parametrize("arch", ["tuning", "residual", "blackbox"])
def test_onnx_and_torch_agree_within_a_micrometre(trained: dict[str, Fitted],
                                                   twin_data: Dataset, arch: str) -> None:
    fitted = trained[arch]
    model = LearnedModel.load(fitted.path, tank=twin_data.tank, fluid=twin_data.fluid,
                              dt=twin_data.dt)
    acc = np.concatenate([twin_data.acc[:5], _random_acc(2, twin_data.acc.shape[1], seed=9)])
    with torch.no_grad():
        expected = predict(fitted.result.net, twin_data.model, torch.as_tensor(acc),
                           twin_data.dt)["eta"].numpy()
    eta = model.simulate(acc, twin_data.dt)
    assert eta.shape == acc.shape
    assert np.max(np.abs(eta)) > 1e-4  # a real prediction, not zeros
    assert np.max(np.abs(eta - expected)) < 1e-6
    # Dynamic axes: another batch size and length, and a single unbatched series.
    single = model.simulate(acc[0, :777], twin_data.dt)
    assert single.shape == (777,)


@pytest.mark.parametrize("arch", ["tuning", "residual", "blackbox"])
def test_a_flask_at_rest_does_not_slosh(trained: dict[str, Fitted], twin_data: Dataset,
                                        arch: str) -> None:
    """No motion, no η: the networks' biases must not invent a constant offset."""
    model = LearnedModel.load(trained[arch].path)
    assert np.max(np.abs(model.simulate(np.zeros((3, 400)), twin_data.dt))) < 1e-9


def test_the_selection_split_is_cut_from_training_and_stable(twin_data: Dataset) -> None:
    fit_rows, selection = twin_data.selection_split(0.25)
    train_rows = twin_data.indices("train")
    assert selection.size == round(0.25 * train_rows.size) >= 1
    assert np.array_equal(np.sort(np.concatenate([fit_rows, selection])), train_rows)
    assert not set(selection) & set(twin_data.indices("validation"))
    again_fit, again_selection = load_dataset(twin_data.path).selection_split(0.25)
    assert np.array_equal(again_selection, selection) and np.array_equal(again_fit, fit_rows)
    with pytest.raises(ValueError, match="selection fraction"):
        twin_data.selection_split(1.0)


def test_training_never_looks_at_the_validation_split(twin_dataset: Path,
                                                      tmp_path: Path) -> None:
    """The same run on a copy whose validation η is zeroed: identical epochs and weights, so
    the figures reported on validation are of trajectories the run has not seen."""
    blinded = tmp_path / "blinded.h5"
    blinded.write_bytes(twin_dataset.read_bytes())
    with h5py.File(blinded, "r+") as file:
        rows = np.flatnonzero(file["trials/split"].asstr()[...] == "validation")
        eta = file["eta"][...]
        eta[rows] = 0.0
        file["eta"][...] = eta
    settings = TrainSettings("residual", SMALL, max_epochs=2, progress=False)
    original = train(settings, load_dataset(twin_dataset), tmp_path / "original")
    other = train(settings, load_dataset(blinded), tmp_path / "blinded")
    assert original.history == other.history
    for a, b in zip(original.net.state_dict().values(), other.net.state_dict().values(),
                    strict=True):
        assert torch.equal(a, b)


def test_the_model_card_describes_the_model(trained: dict[str, Fitted],
                                            twin_data: Dataset) -> None:
    card = LearnedModel.load(trained["residual"].path).card
    assert card.architecture == "residual"
    assert card.tank == twin_data.tank and card.dt == twin_data.dt
    assert card.dataset["sha256"] == twin_data.sha256
    assert card.dataset["splits"] == twin_data.split_counts()
    assert card.hyperparameters["hidden"] == SMALL.hidden
    assert card.metrics["validation_rmse"] > 0
    assert {"torch", "onnxruntime", "labd"} <= set(card.versions)


def test_a_model_for_another_station_or_no_model_is_refused(trained: dict[str, Fitted],
                                                            tmp_path: Path) -> None:
    path = trained["tuning"].path
    wider = EXAMPLE_TANK.model_copy(update={"width": 0.2})
    with pytest.raises(ModelCardError, match="tank"):
        LearnedModel.load(path, tank=wider)
    with pytest.raises(ModelCardError, match="fluid"):
        LearnedModel.load(path, fluid=Fluid(viscosity=1e-5))
    with pytest.raises(ModelCardError, match="dt"):
        LearnedModel.load(path, dt=0.002)
    with pytest.raises(ModelCardError, match="dt"):
        LearnedModel.load(path).simulate(np.zeros(100), 0.008)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ModelCardError, match="not an ONNX model"):
        LearnedModel.load(junk)
    with pytest.raises(ModelCardError, match="no such"):
        LearnedModel.load(tmp_path / "missing.onnx")


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # torch's legacy exporter says so
def test_an_onnx_file_without_a_card_is_not_a_labd_model(tmp_path: Path) -> None:
    net = torch.nn.Linear(3, 1)
    path = tmp_path / "plain.onnx"
    torch.onnx.export(net, (torch.zeros(1, 3),), str(path), dynamo=False)
    with pytest.raises(ModelCardError, match="not a labd model"):
        LearnedModel.load(path)


def test_a_resumed_run_continues_where_it_stopped(twin_data: Dataset, tmp_path: Path) -> None:
    settings = TrainSettings("residual", SMALL, max_epochs=4, progress=False, seed=3)
    straight = train(settings, twin_data, tmp_path / "straight")
    stopped = TrainSettings("residual", SMALL, max_epochs=2, progress=False, seed=3)
    train(stopped, twin_data, tmp_path / "resumed")
    resumed = train(settings, twin_data, tmp_path / "resumed", resume=True)
    assert [h["epoch"] for h in resumed.history] == [1, 2, 3, 4]
    for a, b in zip(straight.history, resumed.history, strict=True):
        assert a == pytest.approx(b, rel=1e-9)
    for (name, a), b in zip(straight.net.state_dict().items(),
                            resumed.net.state_dict().values(), strict=True):
        assert torch.allclose(a, b, rtol=0, atol=1e-7), name


def test_resuming_with_other_settings_is_refused(twin_data: Dataset, tmp_path: Path) -> None:
    train(TrainSettings("tuning", SMALL, max_epochs=1, progress=False), twin_data, tmp_path)
    other = TrainSettings("tuning", SMALL.model_copy(update={"hidden": 13}), max_epochs=2,
                          progress=False)
    with pytest.raises(ValueError, match="other settings"):
        train(other, twin_data, tmp_path, resume=True)


def test_on_a_linear_twin_the_tuning_scalings_move_to_the_true_ones(linear_twin_dataset: Path,
                                                                     tmp_path: Path) -> None:
    """The linear twin's liquid is the model with damping × 0.55, gain × 0.93 and a 30 ms delay:
    exactly what the scalings can express, so they are identifiable."""
    data = load_dataset(linear_twin_dataset)
    hyper = SMALL.model_copy(update={"hidden": 16, "scaling_weight": 1e-4})
    fitted = fit(TrainSettings("tuning", hyper, max_epochs=30, patience=30, progress=False),
                 data, tmp_path / "model")
    scalings = LearnedModel.load(fitted.path).scalings(data.acc)
    assert scalings is not None
    damping, gain = float(np.mean(scalings.damping)), float(np.mean(scalings.gain))
    # From the nominal 1, at least most of the way to the truth.
    assert abs(damping - LINEAR_TWIN.damping_scale) < 0.3 * (1 - LINEAR_TWIN.damping_scale)
    assert abs(gain - LINEAR_TWIN.gain_scale) < 0.5 * (1 - LINEAR_TWIN.gain_scale)
    assert fitted.card.metrics["validation_rmse"] < fitted.card.metrics["analytic_validation_rmse"]



def test_the_per_trial_loss_weighs_every_trial_the_same() -> None:
    """Two trials, errors 1 and 3 on every valid sample, the second with half its samples
    masked: pooled Eq. 12 counts samples, the per-trial loss is Table 1's mean RMSE, squared."""
    from plans.learning.train import _masked_mse

    measured = torch.zeros(2, 4, dtype=torch.float64)
    predicted = torch.tensor([[1.0] * 4, [3.0] * 4], dtype=torch.float64)
    mask = torch.tensor([[True] * 4, [True, True, False, False]])
    assert float(_masked_mse(predicted, measured, mask)) == pytest.approx((4 * 1 + 2 * 9) / 6)
    assert float(_masked_mse(predicted, measured, mask, per_trial=True)) == pytest.approx(
        ((1 + 3) / 2) ** 2, rel=1e-9)
