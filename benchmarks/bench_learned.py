"""Benchmark: the learned models (seed §2.3) at inference and in training.

- Inference on 1,000 random trajectories of 6 s at 4 ms, one core: `LearnedModel.simulate`
  (onnxruntime, one thread, plus labd's exact MSD kernel for tuning/residual) against the same
  network in torch (one thread, no_grad) in the same run, and the analytic `MSDModel` beside.
- Per-trial latency in the daemon: what `_score` adds for a learned model, i.e. `predict` on one
  trial's commanded acceleration plus its tail, against the analytic model's `predict`.
- Training: the wall time of default training epochs and of one tuning trial on a small
  `labd dataset synth` set (or `--data FILE`), extrapolated to the seed's 9,822 trajectories.

The weights do not matter for speed, so inference uses untrained networks of the default size.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from datetime import UTC, datetime  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.signal as signal  # noqa: E402
import torch  # noqa: E402

from labd.cli import main as labd_main  # noqa: E402
from labd.cli.model import BLACKBOX_HIDDEN, DEFAULT_HIDDEN  # noqa: E402
from labd.scheduler.prediction import predict as daemon_predict  # noqa: E402
from plans.learning.dataset import load_dataset  # noqa: E402
from plans.learning.export import export_onnx, versions  # noqa: E402
from plans.learning.networks import Hyperparameters, SloshNet, eta_scale, predict  # noqa: E402
from plans.learning.train import TrainSettings, train  # noqa: E402
from plans.learning.tune import TuneSettings, tune  # noqa: E402
from plans.models import EXAMPLE_TANK, Fluid, MSDModel  # noqa: E402
from plans.models.learned import LearnedModel, ModelCard  # noqa: E402

DT = 0.004
N_TRAJECTORIES = 1_000
N_SAMPLES = 1_500  # 6 s
SEED_TRAJECTORIES = 9_822
ARCHITECTURES = ("tuning", "residual", "blackbox")


def random_accelerations(rng: np.random.Generator, count: int, n: int) -> np.ndarray:
    """Smooth random accelerations within ±3 m/s², starting at rest (as bench_msd draws them)."""
    noise = rng.normal(size=(count, n))
    sos = signal.butter(2, 4.0, fs=1 / DT, output="sos")
    out = signal.sosfilt(sos, noise, axis=-1)
    out *= 3.0 / np.max(np.abs(out), axis=-1, keepdims=True)
    out[:, 0] = 0.0
    return out


def best_of(fn: Callable[[], object], repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def untrained(architecture: str, model: MSDModel, folder: Path) -> tuple[SloshNet, LearnedModel]:
    torch.manual_seed(0)
    hyper = Hyperparameters(hidden=BLACKBOX_HIDDEN if architecture == "blackbox"
                            else DEFAULT_HIDDEN)
    net = SloshNet(architecture, hyper, eta_scale(model)).eval()  # type: ignore[arg-type]
    card = ModelCard(name=f"bench-{architecture}", architecture=architecture, dt=DT,
                     decimation=hyper.decimation, tank=model.tank, fluid=model.fluid,
                     msd={"n_modes": model.n_modes, "c1": model.c1, "n1": model.n1,
                          "g": model.g},
                     dataset={"path": "none", "sha256": "", "splits": {}},
                     hyperparameters=hyper.model_dump(), metrics={}, versions=versions(),
                     created_utc=datetime.now(UTC).isoformat(timespec="seconds"))
    path = export_onnx(net, card, folder / f"{architecture}.onnx")
    return net, LearnedModel.load(path, tank=model.tank, fluid=model.fluid, dt=DT, threads=1)


def inference(model: MSDModel, folder: Path) -> None:
    acc = random_accelerations(np.random.default_rng(1), N_TRAJECTORIES, N_SAMPLES)
    analytic = best_of(lambda: model.simulate(acc, DT))
    print(f"\nInference, {N_TRAJECTORIES} × {N_SAMPLES * DT:g} s trajectories, one core "
          f"(analytic MSDModel: {analytic:.3f} s)")
    print(f"{'architecture':<12} {'ORT (s)':>9} {'torch (s)':>10} {'torch/ORT':>10} "
          f"{'max |Δη| (m)':>13}")
    tensor = torch.as_tensor(acc)
    for architecture in ARCHITECTURES:
        net, learned = untrained(architecture, model, folder)
        with torch.no_grad():
            ort_s = best_of(lambda learned=learned: learned.simulate(acc, DT))
            torch_s = best_of(lambda net=net: predict(net, model, tensor, DT), repeats=2)
            difference = np.max(np.abs(learned.simulate(acc[:50], DT)
                                       - predict(net, model, tensor[:50], DT)["eta"].numpy()))
        print(f"{architecture:<12} {ort_s:9.3f} {torch_s:10.3f} {torch_s / ort_s:9.2f}× "
              f"{difference:13.1e}")


def daemon_latency(model: MSDModel, folder: Path) -> None:
    """One trial: a 2 s motion and 1 s of settling, as the scheduler's `_score` predicts it."""
    acc = random_accelerations(np.random.default_rng(2), 1, 500)[0]
    print("\nPer-trial prediction latency in the daemon (2 s motion + 1 s tail), median of 30")
    baseline = [best_of(lambda: daemon_predict(model, acc, DT, 0, 1.0), 1) for _ in range(30)]
    print(f"{'analytic':<12} {statistics.median(baseline) * 1e3:8.2f} ms (baseline)")
    for architecture in ARCHITECTURES:
        _, learned = untrained(architecture, model, folder)
        times = [best_of(lambda learned=learned: daemon_predict(learned, acc, DT, 0, 1.0), 1)
                 for _ in range(30)]
        median = statistics.median(times)
        print(f"{architecture:<12} {median * 1e3:8.2f} ms "
              f"({median / statistics.median(baseline):.1f}× the analytic)")


