"""The API's methods from the command line, against a real API server and journal on loopback.

The server is test_api's: real ZeroMQ sockets, the real handlers and a real SQLite journal, with
a recording stand-in for the scheduler, so every command's effect can be read back.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from labd.api import Client
from labd.cli import main as labd
from labd.cli.client import last_line
from labd.cli.exits import ExitCode
from labd.cli.watch import CampaignWatch, Snapshot, format_duration, trial_time_s
from labd.config import load_settings
from labd.journal import Journal, TrialResult
from plans.campaign import SettleRule
from plans.models import EXAMPLE_TANK, MSDModel
from plans.profiles.cams import cycloidal
from plans.recipe import DEFAULT_LIMITS
from plans.shaping import relaxed
from tests.test_api import EXAMPLE, ServerThread, recipe

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerThread]:
    running = ServerThread(tmp_path_factory.mktemp("state"))
    yield running
    running.stop()


@pytest.fixture
def api(server: ServerThread, monkeypatch: pytest.MonkeyPatch) -> Iterator[Client]:
    """A client of the server, with the CLI pointed at it and the queue empty."""
    monkeypatch.setenv("LABD_API__ENDPOINT", server.endpoint)
    monkeypatch.setenv("LABD_API__EVENTS_ENDPOINT", server.events_endpoint)
    with Client(server.endpoint, timeout_s=30) as client:
        client.call("queue.clear")
        yield client


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = labd(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def run_json(capsys: pytest.CaptureFixture[str], *argv: str) -> Any:
    code, out, err = run(capsys, *argv, "--json")
    assert code == 0, err
    return json.loads(out)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# -- the queue -----------------------------------------------------------------------------------

def test_submit_list_move_remove_clear(api: Client, capsys: pytest.CaptureFixture[str],
                                       tmp_path: Path) -> None:
    folder = tmp_path / "batch"
    folder.mkdir()
    for name in ("a", "b", "c"):
        recipe(name).save(folder / f"{name}.json")
    added = run_json(capsys, "submit", str(folder))
    a, b, c = added["item_ids"]

    items = run_json(capsys, "queue")
    assert [i["recipe_name"] for i in items] == ["a", "b", "c"]

    assert run_json(capsys, "queue", "move", str(c), "0")["position"] == 0
    assert [i["id"] for i in api.call("queue.list")["items"]] == [c, a, b]

    code, out, _ = run(capsys, "queue", "remove", str(a))
    assert code == 0 and f"removed item {a} (a)" in out
    assert [i["id"] for i in api.call("queue.list")["items"]] == [c, b]

    assert run_json(capsys, "queue", "clear") == {"removed": 2}
    code, out, _ = run(capsys, "queue")
    assert code == 0 and "the queue is empty" in out


def test_a_refusal_exits_1_and_changes_nothing(api: Client,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    item = api.add(recipe=recipe("keep"))["item_ids"][0]
    code, _, err = run(capsys, "queue", "remove", "999999")
    assert code == ExitCode.FAILED and "refused" in err and "999999" in err
    assert [i["id"] for i in api.call("queue.list")["items"]] == [item]


def test_history_newest_first_with_paging(api: Client,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    api.add(recipe=recipe("h1"))
    page = run_json(capsys, "history", "--limit", "2")
    assert len(page["entries"]) == 2
    ids = [e["id"] for e in page["entries"]]
    assert ids == sorted(ids, reverse=True)
    older = run_json(capsys, "history", "--limit", "2", "--before", str(page["next_before_id"]))
    assert max(e["id"] for e in older["entries"]) < min(ids)
    code, out, _ = run(capsys, "history", "--limit", "1")
    assert code == 0 and "(older: labd history --before" in out


def test_the_last_trial_line() -> None:
    assert last_line({"status": "done", "peak_eta_measured_m": 0.01306,
                      "peak_eta_predicted_m": 0.01792}) == (
        "done, peak η 13.06 mm measured / 17.92 mm predicted")
    assert last_line({"status": "failed", "error": "camera: no frame"}) == (
        "failed: camera: no frame")


def test_status_names_the_queue(api: Client, capsys: pytest.CaptureFixture[str]) -> None:
    api.add(recipe=recipe("s1"))
    code, out, _ = run(capsys, "status")
    assert code == 0 and "queue:  1 queued" in out
    assert run_json(capsys, "status")["queue"]["queued"] == 1


# -- running -------------------------------------------------------------------------------------

def test_pause_now_resume_abort_reach_the_scheduler(server: ServerThread, api: Client,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    server.control.calls.clear()
    server.control.state = "running"
    assert run_json(capsys, "pause", "--now")["state"] == "paused"
    assert run_json(capsys, "resume")["state"] == "running"
    code, out, _ = run(capsys, "pause")
    assert code == 0 and out.startswith("paused")
    assert run_json(capsys, "resume")["state"] == "running"
    assert run_json(capsys, "abort")["state"] == "idle"
    assert server.control.calls == [("pause", True), ("resume", None), ("pause", False),
                                    ("resume", None), ("abort", None)]
    code, _, err = run(capsys, "resume")
    assert code == ExitCode.FAILED and "not paused" in err


# -- errors a person can act on ------------------------------------------------------------------

def test_no_daemon_is_exit_3_at_once(monkeypatch: pytest.MonkeyPatch,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("LABD_API__ENDPOINT", f"tcp://127.0.0.1:{free_port()}")
    code, _, err = run(capsys, "status")
    assert code == ExitCode.NO_DAEMON
    assert "nothing listens at tcp://127.0.0.1:" in err


def test_a_missing_file_is_named_by_its_resolved_path(capsys: pytest.CaptureFixture[str],
                                                      tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    for argv in (["submit", "nope.json"], ["validate", "nope.json"], ["preview", "nope.json"]):
        code, _, err = run(capsys, *argv)
        assert code == ExitCode.USAGE
        assert err.strip() == f"labd: no such file: {tmp_path.resolve() / 'nope.json'}"


@pytest.mark.parametrize(("argv", "hint"), [
    (["watch", "--untill-idle"], "did you mean '--until-idle'?"),
    (["queue", "--alll"], "did you mean '--all'?"),
    (["pause", "--nwo"], "did you mean '--now'?"),
    (["stauts"], "did you mean 'status'?"),
    (["queue", "remvoe", "3"], "did you mean 'remove'?"),
])
def test_a_typo_suggests_the_right_word(argv: list[str], hint: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exited:
        labd(argv)
    assert exited.value.code == 2
    assert hint in capsys.readouterr().err


def test_nonsense_gets_no_suggestion(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        labd(["watch", "--zzzzzz"])
    err = capsys.readouterr().err
    assert "unrecognized arguments: --zzzzzz" in err and "did you mean" not in err


def test_a_closed_pipe_ends_quietly(server: ServerThread, api: Client) -> None:
    api.add(recipe=recipe("pipe"))
    env = {**os.environ, "PYTHONPATH": str(ROOT), "LABD_API__ENDPOINT": server.endpoint}
    process = subprocess.Popen([sys.executable, "-m", "labd", "history", "--limit", "1000"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    assert process.stdout is not None and process.stderr is not None
    process.stdout.close()  # the reader is gone before labd writes a line (like `| head -0`)
    err = process.stderr.read().decode()
    assert process.wait(60) == ExitCode.BROKEN_PIPE
    assert err == ""


# -- validate and preview (no daemon) ------------------------------------------------------------

def test_validate_reports_each_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "good.json"
    recipe("good").save(good)
    too_long = tmp_path / "long.json"
    cycloidal(0.7, 1.6, name="long").save(too_long)  # within the limits, not the workspace
    too_hard = tmp_path / "hard.json"
    data = json.loads(EXAMPLE.read_text())
    data["a"][10] += 1.0  # breaks a_max or the integration of v, on sample 10
    too_hard.write_text(json.dumps(data))
    not_json = tmp_path / "broken.json"
    not_json.write_text("{\"schema\": ")

    code, out, _ = run(capsys, "validate", str(good))
    assert code == 0 and out.startswith(f"ok       {good}")

    code, out, _ = run(capsys, "validate", str(good), str(too_long), str(too_hard), "--json")
    assert code == ExitCode.FAILED
    reports = json.loads(out)
    assert [r["valid"] for r in reports] == [True, False, False]
    assert reports[0]["file"] == str(good.resolve()) and reports[0]["n_samples"] == 301
    workspace = reports[1]["errors"][0]
    assert workspace["type"] == "workspace"
    assert "spans 0.700 m" in workspace["msg"] and "0.620 m long" in workspace["msg"]
    assert any(e["loc"].startswith("recipe") and "[10]" in e["msg"] + e["loc"]
               for e in reports[2]["errors"])

    code, _, err = run(capsys, "validate", str(not_json))
    assert code == ExitCode.USAGE and f"{not_json.resolve()}: not JSON" in err


def test_preview_is_the_daemons_plan_preview(api: Client,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    local = run_json(capsys, "preview", str(EXAMPLE), "--points", "50")
    remote = api.call("plan.preview", {"recipe": json.loads(EXAMPLE.read_text()), "points": 50})
    assert local == remote
    code, out, _ = run(capsys, "preview", str(EXAMPLE))
    assert code == 0 and f"peak |η|  {local['peak_m'] * 1e3:8.3f} mm" in out


# -- watch ---------------------------------------------------------------------------------------

MODEL = MSDModel(tank=EXAMPLE_TANK)


def test_trial_time_under_the_model_rule_is_motion_tail_and_decay() -> None:
    trial = recipe("t")
    rule = SettleRule(mode="model", model_cycles=4.0)
    expected = trial.duration + max(trial.settle_s, MODEL.settle_time(4.0))
    assert trial_time_s(trial, rule, MODEL) == pytest.approx(expected)


def test_trial_time_under_the_camera_rule_follows_the_residual() -> None:
    trial = recipe("t")
    _, _, a = trial.arrays
    eta, _ = MODEL.simulate(np.concatenate([a, np.zeros(20_000)]), trial.dt, return_state=True)
    # The residual envelope's decay to the threshold, read off a long simulated tail.
    threshold = 1e-4
    loud = np.flatnonzero(np.abs(eta[trial.n_samples:]) > threshold)
    quiet_after_s = (loud[-1] + 1) * trial.dt
    rule = SettleRule(mode="camera", threshold_m=threshold, hold_s=0.5, timeout_s=60)
    estimate = trial_time_s(trial, rule, MODEL) - trial.duration - trial.settle_s - rule.hold_s
    # The envelope bounds |η|, so the estimate is no earlier than the last loud sample, and
    # within about a period of it.
    assert quiet_after_s - trial.settle_s <= estimate + 1e-9
    assert estimate <= quiet_after_s - trial.settle_s + 1 / MODEL.frequency[0]
    capped = SettleRule(mode="camera", threshold_m=threshold, hold_s=0.5, timeout_s=1.0)
    assert trial_time_s(trial, capped, MODEL) == pytest.approx(
        trial.duration + trial.settle_s + 1.0)


def test_watch_shows_the_current_campaign_its_trial_and_last_peaks(
        server: ServerThread, api: Client, monkeypatch: pytest.MonkeyPatch) -> None:
    api.add(recipes=[recipe(f"old{i}") for i in range(3)], name="old")
    new = api.add(recipes=[recipe(f"new{i}") for i in range(4)], name="new")
    results = iter([0.010, 0.011, 0.012, 0.013])
    with Journal.in_state_dir(server.state_dir) as scheduler:
        for _ in range(4):  # the three old trials and the first new one run...
            claimed = scheduler.claim_next()
            assert claimed is not None
            peak = next(results)
            scheduler.finish(claimed.item_id, TrialResult(
                status="done", peak_eta_measured_m=peak, peak_eta_predicted_m=peak + 0.002))
        running = scheduler.claim_next()  # ...and the second new one is running
    assert running is not None and running.item_id == new["item_ids"][1]

    async def status() -> dict[str, Any]:
        return {"state": "running", "reason": None, "current": {
            "item_id": running.item_id, "campaign": "new", "recipe": running.recipe.name,
            "attempt": 1}}
    monkeypatch.setattr(server.control, "status", status)

    snap, idle = CampaignWatch(api, MODEL).snapshot()
    assert not idle
    assert (snap.finished, snap.total) == (1, 4)  # the new campaign's, not 4/7
    assert snap.campaign == f"new ({new['campaign_id']})"
    assert snap.current == f"new1 (item {running.item_id})"
    assert snap.current_elapsed_s is not None and snap.current_elapsed_s < 3600
    one_trial = trial_time_s(recipe("x"), SettleRule(), MODEL)
    assert 2 * one_trial <= snap.remaining_s <= 3 * one_trial
    # The last peaks are this campaign's: the old campaign's trials are not mixed in.
    assert [p["item_id"] for p in snap.last_peaks] == [new["item_ids"][0]]
    assert snap.last_peaks[-1]["measured_m"] == pytest.approx(0.013)
    line = snap.line()
    assert "1/4" in line and "now: new1" in line and "left" in line
    assert "13.0/15.0" in line


def test_snapshot_line_when_nothing_runs() -> None:
    assert Snapshot(state="idle").line().startswith("[" + "#" * 30 + "] 0/0  idle")


def test_watch_json_until_idle(api: Client, capsys: pytest.CaptureFixture[str]) -> None:
    code = labd(["watch", "--until-idle", "--json"])
    out = capsys.readouterr().out
    assert code == 0
    assert json.loads(out.splitlines()[-1])["state"] in ("idle", "running", "paused")


def test_the_cli_starts_without_the_heavy_libraries() -> None:
    """`labd status` must answer fast: importing the CLI may not pull in the solvers."""
    probe = ("import sys, labd.cli; print(sorted(m for m in ('scipy', 'casadi', 'clarabel',"
             " 'plans.ocp.plan', 'drivers.ids.synthetic') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, check=True).stdout
    assert out.strip() == "[]"


def test_durations_read_plainly() -> None:
    assert [format_duration(s) for s in (0.4, 59.6, 61, 3725)] == [
        "0 s", "1 min 00 s", "1 min 01 s", "1 h 02 min"]


def test_config_paths_are_absolute(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A trial's `file_path` is under `paths.data_dir`: relative paths are resolved at load."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("LABD_PATHS__DATA_DIR", "runs/data")
    monkeypatch.delenv("STATE_DIRECTORY", raising=False)
    paths = load_settings().paths
    assert paths.data_dir == tmp_path.resolve() / "runs" / "data"
    assert paths.state_dir == tmp_path.resolve() / "state"


def test_validate_checks_each_trial_of_a_campaign(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    recipe("calm").save(tmp_path / "calm.json")
    # Built with the motion limits lifted: 0.6 m in 0.5 s is far over a_max.
    cycloidal(0.6, 0.5, name="fast", limits=relaxed(DEFAULT_LIMITS)).save(tmp_path / "fast.json")
    (tmp_path / "c.toml").write_text('name = "c"\n[[trial]]\nrecipe = "fast.json"\n'
                                     '[[trial]]\nrecipe = "calm.json"\n'
                                     '[[trial]]\nrecipe = "missing.json"\n')
    code, out, _ = run(capsys, "validate", str(tmp_path / "c.toml"), "--json")
    assert code == ExitCode.FAILED
    # every trial is checked, each file named: the first bad one does not hide the rest
    fast, calm, missing = json.loads(out)
    assert (fast["trial"], calm["trial"], missing["trial"]) == (0, 1, 2)
    assert not fast["valid"] and fast["file"] == str((tmp_path / "fast.json").resolve())
    assert "a_max" in fast["errors"][0]["msg"]
    assert calm["valid"] and calm["name"] == "calm"
    assert not missing["valid"] and missing["file"] == str((tmp_path / "missing.json").resolve())

    (tmp_path / "c.toml").write_text('name = "c"\n[[trial]]\nrecipe = "calm.json"\n')
    reports = run_json(capsys, "validate", str(tmp_path / "c.toml"))
    assert [(r["trial"], r["valid"]) for r in reports] == [(0, True)]

    (tmp_path / "c.toml").write_text('name = "c\n')
    code, _, err = run(capsys, "validate", str(tmp_path / "c.toml"))
    assert code == ExitCode.USAGE and "c.toml" in err
