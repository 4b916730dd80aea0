"""Soak: the simulated daemon through a long campaign of short trials, watched for slow leaks.

`labd run` in simulation (emulated controller, twin, synthetic camera, live vision) runs a
campaign of `--trials` short trials (default 200: 50 mm in 0.4 s, 0.1 s of tail, a 0.2-cycle
model settle), back to back. After each trial the daemon process is sampled from /proc: resident
memory (its own and its children's: the RT streaming child), open file descriptors, threads, and
the journal's size on disk (labd.db with its WAL). From the journal's result rows come the
scheduler's overhead per trial: the runner's time beyond the motion, the tail and the settle wait
(IK, opening and closing the file, scoring), and the gap between one trial's end and the next
one's start (recording the result, claiming the next item).

Reported: each quantity at the start and the end (the median of the first and last tenth) and
its trend per 100 trials (Theil-Sen), against the targets: flat memory, no descriptor or thread
leak, overhead no worse at the end than at the start. The recording is in `band` mode and finished
files are deleted as the soak goes, so 200 trials do not fill the disk; the daemon is not
affected by that (it holds no finished file open).

    python benchmarks/bench_soak.py [--trials N]      # default 200, about 4 minutes
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labd.api.client import Client, Subscriber, add_params
from labd.cli.demo import daemon_environment
from plans.campaign import CampaignPolicy, RetryPolicy, SettleRule
from plans.profiles.cams import cycloidal

DISTANCE_M, DURATION_S, TAIL_S = 0.05, 0.4, 0.1
POLICY = CampaignPolicy(alternate=True, settle=SettleRule(mode="model", model_cycles=0.2),
                        retry=RetryPolicy(max_attempts=3, backoff_s=0.0))
FINAL = ("done", "failed", "aborted")


@dataclass
class Sample:
    """One trial's end, as the daemon looked then. Memory in MiB, sizes in bytes, times in s."""

    rss_mib: float
    children_rss_mib: float
    fds: int
    threads: int
    journal_bytes: int


def _proc_rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(c) for c in path.read_text().split()] if path.exists() else []


def sample(pid: int, state_dir: Path) -> Sample:
    journal = sum(p.stat().st_size for p in state_dir.glob("labd.db*"))
    return Sample(rss_mib=_proc_rss_mib(pid),
                  children_rss_mib=sum(_proc_rss_mib(c) for c in _children(pid)),
                  fds=len(os.listdir(f"/proc/{pid}/fd")),
                  threads=len(os.listdir(f"/proc/{pid}/task")), journal_bytes=journal)


def overheads(client: Client, item_ids: list[int]) -> list[tuple[float | None, float | None]]:
    """Per trial: the runner's time beyond motion, tail and settle wait; and the gap from the
    previous trial's end to this one's start (s)."""
    out: list[tuple[float | None, float | None]] = []
    previous_end: float | None = None
    for item_id in item_ids:
        results = client.call("queue.get", {"id": item_id})["results"]
        if not results:
            out.append((None, None))
            continue
        row = results[-1]
        details = row["details"]
        settle = details.get("settle", {}).get("waited_s", 0.0)
        busy = DURATION_S + TAIL_S + settle + details.get("reposition_s", 0.0)
        runner = row["finished_at"] - row["started_at"] - busy
        gap = None if previous_end is None else row["started_at"] - previous_end
        previous_end = row["finished_at"]
        out.append((runner, gap))
    return out


def phase_medians(client: Client, item_ids: list[int]) -> dict[str, float]:
    """The median wall time (s) of each phase of the runner (`details.phases_s`), with the motion
    and the tail as their excess over what the recipe asks (the stream's start and stop, the
    arm's lag) and the settle phase as its excess over the settle wait (IK that outlasted it)."""
    phases: dict[str, list[float]] = {}
    for item_id in item_ids:
        results = client.call("queue.get", {"id": item_id})["results"]
        if not results or results[-1]["status"] != "done":
            continue
        details = results[-1]["details"]
        laps = dict(details.get("phases_s", {}))
        laps["motion"] = laps.get("motion", 0.0) - DURATION_S
        laps["tail"] = laps.get("tail", 0.0) - TAIL_S
        laps["settle"] = laps.get("settle", 0.0) - details.get("settle", {}).get("waited_s", 0.0)
        for name, value in laps.items():
            phases.setdefault(name, []).append(value)
    return {name: statistics.median(values) for name, values in phases.items()}