def training(data_path: Path | None, folder: Path, epochs: int) -> None:
    if data_path is None:
        data_path = folder / "bench.h5"
        print("\nTraining set: labd dataset synth --count 64 --mix seed (6 s)", flush=True)
        labd_main(["dataset", "synth", "--mix", "seed", "--count", "64", "--seed", "5",
                   "-o", str(data_path)])
    data = load_dataset(data_path)
    n_train = data.split_counts()["train"]
    print(f"\nTraining on {data_path.name}: {n_train} training trajectories, {epochs} epochs, "
          f"default hyperparameters, one thread")
    default_epochs = TrainSettings("tuning").max_epochs
    print(f"{'architecture':<12} {'s/epoch':>8} {'ms per trajectory-epoch':>24} "
          f"{'9,822-set epoch (min)':>22} {f'default run, {default_epochs} epochs (min)':>30}")
    for architecture in ARCHITECTURES:
        hidden = BLACKBOX_HIDDEN if architecture == "blackbox" else DEFAULT_HIDDEN
        settings = TrainSettings(architecture, Hyperparameters(hidden=hidden),  # type: ignore[arg-type]
                                 max_epochs=epochs, patience=epochs, progress=False)
        t0 = time.perf_counter()
        train(settings, data, folder / f"train-{architecture}")
        seconds = (time.perf_counter() - t0) / epochs
        # Per training trajectory, the selection pass included; the seed set trains on 90 %.
        per_trajectory = seconds / n_train
        full_epoch_min = per_trajectory * SEED_TRAJECTORIES * 0.9 / 60
        print(f"{architecture:<12} {seconds:8.2f} {per_trajectory * 1e3:24.2f} "
              f"{full_epoch_min:22.1f} {full_epoch_min * default_epochs:30.0f}")
    t0 = time.perf_counter()
    tune(TuneSettings("residual", trials=1, storage=f"sqlite:///{folder / 'bench.db'}",
                      study="bench", max_epochs=epochs, patience=epochs), data, folder / "tune")
    print(f"one tuning trial (residual, {epochs} epochs, SQLite): "
          f"{time.perf_counter() - t0:.1f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--data", type=Path, help="dataset to time training on")
    parser.add_argument("--epochs", type=int, default=3, help="epochs timed per architecture")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = MSDModel(tank=EXAMPLE_TANK, fluid=Fluid())
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        inference(model, folder)
        daemon_latency(model, folder)
        training(args.data, folder, args.epochs)


if __name__ == "__main__":
    main()
