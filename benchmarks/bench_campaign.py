"""Benchmark: the demo campaign through the real daemon in simulation.

Per trial, the scheduler's overhead is the trial's wall time beyond what the trial itself asks
for: total − (the reposition move, if the campaign needs one, + settle wait + motion + recording
tail). The baseline is that asked-for time, measured in the same run. Also: the gap between one
trial's end and the next one's start, the stream's period error over the campaign, and frame
drops.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from labd.api.client import Client
from labd.cli.demo import REPO_CAMPAIGN, daemon_environment, submission, wait_for_daemon

FINAL = {"done", "failed", "aborted", "interrupted"}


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

    rows, starts, ends = [], [], []
    for detail in details:
        result, item = detail["results"][-1], detail["item"]
        total = result["finished_at"] - result["started_at"]
        reposition = result["details"].get("reposition_s", 0.0)  # a move the campaign needs
        asked = (reposition + result["details"]["settle"]["waited_s"] + item["duration_s"]
                 + detail["recipe"]["settle_s"])
        rows.append((item["recipe_name"], total, reposition, asked, total - asked,
                     result["stream_jitter_p99_s"], result["details"]["stream"]["max_s"],
                     result["details"]["stream"]["missed_cycles"], result["frame_drops"],
                     result["details"]["frames"], result["details"]["recorder"]["dropped"]))
        starts.append(result["started_at"])
        ends.append(result["finished_at"])

    print(f"{'trial':<22}{'total s':>9}{'reposition s':>14}{'asked s':>9}{'overhead s':>12}"
          f"{'ratio':>8}{'jitter p99 ms':>15}{'max ms':>8}{'missed':>8}{'drops':>7}{'frames':>8}")
    for name, total, reposition, asked, over, p99, worst, missed, drops, frames, _ in rows:
        print(f"{name:<22}{total:>9.3f}{reposition:>14.3f}{asked:>9.3f}{over:>12.3f}"
              f"{over / asked:>8.3f}"
              f"{p99 * 1e3:>15.3f}{worst * 1e3:>8.2f}{missed:>8}{drops:>7}{frames:>8}")
    overheads = np.array([r[4] for r in rows])
    gaps = np.array(starts[1:]) - np.array(ends[:-1])
    print(f"scheduler overhead per trial: mean {overheads.mean():.3f} s, max {overheads.max():.3f}"
          f" s (target < 0.5 s); between trials: mean {gaps.mean():.3f} s, max {gaps.max():.3f} s")
    print(f"stream over the campaign: worst p99 {max(r[5] for r in rows) * 1e3:.3f} ms, "
          f"missed cycles {sum(r[7] for r in rows)}; frame drops {sum(r[8] for r in rows)} of "
          f"{sum(r[9] + r[8] for r in rows)} (camera); messages the recorder dropped "
          f"{sum(r[10] for r in rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
