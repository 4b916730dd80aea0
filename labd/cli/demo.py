"""`labd demo`: a short simulated campaign, end to end, through the real daemon and sockets.

It starts `labd run` in simulation as a child process (emulated controller, synthetic camera,
live vision) with its state, data and sockets in one folder, submits the demo campaign over
ZeroMQ, follows it, prints one summary row per trial, stops the daemon with SIGTERM, and writes
the campaign's HTML report (`<dir>/report.html`), printing its path.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from labd.api.client import Client, RemoteError
from labd.cli.client import progress_bar, submission
from labd.journal import DB_NAME, Journal

REPO_CAMPAIGN = Path(__file__).resolve().parents[2] / "recipes" / "campaigns" / "demo.toml"
FINAL_STATES = ("done", "failed", "aborted", "interrupted")
DEMO_MARKER = ".labd-demo"
"""The file that says a folder was made by `labd demo`, which may empty it again."""


def register(commands: argparse._SubParsersAction) -> None:
    demo = commands.add_parser("demo", help="run a short simulated campaign end to end")
    demo.add_argument("--campaign", type=Path, default=REPO_CAMPAIGN, help="campaign TOML")
    demo.add_argument("--dir", type=Path, default=Path("demo-run"),
                      help="folder for the journal, the MCAP files and the log; a folder an "
                           "earlier demo made is emptied first, any other must be empty")
    demo.add_argument("--force", action="store_true",
                      help="empty --dir even if the demo did not make it")
    demo.add_argument("--timeout", type=float, default=600.0, help="give up after this long (s)")
    demo.set_defaults(handler=demo_command)


def daemon_environment(folder: Path) -> dict[str, str]:
    """The child daemon's environment: simulation, everything inside `folder`."""
    folder = folder.resolve()
    return {**os.environ,
            "LABD_PATHS__STATE_DIR": str(folder / "state"),
            "LABD_PATHS__DATA_DIR": str(folder / "data"),
            "LABD_API__ENDPOINT": f"ipc://{folder / 'api.sock'}",
            "LABD_API__EVENTS_ENDPOINT": f"ipc://{folder / 'events.sock'}",
            "LABD_ROBOT__DRIVER": "emulator",
            "LABD_CAMERA__DRIVER": "synthetic",
            # the demo writes the report itself, once the daemon is stopped (one at a time on
            # a 2-core machine), and prints where it is
            "LABD_REPORT__ON_CAMPAIGN_END": "false"}


def wait_for_daemon(client: Client, process: subprocess.Popen[bytes], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"the daemon exited with code {process.returncode} at start-up")
        try:
            client.call("status")
            return
        except TimeoutError:
            continue
    raise TimeoutError(f"the daemon did not answer within {timeout_s} s")


def summary_rows(client: Client, item_ids: list[int]) -> list[dict[str, Any]]:
    rows = []
    for item_id in item_ids:
        detail = client.call("queue.get", {"id": item_id})
        result = detail["results"][-1] if detail["results"] else {}
        rows.append({"item": detail["item"], "result": result})
    return rows


def _mm(value: float | None) -> str:
    return "   -  " if value is None else f"{value * 1e3:6.2f}"


def print_summary(rows: list[dict[str, Any]]) -> None:
    print(f"\n{'trial':<26}{'status':<9}{'dur s':>6}{'η meas':>8}{'η pred':>8}"
          f"{'MAE':>7}{'RMSE':>7}{'P2P %':>7}{'frames':>7}{'drops':>6}{'jit p99':>9}"
          f"{'delay':>7}  file")
    print(f"{'':<26}{'':<9}{'':>6}{'mm':>8}{'mm':>8}{'mm':>7}{'mm':>7}{'':>7}{'':>7}{'':>6}"
          f"{'ms':>9}{'ms':>7}")
    for row in rows:
        item, result = row["item"], row["result"]
        metrics = result.get("metrics") or {}
        details = result.get("details") or {}
        p2p = metrics.get("p2p_ratio")
        jitter = result.get("stream_jitter_p99_s")
        delay = (details.get("actuation") or {}).get("delay_s")
        path = result.get("file_path") or "-"
        print(f"{item['recipe_name'][:25]:<26}{result.get('status', item['state']):<9}"
              f"{item['duration_s']:>6.2f}{_mm(result.get('peak_eta_measured_m')):>8}"
              f"{_mm(result.get('peak_eta_predicted_m')):>8}{_mm(metrics.get('mae')):>7}"
              f"{_mm(metrics.get('rmse')):>7}{'' if p2p is None else f'{p2p:.1f}':>7}"
              f"{details.get('frames', 0):>7}{result.get('frame_drops') or 0:>6}"
              f"{'' if jitter is None else f'{jitter * 1e3:.3f}':>9}"
              f"{'' if delay is None else f'{delay * 1e3:.1f}':>7}  {Path(path).name}")


