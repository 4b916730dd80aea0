"""Benchmark: the demo campaign through the real daemon in simulation.

Per trial, the scheduler's overhead is the trial's wall time beyond what the trial itself asks
for: total − (the reposition move, if the campaign needs one, + settle wait + motion + recording
tail). The baseline is that asked-for time, measured in the same run. Also: the gap between one
trial's end and the next one's start, the stream's period error over the campaign, and frame
drops.
"""

from __future__ import annotations

import itertools
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from labd.api.client import Client
from labd.cli.demo import REPO_CAMPAIGN, daemon_environment, submission, wait_for_daemon

FINAL = {"done", "failed", "aborted", "interrupted"}


class TrialRow(NamedTuple):
    """One trial's figures (times in s, wall clock)."""

    name: str
    started: float
    finished: float
    reposition_s: float
    asked_s: float
    p99_s: float
    max_s: float
    missed: int
    drops: int
    frames: int
    recorder_dropped: int

    @property
    def total_s(self) -> float:
        return self.finished - self.started

    @property
    def overhead_s(self) -> float:
        return self.total_s - self.asked_s


def main() -> int:
    folder = Path(tempfile.mkdtemp(prefix="labd-bench-"))
    env = daemon_environment(folder)
    with (folder / "daemon.log").open("wb") as log:
        process = subprocess.Popen([sys.executable, "-m", "labd", "run"], env=env,
                                   stdout=log, stderr=subprocess.STDOUT)
    try:
        with Client(env["LABD_API__ENDPOINT"], timeout_s=5.0) as labd:
            wait_for_daemon(labd, process, 60.0)
            ids = labd.add(**submission(REPO_CAMPAIGN))["item_ids"]
            labd.call("queue.start")
            deadline = time.monotonic() + 600
            while time.monotonic() < deadline:
                states = [labd.call("queue.get", {"id": i})["item"]["state"] for i in ids]
                if set(states) <= FINAL:
                    break
                time.sleep(0.5)
            details = [labd.call("queue.get", {"id": i, "include_recipe": True}) for i in ids]
    finally:
        process.send_signal(signal.SIGTERM)
        process.wait(60)

    rows: list[TrialRow] = []
    for detail in details:
        result, item = detail["results"][-1], detail["item"]
        extra = result["details"]
        reposition = extra.get("reposition_s", 0.0)  # a move the campaign needs
        asked = (reposition + extra["settle"]["waited_s"] + item["duration_s"]
                 + detail["recipe"]["settle_s"])
        rows.append(TrialRow(
            name=item["recipe_name"], started=result["started_at"],
            finished=result["finished_at"], reposition_s=reposition, asked_s=asked,
            p99_s=result["stream_jitter_p99_s"], max_s=extra["stream"]["max_s"],
            missed=extra["stream"]["missed_cycles"], drops=result["frame_drops"],
            frames=extra["frames"], recorder_dropped=extra["recorder"]["dropped"]))

    print(f"{'trial':<22}{'total s':>9}{'reposition s':>14}{'asked s':>9}{'overhead s':>12}"
          f"{'ratio':>8}{'jitter p99 ms':>15}{'max ms':>8}{'missed':>8}{'drops':>7}{'frames':>8}")
    for r in rows:
        print(f"{r.name:<22}{r.total_s:>9.3f}{r.reposition_s:>14.3f}{r.asked_s:>9.3f}"
              f"{r.overhead_s:>12.3f}{r.overhead_s / r.asked_s:>8.3f}{r.p99_s * 1e3:>15.3f}"
              f"{r.max_s * 1e3:>8.2f}{r.missed:>8}{r.drops:>7}{r.frames:>8}")
    overheads = np.array([r.overhead_s for r in rows])
    gaps = np.array([b.started - a.finished for a, b in itertools.pairwise(rows)])
    print(f"scheduler overhead per trial: mean {overheads.mean():.3f} s, max {overheads.max():.3f}"
          f" s (target < 0.5 s); between trials: mean {gaps.mean():.3f} s, max {gaps.max():.3f} s")
    print(f"stream over the campaign: worst p99 {max(r.p99_s for r in rows) * 1e3:.3f} ms, "
          f"missed cycles {sum(r.missed for r in rows)}; frame drops {sum(r.drops for r in rows)}"
          f" of {sum(r.frames + r.drops for r in rows)} (camera); messages the recorder dropped "
          f"{sum(r.recorder_dropped for r in rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
