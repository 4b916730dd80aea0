"""`labd submit`, `labd status`, `labd queue`, `labd watch`: talking to a running daemon."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from labd.api.client import Client, RemoteError, Subscriber
from labd.api.curve import load_client_keys
from labd.config import load_settings
from plans.campaign import load_campaign
from plans.recipe import Recipe


def register(commands: argparse._SubParsersAction) -> None:
    submit = commands.add_parser("submit", help="queue a recipe, a folder of recipes or a campaign")
    submit.add_argument("path", type=Path, help="recipe .json, folder of them, or campaign .toml")
    submit.add_argument("--start", action="store_true", help="also start the queue")
    submit.set_defaults(handler=submit_command)

    status = commands.add_parser("status", help="print the daemon's run state")
    status.set_defaults(handler=status_command)

    queue = commands.add_parser("queue", help="list the queue")
    queue.add_argument("--all", action="store_true", help="include finished items")
    queue.set_defaults(handler=queue_command)

    watch = commands.add_parser("watch", help="live campaign progress")
    watch.add_argument("--until-idle", action="store_true",
                       help="exit when the queue is empty and nothing runs")
    watch.set_defaults(handler=watch_command)


CONNECT_TIMEOUT_S = 5.0
"""How long a command waits for the daemon to be there at all (a reply may take longer)."""


def _client(args: argparse.Namespace, timeout_s: float = 30.0) -> Client:
    api = load_settings(args.config).api
    return Client(api.endpoint, timeout_s=timeout_s, connect_timeout_s=CONNECT_TIMEOUT_S,
                  keys=load_client_keys(api.curve_client))


def submission(path: Path) -> dict[str, Any]:
    """`queue.add` params for a recipe file, a folder of recipe files, or a campaign TOML."""
    if path.suffix == ".toml":
        return {"campaign": load_campaign(path)}
    if path.is_dir():
        files = sorted(path.glob("*.json"))
        if not files:
            raise ValueError(f"{path} holds no recipe .json files")
        return {"recipes": [Recipe.load(f) for f in files], "name": path.name}
    return {"recipe": Recipe.load(path)}


def submit_command(args: argparse.Namespace) -> int:
    with _client(args) as labd:
        try:
            added = labd.add(**submission(args.path))
            if args.start:
                labd.call("queue.start")
        except RemoteError as exc:
            print(f"labd: refused: {exc}", file=sys.stderr)
            return 1
    print(json.dumps(added))
    return 0


def status_command(args: argparse.Namespace) -> int:
    with _client(args) as labd:
        print(json.dumps(labd.call("status"), indent=2))
    return 0


def queue_command(args: argparse.Namespace) -> int:
    with _client(args) as labd:
        everything = ["queued", "running", "done", "failed", "aborted", "interrupted"]
        items = labd.call("queue.list", {"states": everything} if args.all else {})["items"]
    for item in items:
        print(f"{item['id']:>5}  {item['state']:<11} {item['campaign']:<16} "
              f"{item['recipe_name']:<28} {item['duration_s']:6.2f} s  attempts {item['attempts']}")
    return 0


def progress_bar(fraction: float, width: int = 30) -> str:
    filled = round(max(0.0, min(1.0, fraction)) * width)
    return "[" + "#" * filled + "-" * (width - filled) + "]"


def watch_command(args: argparse.Namespace) -> int:
    settings = load_settings(args.config)
    keys = load_client_keys(settings.api.curve_client)
    with Client(settings.api.endpoint, keys=keys) as labd, \
            Subscriber(settings.api.events_endpoint, topics=["state", "trial."],
                       keys=keys) as events:
        last_line = ""
        done = total = 0
        current = "-"
        last_peak = ""
        while True:
            reply = labd.call("status")
            status, counts = reply["run"], reply["queue"]
            done = sum(counts.get(k, 0) for k in ("done", "failed", "aborted", "interrupted"))
            total = done + counts.get("queued", 0) + counts.get("running", 0)
            event = events.receive(timeout_s=0.5)
            if event is not None:
                body = event.body
                if event.topic == "trial.started":
                    current = f"{body['recipe']} (item {body['item_id']})"
                elif event.topic == "trial.finished":
                    measured, predicted = body.get("peak_eta_measured_m"), body.get(
                        "peak_eta_predicted_m")
                    if measured is not None and predicted is not None:
                        last_peak = (f" last peak η {measured * 1e3:.2f} mm measured /"
                                     f" {predicted * 1e3:.2f} mm predicted")
            line = (f"{progress_bar(done / total if total else 1.0)} {done}/{total} "
                    f"{status['state']:<8} now: {current}{last_peak}")
            if line != last_line:
                print("\r" + line.ljust(len(last_line)), end="", flush=True)
                last_line = line
            if args.until_idle and status["current"] is None and counts.get("queued", 0) == 0:
                print()
                return 0
            time.sleep(0.1)
