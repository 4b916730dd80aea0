"""`labd watch` and the run-control commands against the real daemon in simulation.

An earlier campaign is finished first, so that a watch counting every item ever queued (the old
bug, "4/10" at the start of a new campaign) would show it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from labd.cli import main as labd
from labd.cli.exits import ExitCode
from tests.daemon_helpers import (
    QUICK_POLICY,
    item_states,
    quick_recipe,
    running,
    wait_for,
)

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
FINAL = ("done", "failed", "aborted", "interrupted")


def test_watch_follows_the_current_campaign_from_its_first_trial(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    with running(tmp_path / "run") as (daemon, client):
        old = client.add(recipe=quick_recipe("old"), name="old", policy=QUICK_POLICY)["item_ids"]
        wait_for(lambda: all(s in FINAL for s in item_states(client, old)), 120,
                 "the old campaign", daemon)
        env = {**os.environ, **daemon.env, "PYTHONPATH": str(ROOT)}
        watch = subprocess.Popen([sys.executable, "-m", "labd", "watch", "--json"], env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert watch.stdout is not None
            first = watch.stdout.readline()  # watching: the old campaign is all it has seen
            assert first, watch.stderr.read() if watch.stderr else ""
            new = client.add(recipes=[quick_recipe("new-a"), quick_recipe("new-b")],
                             name="new", policy=QUICK_POLICY)["item_ids"]
            wait_for(lambda: all(s in FINAL for s in item_states(client, new)), 180,
                     "the new campaign", daemon)
            wait_for(lambda: client.call("status")["run"]["current"] is None, 30,
                     "the run to be idle", daemon)
        finally:
            watch.terminate()
            out, err = watch.communicate(timeout=30)
        lines = [json.loads(line) for line in [first, *out.splitlines()] if line.startswith("{")]
        assert lines, err

        monkeypatch.setenv("LABD_API__ENDPOINT", daemon.endpoint)
        assert labd(["resume"]) == ExitCode.FAILED  # nothing is paused: refused, exit 1
        assert "refused" in capsys.readouterr().err

    during = [line for line in lines if line["campaign"] and line["campaign"].startswith("new")]
    assert during, lines
    # Progress counts the new campaign's two trials only, never the old one.
    assert {line["total"] for line in during} == {2}
    # The first trial is shown as current while it runs, not only after a PUB event.
    assert any(line["current"] and line["current"].startswith("new-a") for line in during)
    assert all(line["remaining_s"] is not None for line in during)
    assert any(line["last_peaks"] for line in during)
