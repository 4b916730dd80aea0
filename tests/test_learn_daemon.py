"""Learning across trials through the run engine: the real simulated daemon on the sloshier twin
(the planner never sees its truth), a restart in the middle of the loop, and a loop rebuilt from
the journal that decides the trial a crash left undecided."""

from __future__ import annotations

import asyncio
import json
import signal
from pathlib import Path

import numpy as np
import pytest

from drivers.twin.liquid import LiquidTruth, LiquidTruthConfig
from labd.api.client import Client
from labd.cli import main
from labd.journal import AsyncJournal, Journal, TrialResult
from labd.journal.store import learn_rows
from labd.scheduler.learning import WINDOW_KEY, Learning, first_plan
from labd.scheduler.placement import Workspace
from plans.campaign import Campaign, CampaignPolicy, SettleRule
from plans.learnspec import LearnSpec
from plans.models import EXAMPLE_TANK, MSDModel
from plans.recipe import Limits, Recipe
from tests.daemon_helpers import Daemon, running, wait_for

MODEL = MSDModel(tank=EXAMPLE_TANK)
SLOSHIER = {"LABD_TWIN__GAIN_SCALE": "1.2", "LABD_TWIN__FREQUENCY_SCALE": "0.95"}
LEARN = {"name": "learn", "policy": {
    "learn": {"target": "time", "eta_max": 0.005, "trials": 4},
    "settle": {"mode": "camera", "threshold_m": 0.0001, "hold_s": 0.5, "timeout_s": 60.0}}}


def _queue(daemon: Daemon) -> list[int]:
    # The first plan is made at the door: give it longer than the helper client's 2 s.
    with Client(daemon.endpoint, timeout_s=60) as client:
        return client.call("queue.add", {"campaign": LEARN})["item_ids"]


def _finished(client: Client, ids: list[int]) -> bool:
    states = {client.call("queue.get", {"id": i})["item"]["state"] for i in ids}
    return states <= {"done", "failed", "aborted", "removed"}


def _check_iterations(client: Client, ids: list[int]) -> list[dict]:
    """The campaign's runs: every done run is one iteration, numbered 1, 2, … once each, each
    recipe within the limits; returns the done runs."""
    lines = client.call("results.list", {"campaigns": ["learn"]})["trials"]
    done = [line for line in lines if line["state"] == "done"]
    assert [line["learn_iteration"] for line in done] == list(range(1, len(done) + 1)), lines
    assert all(line["learn_iteration"] is None for line in lines if line["state"] != "done")
    for item_id in ids:
        body = client.call("queue.get", {"id": item_id, "include_recipe": True})["recipe"]
        Recipe.model_validate(body, context={"limits": Limits()})  # raises on any limit
    return done


@pytest.mark.slow
def test_the_daemon_learns_the_time_optimal_move_on_the_sloshier_twin(tmp_path: Path,
                                                                       capsys) -> None:
    with running(tmp_path, **SLOSHIER) as (daemon, client):
        ids = _queue(daemon)
        wait_for(lambda: _finished(client, ids), 600, "the learning campaign", daemon)
        done = _check_iterations(client, ids)
        states = [client.call("queue.get", {"id": i})["item"]["state"] for i in ids]
    first, later = done[0], done[1:]
    assert first["duration_s"] == pytest.approx(1.272)  # planned on the model the daemon has
    assert first["planned_limit_m"] == pytest.approx(0.005)
    assert first["peak_eta_measured_m"] > 0.005  # which under-predicts this flask
    assert later, "the loop re-planned after a peak over the limit"
    assert all(line["duration_s"] > first["duration_s"] for line in later)
    assert all(line["planned_limit_m"] < 0.005 for line in later)
    assert all(line["peak_eta_measured_m"] <= 0.00525 for line in later), done
    final = done[-1]
    if final["learn_action"] == "converged":
        assert 0.00475 <= final["peak_eta_measured_m"] <= 0.005
        assert states[len(done):] == ["removed"] * (len(ids) - len(done))
    else:
        assert final["learn_action"] == "budget spent" and len(done) == len(ids)

    assert main(["results", "learn", "--state-dir", str(daemon.folder / "state")]) == 0
    table = capsys.readouterr().out
    assert "learning campaign learn:" in table and final["learn_action"] in table


