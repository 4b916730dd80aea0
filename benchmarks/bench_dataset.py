"""Benchmark: datasets. `synth` of the seed's whole set, `build` from MCAP (one process, the
pool, a Dask LocalCluster), and reading the file in training batches.

Figures and their baselines, measured in the same run:
- synth, 9,822 × 6 s, seed mix: wall time of the twin's truth and the file for every trial,
  against the truth run trial by trial (timed on a sample, extrapolated). Making the recipes is
  timed apart: industrial ones all made, optimised ones (`plans.ocp` solves) made on a sample
  per kind and extrapolated to the mix's counts, their slots filled by the sample's recipes;
- build: trials/s and MB/s per core on trial files written with labd's recorder (the
  simulation's 640×400 frames at 180 fps, 2 s each); the 2-process pool against one process;
  a Dask LocalCluster of 2 worker processes against the pool; the three files must be equal;
- read: 64-trial training batches (acc, eta, mask) in shuffled order from the file, against the
  same batches from arrays in memory.

    python benchmarks/bench_dataset.py [--count 9822] [--build-trials 16]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from collections import Counter
from pathlib import Path

import h5py
import numpy as np

from drivers.ids.synthetic import render_spec
from drivers.twin.compositor import SurfaceCompositor
from drivers.twin.liquid import LiquidTruth
from labd.config import Settings
from labd.datasets.build import build, find_inputs
from labd.datasets.synth import synthesise, trial_samples
from labd.datasets.writer import DatasetWriter
from labd.recorder import Recorder
from plans.acquisition import SEED_MIX, draw_plan, make_recipe
from plans.kinds import OPTIMISED_KINDS
from plans.recipe import Recipe

SETTINGS = Settings()
MODEL = SETTINGS.msd_model()
DT = SETTINGS.limits.dt
OCP_SAMPLE = {"ocp.min_slosh": 8, "ocp.time_optimal": 3, "ocp.mixing": 2}


def load() -> str:
    return "load average " + ", ".join(f"{x:.1f}" for x in os.getloadavg())


def seed_recipes(count: int) -> tuple[list[Recipe], float, float]:
    """The seed mix's recipes; returns (recipes, seconds to make the industrial ones, seconds
    the optimised ones would take, extrapolated from a sample per kind)."""
    specs = draw_plan(count, seed=0, mix=SEED_MIX)
    started = time.perf_counter()
    industrial = {s.index: make_recipe(s, MODEL) for s in specs if s.kind not in OPTIMISED_KINDS}
    industrial_s = time.perf_counter() - started
    counts = Counter(s.kind for s in specs)
    samples: dict[str, list[Recipe]] = {}
    optimised_s = 0.0
    for kind, n in OCP_SAMPLE.items():
        chosen = [s for s in specs if s.kind == kind][:n]
        started = time.perf_counter()
        samples[kind] = [make_recipe(s, MODEL) for s in chosen]
        per_recipe = (time.perf_counter() - started) / max(len(chosen), 1)
        optimised_s += per_recipe * counts[kind]
        print(f"  {kind}: {per_recipe:.2f} s per recipe ({len(chosen)} made), "
              f"{counts[kind]} in the mix")
    recipes = []
    for s in specs:
        if s.kind in OPTIMISED_KINDS:
            pool = samples[s.kind]
            recipes.append(pool[s.index % len(pool)].model_copy(update={"name": s.name}))
        else:
            recipes.append(industrial[s.index])
    return recipes, industrial_s, optimised_s


def bench_synth(count: int, folder: Path) -> Path:
    print(f"synth: {count} trials × 6 s, seed mix ({load()})")
    recipes, industrial_s, optimised_s = seed_recipes(count)
    truth = LiquidTruth(MODEL, SETTINGS.twin)
    path = folder / "synth.h5"
    started = time.perf_counter()
    with DatasetWriter(path, model=MODEL, dt=DT, length_s=6.0, source="synth",
                       command="bench_dataset") as writer:
        synthesise(recipes, truth, writer, campaign="bench")
    synth_s = time.perf_counter() - started
    sample = recipes[:16]
    started = time.perf_counter()
    for recipe in sample:
        acc = np.zeros(min(trial_samples(recipe), 1500))
        acc[: recipe.n_samples] = recipe.arrays[2][: acc.size]
        truth.simulate(acc, DT)
    one_by_one = (time.perf_counter() - started) / len(sample) * count
    print(f"  recipes: industrial {industrial_s:.1f} s (all made), optimised ≈ "
          f"{optimised_s / 60:.0f} min on one core (extrapolated)")
    print(f"  twin + file: {synth_s:.1f} s for {count} trials "
          f"({path.stat().st_size / 1e6:.0f} MB); trial by trial ≈ {one_by_one:.0f} s: "
          f"{one_by_one / synth_s:.1f}× faster batched")
    return path


def record_trials(folder: Path, n_trials: int) -> Path:
    """`n_trials` trial files as the daemon writes them: a 1 s cycloidal move and 1 s settle,
    frames of the twin's liquid at 180 fps, setpoints, feedback and model η at 250 Hz."""
    data = folder / "data"
    recorder = Recorder(data)
    spec = render_spec(SETTINGS.camera, MODEL.tank.length)
    compositor = SurfaceCompositor(spec, seed=1)
    rng = np.random.default_rng(1)
    truth = LiquidTruth(MODEL, SETTINGS.twin)
    config = SETTINGS.model_dump(mode="json")
    for k in range(n_trials):
        recipe = make_recipe(draw_plan(n_trials, seed=3, mix=SEED_MIX.model_copy(update={
            "min_slosh": 0.0, "time_optimal": 0.0, "mixing": 0.0}))[k], MODEL, record_s=2.0)
        n = trial_samples(recipe)
        acc = np.zeros(n)
        acc[: recipe.n_samples] = recipe.arrays[2]
        eta = truth.simulate(acc, DT)
        predicted = MODEL.simulate(acc, DT)
        rs, rv, ra = recipe.arrays
        rest = n - recipe.n_samples  # at rest after the motion: s held, v = a = 0
        s = np.concatenate([rs, np.full(rest, rs[-1])])
        v, a = (np.concatenate([x, np.zeros(rest)]) for x in (rv, ra))
        recording = recorder.open_trial("bench", k + 1, recipe.file_stem,
                                        recipe_json=recipe.to_json(), config=config,
                                        calibration=None)
        t0 = time.monotonic_ns()
        pose = {"x_mm": 0.0, "y_mm": 0.0, "z_mm": 0.0, "o_deg": 0.0, "a_deg": 180.0,
                "t_deg": 0.0}
        for i in range(n):
            t = t0 + round(i * DT * 1e9)
            moved = {**pose, "y_mm": float(s[i] * 1e3)}
            if i < recipe.n_samples:
                recording.setpoint(t, {"seq": i, "s": float(s[i]), "v": float(v[i]),
                                       "a": float(a[i]), "pose": moved})
            recording.feedback(t, {"pose": moved, "buffer_length": 1, "rtc_switch": True,
                                   "error_code": 0, "seq": min(i, recipe.n_samples - 1)})
            recording.model_eta(t, {"analytic": float(predicted[i])})
        frame_times = np.arange(0, (n - 1) * DT, 1 / 180.0)
        for j, ft in enumerate(frame_times):
            value = float(np.interp(ft, np.arange(n) * DT, eta))
            image, _ = compositor.frame(value, rng)
            t = t0 + round(ft * 1e9)
            recording.image(t, j, image)
            recording.eta(t, {"frame_id": j, "ok": True, "eta_m": value, "points_used": 150})
        recording.finish({"frame_drops": 0, "peak_eta_measured_m": float(np.abs(eta).max())},
                         "done").result()
    return data


