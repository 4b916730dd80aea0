"""Benchmark: does the Foxglove live view slow the stream or the recorder?

The demo campaign through the real daemon in simulation, with the live view off (the baseline)
and on with a Foxglove-protocol client subscribed to every topic (the worst case: all of the
250 Hz setpoints, feedback and predictions are serialised and sent, not only η and frames).
Runs alternate off, on, off, on so a change in the machine's load hits both alike; a trial a
stall of the VM faults pauses the run, which is resumed (up to 3 times). Per run:
the stream's p99 period error (median and worst over the trials), missed cycles, messages the
recorder dropped, camera frame drops, and what the client received.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
from websockets.exceptions import ConnectionClosed

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from labd.api.client import Client
from labd.cli.demo import REPO_CAMPAIGN, daemon_environment, submission, wait_for_daemon
from labd.recorder import topics
from tests.foxglove_client import FoxgloveClient

FINAL = {"done", "failed", "aborted", "interrupted"}
PORT = 18766
RUNS = ("off", "on", "off", "on")
SETTLE_S = 3.0
MAX_RESUMES = 3


class Run(NamedTuple):
    live: str
    trials: int
    p99_median_s: float
    p99_worst_s: float
    missed: int
    recorder_dropped: int
    frame_drops: int
    received: int


def run_campaign(live: bool) -> Run:
    folder = Path(tempfile.mkdtemp(prefix="labd-bench-live-"))
    env = daemon_environment(folder)
    if live:
        env.update(LABD_LIVE__ENABLED="true", LABD_LIVE__PORT=str(PORT))
    with (folder / "daemon.log").open("wb") as log:
        process = subprocess.Popen([sys.executable, "-m", "labd", "run"], env=env,
                                   stdout=log, stderr=subprocess.STDOUT)
    received = [0]
    stop = threading.Event()
    try:
        with Client(env["LABD_API__ENDPOINT"], timeout_s=5.0) as labd:
            wait_for_daemon(labd, process, 90.0)
            if live:
                threading.Thread(target=_watch, args=(received, stop), daemon=True).start()
            time.sleep(SETTLE_S)  # both ways alike: the daemon settles, the client subscribes
            ids = labd.add(**submission(REPO_CAMPAIGN))["item_ids"]
            labd.call("queue.start")
            deadline = time.monotonic() + 600
            resumes = 0
            while time.monotonic() < deadline:
                states = [labd.call("queue.get", {"id": i})["item"]["state"] for i in ids]
                if set(states) <= FINAL:
                    break
                if labd.call("status")["run"]["state"] == "paused":
                    if resumes == MAX_RESUMES:
                        break
                    resumes += 1  # a stall of the loaded VM faulted a trial: go on
                    labd.call("run.resume")
                time.sleep(0.5)
            details = [labd.call("queue.get", {"id": i}) for i in ids]
    finally:
        stop.set()
        process.send_signal(signal.SIGTERM)
        process.wait(60)
    results = [d["results"][-1] for d in details if d["results"]]
    ran = [r for r in results if r.get("stream_jitter_p99_s") is not None]
    p99 = np.array([r["stream_jitter_p99_s"] for r in ran]) if ran else np.array([np.nan])
    return Run(live="on" if live else "off", trials=len(ran),
               p99_median_s=float(np.median(p99)), p99_worst_s=float(np.max(p99)),
               missed=sum(r["details"].get("stream", {}).get("missed_cycles", 0) for r in ran),
               recorder_dropped=sum(r["details"].get("recorder", {}).get("dropped", 0)
                                    for r in ran),
               frame_drops=sum(r.get("frame_drops") or 0 for r in ran), received=received[0])


def _watch(received: list[int], stop: threading.Event) -> None:
    with FoxgloveClient(f"ws://127.0.0.1:{PORT}") as client:
        client.subscribe(*topics.ALL_TOPICS)
        while not stop.is_set():
            try:
                client.receive_for(0.5)
            except ConnectionClosed:  # the daemon stopped first
                return
            finally:
                received[0] += len(client.messages)
                client.messages.clear()


def main() -> int:
    runs = [run_campaign(live == "on") for live in RUNS]
    print(f"{'live':<6}{'trials':>7}{'p99 median ms':>15}{'p99 worst ms':>14}{'missed':>8}"
          f"{'rec. dropped':>14}{'frame drops':>13}{'received':>10}")
    for r in runs:
        print(f"{r.live:<6}{r.trials:>7}{r.p99_median_s * 1e3:>15.3f}{r.p99_worst_s * 1e3:>14.3f}"
              f"{r.missed:>8}{r.recorder_dropped:>14}{r.frame_drops:>13}{r.received:>10}")
    off = [r for r in runs if r.live == "off" and r.trials]
    on = [r for r in runs if r.live == "on" and r.trials]
    if off and on:
        ratio = (np.median([r.p99_median_s for r in on])
                 / np.median([r.p99_median_s for r in off]))
        print(f"stream p99 (median over trials), live on / off: {ratio:.2f}; recorder drops "
              f"on {sum(r.recorder_dropped for r in on)}, off "
              f"{sum(r.recorder_dropped for r in off)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