def trend(values: list[float]) -> tuple[float, float, float]:
    """(median of the first tenth, median of the last tenth, slope per 100 trials). The slope
    is Theil-Sen's (the median of the pairwise slopes): a trial that waited on a fault pause
    does not tilt it, a steady leak does."""
    tenth = max(len(values) // 10, 1)
    y = np.asarray(values, dtype=float)
    i, j = np.triu_indices(y.size, k=1)
    slope = float(np.median((y[j] - y[i]) / (j - i))) * 100 if y.size > 1 else 0.0
    return statistics.median(values[:tenth]), statistics.median(values[-tenth:]), slope


@dataclass
class Soak:
    """What a soak saw: a sample per finished trial run, (runner overhead, gap) per item (s),
    the wall time (s), the items' final states, and the reasons of the pauses resumed."""

    samples: list[Sample]
    timings: list[tuple[float | None, float | None]]
    wall_s: float
    statuses: dict[str, int]
    pauses: list[str]
    phases: dict[str, float]


def run(trials: int, folder: Path) -> Soak:
    """Run the soak in `folder`."""
    env = {**daemon_environment(folder), "LABD_LOG__LEVEL": "warning",
           "LABD_RECORDER__IMAGES__MODE": "band", "LABD_RECORDER__MIN_FREE_MIB": "64"}
    data_dir, state_dir = Path(env["LABD_PATHS__DATA_DIR"]), Path(env["LABD_PATHS__STATE_DIR"])
    with (folder / "daemon.log").open("wb") as log:
        daemon = subprocess.Popen([sys.executable, "-m", "labd", "run"], env=env, stdout=log,
                                  stderr=subprocess.STDOUT)
    samples: list[Sample] = []
    pauses: list[str] = []
    try:
        with (Client(env["LABD_API__ENDPOINT"], timeout_s=60.0, connect_timeout_s=2.0) as client,
              Subscriber(env["LABD_API__EVENTS_ENDPOINT"], ["trial.finished"]) as events):
            _wait_for(client, daemon)
            recipes = [cycloidal(DISTANCE_M, DURATION_S, name=f"soak-{k:04d}", settle_s=TAIL_S)
                       for k in range(trials)]
            ids = client.call("queue.add", add_params(recipes=recipes, name="soak",
                                                      policy=POLICY))["item_ids"]
            started, quiet_since = time.monotonic(), time.monotonic()
            while _still_to_run(client):
                if daemon.poll() is not None:
                    raise RuntimeError(f"the daemon exited; see {folder}/daemon.log")
                event = events.receive(timeout_s=2)
                if event is not None:
                    quiet_since = time.monotonic()
                    samples.append(sample(daemon.pid, state_dir))
                    for path in data_dir.rglob("*.mcap"):
                        path.unlink()
                    continue
                run_state = client.call("status")["run"]
                if run_state["state"] == "paused":  # a fault on this loaded VM: note it, go on
                    pauses.append(run_state["reason"])
                    client.call("run.resume")
                elif time.monotonic() - quiet_since > 120:
                    raise RuntimeError(f"no trial finished for 120 s; see {folder}/daemon.log")
            wall = time.monotonic() - started
            timings = overheads(client, ids)
            phases = phase_medians(client, ids)
            statuses: dict[str, int] = {}
            listed = client.call("queue.list", {"states": list(FINAL), "limit": 10_000})
            for item in listed["items"]:
                statuses[item["state"]] = statuses.get(item["state"], 0) + 1
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(60)
    return Soak(samples, timings, wall, statuses, pauses, phases)


def _still_to_run(client: Client) -> bool:
    counts = client.call("status")["queue"]
    return bool(counts.get("queued", 0) + counts.get("running", 0))


def _wait_for(client: Client, daemon: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if daemon.poll() is not None:
            raise RuntimeError("the daemon exited at start-up")
        try:
            client.call("status")
            return
        except TimeoutError:
            continue
    raise RuntimeError("the daemon did not answer within 60 s")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=200, help="trials in the campaign")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="labd-soak-") as scratch:
        soak = run(args.trials, Path(scratch))
    samples, wall = soak.samples, soak.wall_s
    print(f"{args.trials} trials in {wall:.0f} s ({wall / args.trials:.2f} s per trial, "
          f"{DURATION_S + TAIL_S:.1f} s of it recorded); outcomes {soak.statuses}; "
          f"{len(samples)} runs; the machine is shared")
    for reason in soak.pauses:
        print(f"  paused and resumed: {reason[:150]}")
    rows = {
        "daemon RSS (MiB)": [s.rss_mib for s in samples],
        "RT child RSS (MiB)": [s.children_rss_mib for s in samples],
        "open fds": [float(s.fds) for s in samples],
        "threads": [float(s.threads) for s in samples],
        "journal (kB)": [s.journal_bytes / 1e3 for s in samples],
        "runner overhead (ms)": [1e3 * r for r, _ in soak.timings if r is not None],
        "gap between trials (ms)": [1e3 * g for _, g in soak.timings if g is not None],
    }
    print(f"  {'quantity':<26}{'start':>10}{'end':>10}{'trend /100 trials':>19}")
    figures = {}
    for name, values in rows.items():
        start, end, slope = trend(values)
        figures[name] = {"start": start, "end": end, "per_100": slope}
        print(f"  {name:<26}{start:10.2f}{end:10.2f}{slope:+19.3f}")
    print("  runner phases, median ms (motion and tail: beyond the recipe's; settle: beyond the "
          "wait; close is in the gap): " + ", ".join(f"{name} {1e3 * value:.1f}"
                                                     for name, value in soak.phases.items()))
    print("\n" + json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
