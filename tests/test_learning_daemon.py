"""`model.learned` in the daemon: each trial records the learned η beside the analytic one in
`/model/eta`, the model card in the file's metadata, and the model's figures in the results."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from labd.cli import main
from labd.recorder.topics import MODEL_ETA
from plans.learning.dataset import load_dataset
from plans.learning.networks import Hyperparameters
from plans.learning.pipeline import fit
from plans.learning.train import TrainSettings
from plans.models.learned import LearnedModel
from tests.daemon_helpers import QUICK_POLICY, Daemon, item_states, quick_recipe, running, wait_for
from tests.test_daemon_e2e import read_trial

pytestmark = pytest.mark.slow
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def model_file(twin_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    hyper = Hyperparameters(hidden=8, batch_size=8, learning_rate=1e-2)
    return fit(TrainSettings("residual", hyper, max_epochs=2, progress=False),
               load_dataset(twin_dataset), tmp_path_factory.mktemp("model"),
               name="twin-residual").path


def test_each_trial_records_the_learned_prediction(model_file: Path, tmp_path: Path,
                                                   capsys) -> None:
    recipe = quick_recipe("learned-a")
    with running(tmp_path, LABD_MODEL__LEARNED=str(model_file)) as (daemon, client):
        ids = client.add(recipes=[recipe], name="learned", policy=QUICK_POLICY)["item_ids"]
        wait_for(lambda: item_states(client, ids) == ["done"], 120, "the trial", daemon)
        result = client.call("queue.get", {"id": ids[0]})["results"][-1]
        state_dir = Path(daemon.env["LABD_PATHS__STATE_DIR"])

    trial = read_trial(Path(result["file_path"]))
    predictions = [m for _, m in trial["messages"][MODEL_ETA]]
    learned = np.array([m["twin-residual"] for m in predictions])
    analytic = np.array([m["analytic"] for m in predictions])
    # The field is the model's simulation of the commanded motion and its tail, sample by sample.
    model = LearnedModel.load(model_file)
    tail = round(recipe.settle_s / recipe.dt)
    expected = model.simulate(np.concatenate([recipe.arrays[2], np.zeros(tail)]), recipe.dt)
    assert learned.size == expected.size
    assert np.max(np.abs(learned - expected)) < 1e-9
    assert not np.allclose(learned, analytic)

    cards = {k: json.loads(v) for k, v in trial["metadata"]["labd.models"].items()}
    assert cards["twin-residual"]["architecture"] == "residual"
    assert cards["twin-residual"]["schema"] == "labd.model/1"

    figures = result["metrics"]["twin-residual"]
    assert figures["rmse"] > 0 and "rmse" in result["metrics"]  # its own, beside the analytic
    assert main(["results", "--state-dir", str(state_dir), "--format", "json"]) == 0
    summary = json.loads(capsys.readouterr().out)["summaries"][0]
    assert set(summary["models"]) == {"analytic", "twin-residual"}
    assert main(["results", "--state-dir", str(state_dir), "--format", "csv"]) == 0
    row = next(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert float(row["twin-residual_rmse_m"]) == pytest.approx(figures["rmse"])
    assert float(row["rmse_m"]) == pytest.approx(result["metrics"]["rmse"])


def test_a_model_for_another_tank_stops_the_start(model_file: Path, tmp_path: Path) -> None:
    daemon = Daemon(tmp_path, LABD_MODEL__LEARNED=str(model_file), LABD_TANK__WIDTH="0.2")
    run = subprocess.run([sys.executable, "-m", "labd", "run"], env=daemon.env,
                         capture_output=True, timeout=120, check=False)
    assert run.returncode != 0
    assert b"tank" in run.stderr + run.stdout