@pytest.mark.slow
def test_a_restart_mid_loop_neither_loses_nor_repeats_an_iteration(tmp_path: Path) -> None:
    daemon = Daemon(tmp_path, **SLOSHIER)
    client = daemon.start()
    try:
        ids = _queue(daemon)

        def second_trial_running() -> bool:
            lines = client.call("results.list", {"campaigns": ["learn"]})["trials"]
            second = client.call("queue.get", {"id": ids[1]})["item"]["state"]
            return any(line["learn_iteration"] == 1 for line in lines) and second == "running"

        wait_for(second_trial_running, 300, "iteration 1 and the second trial", daemon)
        daemon.signal(signal.SIGKILL)  # a crash: nothing is concluded on the way out
        daemon.wait()
    finally:
        client.close()
    with running(tmp_path, **SLOSHIER) as (daemon, client):
        wait_for(lambda: _finished(client, ids), 600, "the campaign after the restart", daemon)
        done = _check_iterations(client, ids)
        second = client.call("queue.get", {"id": ids[1]})
        history = client.call("history.list", {"limit": 1000})["entries"]
    assert [r["status"] for r in second["results"]][:2] == ["interrupted", "done"]
    assert done[1]["recipe"] != done[0]["recipe"]  # the rerun ran the re-plan, not the first
    numbers = [e["data"]["iteration"] for e in history if e["event"] == "learn.iteration"]
    assert sorted(numbers) == list(range(1, len(done) + 1))


def test_a_loop_rebuilt_from_the_journal_decides_the_trial_a_crash_left_undecided(
        tmp_path: Path) -> None:
    """The daemon died between a trial's result and its iteration: before the campaign's next
    trial runs, the rebuilt loop decides it (re-planning on the measurement kept in the result),
    and the next trial gets the new plan."""
    spec = LearnSpec(trials=3)
    recipe = first_plan(spec, MODEL, Limits(), "learn")
    policy = CampaignPolicy(learn=spec, settle=SettleRule(threshold_m=0.0001))
    journal = AsyncJournal(Journal(tmp_path / "labd.db"))
    truth = LiquidTruth(MODEL, LiquidTruthConfig(gain_scale=1.2, frequency_scale=0.95))
    measured = truth.simulate(np.concatenate([np.asarray(recipe.a), np.zeros(250)]), 0.004)

    async def scenario() -> tuple[Recipe, list]:
        added = await journal.run(Journal.add_campaign,
                                  Campaign(name="learn", policy=policy, recipes=[recipe]))
        item = await journal.run(Journal.claim_next)
        window = [float(v) for v in measured]
        await journal.run(Journal.finish, item.item_id,
                          TrialResult(status="done", details={WINDOW_KEY: window}))
        nxt = await journal.run(Journal.claim_next)
        assert nxt is not None and nxt.item_id == added.item_ids[1]
        learning = Learning(journal, MODEL, Limits(), Workspace())  # a fresh daemon's
        assert await learning.prepare(nxt) is None  # decided, and kept, before it returns
        detail = await journal.run(Journal.item, nxt.item_id, include_recipe=True)

        def rows(j: Journal) -> list:
            with j.snapshot() as conn:
                return learn_rows(conn, added.campaign_id)
        return Recipe.model_validate(detail.recipe), await journal.run(rows)

    try:
        revised, rows = asyncio.run(scenario())
    finally:
        journal.close()
    assert len(rows) == 1 and rows[0].iteration == 1
    assert rows[0].measured_peak_m == pytest.approx(float(np.max(np.abs(measured))))
    assert rows[0].measured_peak_m > 0.005 and rows[0].action.startswith("re-planned")
    assert revised.duration > recipe.duration and revised.name == "learn-2"
    assert rows[0].next_recipe_sha256 != rows[0].recipe_sha256
    assert json.loads(revised.to_json())["meta"]["problem"]["eta_max"] == \
        pytest.approx(rows[0].next_limit_m)