def prepare_folder(folder: Path, *, force: bool) -> None:
    """Make `folder` an empty demo folder. Only a folder holding the demo's marker (or an
    empty one) is emptied, unless `force`: `--dir` pointed at someone's files must not wipe them.
    Raises ValueError, saying what to do, for a folder that is neither."""
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"--dir {folder} is a file, not a folder")
    if folder.is_dir() and any(folder.iterdir()):
        if not (force or (folder / DEMO_MARKER).is_file()):
            raise ValueError(f"--dir {folder} is not empty and was not made by labd demo (no "
                             f"{DEMO_MARKER} in it); choose another folder, or pass --force to "
                             "delete what is in it")
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / DEMO_MARKER).write_text("made by `labd demo`; the next demo run empties this "
                                      "folder\n")


def demo_command(args: argparse.Namespace) -> int:
    folder: Path = args.dir
    prepare_folder(folder, force=args.force)
    env = daemon_environment(folder)
    params = submission(args.campaign)
    log_path = folder / "daemon.log"
    print(f"labd demo: starting the simulated station (log: {log_path})")
    with log_path.open("wb") as log:
        process = subprocess.Popen([sys.executable, "-m", "labd", "run"], env=env,
                                   stdout=log, stderr=subprocess.STDOUT)
    try:
        with Client(env["LABD_API__ENDPOINT"], timeout_s=2.0) as labd:
            wait_for_daemon(labd, process, 60.0)
            added = labd.add(**params)
            labd.call("queue.start")
            ids = added["item_ids"]
            campaign_id = added["campaign_id"]
            print(f"labd demo: campaign {args.campaign.name} queued, {len(ids)} trials")
            finished = _follow(labd, ids, process, args.timeout)
            print_summary(summary_rows(labd, ids))
    except RemoteError as exc:
        print(f"labd demo: the daemon refused: {exc}", file=sys.stderr)
        return 1
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(30)
            except subprocess.TimeoutExpired:
                process.kill()
    print(f"\nMCAP files: {folder / 'data'} (open them in Foxglove); journal: "
          f"{folder / 'state' / 'labd.db'}")
    print(f"report: {write_demo_report(folder, campaign_id)}")
    return 0 if finished else 1


def write_demo_report(folder: Path, campaign_id: int) -> Path:
    """The campaign's report at `<folder>/report.html` (drawn here: matplotlib is imported only
    now, so the demo starts as fast as any command)."""
    from labd.report.campaign import from_journal
    from labd.report.writer import write_report

    with Journal(folder / "state" / DB_NAME, read_only=True) as journal:
        campaigns = from_journal(journal, [campaign_id])
    return write_report(campaigns, folder / "report.html", title="labd demo campaign")


def _follow(labd: Client, ids: list[int], process: subprocess.Popen[bytes],
            timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    last = ""
    while time.monotonic() < deadline:
        if process.poll() is not None:
            print(f"\nlabd demo: the daemon exited with code {process.returncode}")
            return False
        items = [labd.call("queue.get", {"id": i})["item"] for i in ids]
        done = sum(item["state"] in FINAL_STATES for item in items)
        status = labd.call("status")["run"]
        current = (status.get("current") or {}).get("recipe", "-")
        line = f"{progress_bar(done / len(ids))} {done}/{len(ids)} {status['state']:<8} {current}"
        if line != last:
            print("\r" + line.ljust(len(last)), end="", flush=True)
            last = line
        if done == len(ids):
            print()
            return True
        if status["state"] == "paused":
            print(f"\nlabd demo: the run paused: {status['reason']}")
            return False
        time.sleep(0.25)
    print(f"\nlabd demo: not finished after {timeout_s} s")
    return False