def bench_build(n_trials: int, folder: Path) -> None:
    print(f"build: {n_trials} trial files of 2 s ({load()})")
    data = record_trials(folder, n_trials)
    files = find_inputs([data])
    size = sum(p.stat().st_size for p in files) / 1e6
    timings: dict[str, float] = {}
    cpu: dict[str, float] = {}
    outputs = {}

    def run(label: str, **how: object) -> None:
        path = folder / f"build-{label}.h5"
        cpu_started = time.process_time()
        with DatasetWriter(path, model=MODEL, dt=DT, length_s=6.0, source="build",
                           command="bench_dataset") as writer:
            report = build(files, writer, **how)  # type: ignore[arg-type]
        assert report.written == n_trials, report
        timings[label] = report.seconds
        cpu[label] = time.process_time() - cpu_started  # this process only
        with h5py.File(path) as f:
            outputs[label] = {name: f[name][...] for name in ("acc", "eta", "mask", "s_fb")}

    run("one process", workers=1)
    run("pool of 2", workers=2)
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        run("dask 2 workers", scheduler=cluster.scheduler_address)
    for label, arrays in outputs.items():
        for name, values in arrays.items():
            assert np.array_equal(values, outputs["one process"][name]), (label, name)
    one = timings["one process"]
    print(f"  {size:.0f} MB; one process {n_trials / one:.1f} trials/s, {size / one:.0f} MB/s "
          f"wall, {size / cpu['one process']:.0f} MB per CPU-second "
          f"({n_trials / cpu['one process']:.1f} trials per CPU-second)")
    pool = timings["pool of 2"]
    print(f"  pool of 2: {n_trials / pool:.1f} trials/s, {size / pool / 2:.0f} MB/s per core, "
          f"speed-up {one / pool:.2f}× over one process")
    dask = timings["dask 2 workers"]
    print(f"  Dask LocalCluster, 2 worker processes: {n_trials / dask:.1f} trials/s, "
          f"{pool / dask:.2f}× the pool; files identical: yes")


def bench_read(path: Path, rows: int = 64, epochs: int = 2) -> None:
    print(f"read: training batches of {rows} trials from {path.name} ({load()})")
    with h5py.File(path, "r") as f:
        n = f["acc"].shape[0]
        order = np.random.default_rng(0).permutation(n // rows)
        started = time.perf_counter()
        for _ in range(epochs):
            for b in order:
                where = slice(b * rows, (b + 1) * rows)
                _ = (f["acc"][where], f["eta"][where], f["mask"][where])
        from_file = epochs * order.size / (time.perf_counter() - started)
        memory = {name: f[name][...] for name in ("acc", "eta", "mask")}
    started = time.perf_counter()
    for _ in range(epochs):
        for b in order:
            where = slice(b * rows, (b + 1) * rows)
            _ = (memory["acc"][where].copy(), memory["eta"][where].copy(),
                 memory["mask"][where].copy())
    in_memory = epochs * order.size / (time.perf_counter() - started)
    print(f"  from the file {from_file:.0f} batches/s, in memory {in_memory:.0f} batches/s: "
          f"the file is {in_memory / from_file:.1f}× slower ({from_file * rows:.0f} trials/s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=9822)
    parser.add_argument("--build-trials", type=int, default=16)
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="bench-dataset-"))
    try:
        path = bench_synth(args.count, folder)
        bench_read(path)
        bench_build(args.build_trials, folder)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
