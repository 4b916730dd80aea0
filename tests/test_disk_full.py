"""A full data disk, for real: the daemon's data folder on a small tmpfs (issue 12).

Short of space for the next trial, the run pauses with the reason "disk" before anything moves. A
trial that fills the disk while it records fails; the daemon stays up, the campaign pauses, the
journal is consistent, and the `.part` is kept and recovered at the next start. These tests mount
a tmpfs, so they need root (or CAP_SYS_ADMIN); without it they are skipped, saying so.
"""

from __future__ import annotations

import errno
import sqlite3
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from labd.api.client import Client
from plans.campaign import CampaignPolicy, RetryPolicy
from tests.daemon_helpers import QUICK_POLICY, Daemon, quick_recipe, wait_for

pytestmark = pytest.mark.slow

TMPFS_MIB = 160
MiB = 1024 * 1024


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    mount = tmp_path / "data"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={TMPFS_MIB}m", "tmpfs",
                           str(mount)], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def fill(folder: Path, mib: int | None = None) -> Path:
    """Write a filler file of `mib` MiB, or until the disk is full (None)."""
    filler = folder / "filler.bin"
    block = b"\0" * MiB
    with filler.open("ab") as f:
        written = 0
        while mib is None or written < mib:
            try:
                f.write(block)
                f.flush()
            except OSError as exc:
                assert exc.errno == errno.ENOSPC
                break
            written += 1
    return filler


def run_state(client: Client) -> dict[str, Any]:
    return client.call("status")["run"]


def test_a_full_disk_pauses_the_run_and_never_stops_the_daemon(
        tmp_path: Path, small_disk: Path) -> None:
    # 1.5 s of motion + 0.4 s tail at 640×400×180 fps: the estimate is ~105 MiB.
    recipe = quick_recipe("big", distance=0.2, duration=1.5, settle_s=0.4)
    policy = CampaignPolicy(alternate=True, settle=QUICK_POLICY.settle,
                            retry=RetryPolicy(max_attempts=2, backoff_s=0))
    daemon = Daemon(tmp_path / "run", LABD_PATHS__DATA_DIR=str(small_disk),
                    LABD_RECORDER__MIN_FREE_MIB="0")
    client = daemon.start()
    try:
        # Short before the trial: paused with the reason "disk", nothing claimed or moved.
        filler = fill(small_disk, 80)
        item = client.add(recipe=recipe, name="disk", policy=policy)["item_ids"][0]
        wait_for(lambda: run_state(client)["state"] == "paused", 60, "the disk pause", daemon)
        reason = run_state(client)["reason"]
        assert reason.startswith("disk:") and "MiB free" in reason and "big" in reason
        detail = client.call("queue.get", {"id": item})
        assert detail["item"]["state"] == "queued" and detail["results"] == []
        assert detail["campaign"]["state"] == "paused"
        released = client.call("history.list", {"item_id": item})["entries"]
        assert any(e["event"] == "trial.released" for e in released)

        # Room again; the disk fills while the trial records: the trial fails, the run pauses.
        filler.unlink()
        client.call("run.resume")
        wait_for(lambda: list((small_disk / "disk").glob("*.mcap.part")), 60,
                 "the trial's recording", daemon)
        fill(small_disk)
        wait_for(lambda: client.call("queue.get", {"id": item})["results"], 60,
                 "the failed trial's result", daemon)
        assert daemon.process is not None and daemon.process.poll() is None, daemon.log_tail()
        result = client.call("queue.get", {"id": item})["results"][0]
        assert result["status"] == "failed" and "disk is full" in result["error"]
        kept = Path(result["file_path"])
        assert kept.name.endswith(".mcap.part") and kept.exists()  # no room to recover it now
        status = run_state(client)
        assert status["state"] == "paused" and status["reason"].startswith("disk:")
        assert client.call("queue.get", {"id": item})["item"]["state"] == "queued"  # retry left

        # Space freed: the retry runs and completes.
        (small_disk / "filler.bin").unlink()
        client.call("run.resume")
        wait_for(lambda: client.call("queue.get", {"id": item})["item"]["state"] == "done", 90,
                 "the retried trial", daemon)
        assert daemon.stop() == 0
    finally:
        client.close()
        daemon.stop()
    with sqlite3.connect(tmp_path / "run" / "state" / "labd.db") as db:
        assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)
        attempts = db.execute("SELECT status FROM results WHERE item_id = ? ORDER BY id",
                              (item,)).fetchall()
    assert attempts == [("failed",), ("done",)]  # the released claim left no row

    # The next start recovers the kept .part and points the failed result at the copy.
    client = daemon.start()
    try:
        first = client.call("queue.get", {"id": item})["results"][0]
        recovered = Path(first["file_path"])
        assert recovered.name.endswith(".recovered.mcap") and not kept.exists()
        with recovered.open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics.message_count > 0
    finally:
        client.close()
        daemon.stop()
