"""`labd model train | tune | evaluate` as a user runs them, on small twin data; the distributed
Optuna study against a real PostgreSQL server."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import optuna
import pytest
import torch
from postgres_server import PostgresServer, postgres_bin

from labd.cli import main
from plans.models.learned import LearnedModel

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
SMALL = ["--hidden", "8", "--batch-size", "8", "--threads", "1", "--quiet"]


@pytest.fixture(scope="module")
def data(twin_dataset: Path) -> Path:
    return twin_dataset


def test_train_then_evaluate_prints_table_1_and_writes_the_trials(data: Path, tmp_path: Path,
                                                                   capsys) -> None:
    out = tmp_path / "residual"
    assert main(["model", "train", "--arch", "residual", "--data", str(data), "-o", str(out),
                 "--epochs", "2", "--name", "res-test", *SMALL]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["epochs_run"] == 2 and Path(summary["model"]).is_file()
    assert LearnedModel.load(summary["model"]).name == "res-test"

    table_csv = tmp_path / "trials.csv"
    assert main(["model", "evaluate", summary["model"], "--data", str(data), "--split",
                 "validation", "--csv", str(table_csv)]) == 0
    printed = capsys.readouterr().out
    assert "analytic" in printed and "res-test" in printed and "rmse" in printed
    rows = list(csv.DictReader(table_csv.open()))
    n_validation = sum(1 for _ in rows) // 2
    assert n_validation > 0
    assert {r["model"] for r in rows} == {"analytic", "res-test"}
    assert all(float(r["rmse_m"]) > 0 for r in rows)


def test_train_resumes_from_its_checkpoint(data: Path, tmp_path: Path, capsys) -> None:
    args = ["model", "train", "--arch", "tuning", "--data", str(data), "-o", str(tmp_path),
            *SMALL]
    assert main([*args, "--epochs", "1"]) == 0
    capsys.readouterr()
    assert main([*args, "--epochs", "3", "--resume"]) == 0
    assert json.loads(capsys.readouterr().out)["epochs_run"] == 3


def test_evaluate_refuses_a_model_of_another_tank(data: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "m"
    assert main(["model", "train", "--arch", "blackbox", "--data", str(data), "-o", str(out),
                 "--epochs", "1", *SMALL]) == 0
    other = tmp_path / "other.h5"
    shutil.copy(data, other)
    with h5py.File(other, "r+") as f:
        tank = json.loads(f.attrs["tank"])
        f.attrs["tank"] = json.dumps({**tank, "length": 0.08})
    capsys.readouterr()
    assert main(["model", "evaluate", str(out / "model.onnx"), "--data", str(other)]) == 2
    assert "tank" in capsys.readouterr().err


def test_bad_training_input_is_a_clear_error(data: Path, tmp_path: Path, capsys) -> None:
    assert main(["model", "train", "--arch", "tuning", "--data", str(data), "-o", str(tmp_path),
                 "--hidden", "0", "--quiet"]) == 2
    assert "hidden" in capsys.readouterr().err
    assert main(["model", "train", "--arch", "tuning", "--data", str(tmp_path / "none.h5"),
                 "-o", str(tmp_path), "--quiet"]) == 2
    assert "none.h5" in capsys.readouterr().err


def test_tune_defaults_to_an_sqlite_study_in_the_output_folder(data: Path, tmp_path: Path,
                                                               capsys) -> None:
    assert main(["model", "tune", "--arch", "tuning", "--data", str(data), "-o", str(tmp_path),
                 "--trials", "2", "--epochs", "1", "--threads", "1", "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["trials"] == 2 and Path(summary["best_model"]).is_file()
    study = optuna.load_study(study_name="labd", storage=f"sqlite:///{tmp_path / 'optuna.db'}")
    assert len(study.trials) == 2


@pytest.mark.skipif(postgres_bin() is None, reason="PostgreSQL is not installed (the Makefile "
                    "installs it)")
def test_two_workers_share_one_study_on_postgresql(data: Path, tmp_path: Path) -> None:
    server = PostgresServer()
    server.start()
    try:
        env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
        workers = [
            subprocess.Popen(
                [sys.executable, "-m", "labd", "model", "tune", "--arch", "tuning",
                 "--data", str(data), "-o", str(tmp_path / f"worker-{i}"), "--trials", "2",
                 "--epochs", "1", "--storage", server.url, "--study", "shared",
                 "--seed", str(i), "--threads", "1", "--quiet"],
                env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            for i in range(2)]
        for worker in workers:
            _, err = worker.communicate(timeout=600)
            assert worker.returncode == 0, err.decode(errors="replace")
        trials = optuna.load_study(study_name="shared", storage=server.url).get_trials()
    finally:
        server.stop()
    numbers = [t.number for t in trials]
    assert sorted(numbers) == [0, 1, 2, 3]  # four trials, none counted twice
    by_worker = {t.user_attrs["worker"] for t in trials}
    assert len(by_worker) == 2  # both workers added trials
    folders = sorted(p.name for p in tmp_path.glob("worker-*/trial-*"))
    assert len(folders) == 4 and len(set(folders)) == 4
