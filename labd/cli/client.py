"""`labd submit|status|queue|history|pause|resume|abort`: the API's methods from a shell.

Every command prints a short human answer, or with `--json` the method's result as the API
returns it (one JSON document), for scripts. A refusal by the daemon (exit 1), a daemon that
does not answer (exit 3) and bad input (exit 2) are told apart by the exit code
(`labd.cli.exits`); `labd.cli.main` turns the exceptions raised here into those.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from labd.api.client import Client
from labd.api.curve import load_client_keys
from labd.cli.exits import EPILOG
from labd.config import load_settings
from plans.campaign import load_campaign
from plans.recipe import Recipe

ALL_ITEM_STATES = ["queued", "running", "done", "failed", "aborted", "interrupted", "removed"]

CONNECT_TIMEOUT_S = 1.0
"""How long a command waits for a connection to the daemon. A daemon on this machine connects in
milliseconds, and a refused connection fails at once (`fail_if_refused`); this bounds the wait
for a host that does not answer at all. A reply may take longer (`timeout_s`)."""


def register(commands: argparse._SubParsersAction) -> None:
    submit = _command(commands, "submit", "queue a recipe, a folder of recipes or a campaign")
    submit.add_argument("path", type=Path, help="recipe .json, folder of them, or campaign .toml")
    submit.add_argument("--start", action="store_true", help="also start the queue")
    submit.set_defaults(handler=submit_command)

    status = _command(commands, "status", "the daemon's run state, queue and campaigns")
    status.set_defaults(handler=status_command)

    queue = _command(commands, "queue", "list the queue, or change it (remove, move, clear)")
    queue.add_argument("--all", action="store_true", help="include finished items")
    queue.set_defaults(handler=queue_list_command)
    actions = queue.add_subparsers(dest="queue_command", metavar="ACTION")
    listing = _command(actions, "list", "list the queue (the default action)")
    listing.add_argument("--all", action="store_true", help="include finished items")
    listing.set_defaults(handler=queue_list_command)
    remove = _command(actions, "remove", "take queued items out of the queue")
    remove.add_argument("ids", type=int, nargs="+", metavar="ID", help="queue item id")
    remove.set_defaults(handler=queue_remove_command)
    move = _command(actions, "move", "put a queued item at a position (0 = next)")
    move.add_argument("id", type=int, metavar="ID", help="queue item id")
    move.add_argument("position", type=int, metavar="POSITION",
                      help="0-based place among the queued items; past the end = last")
    move.set_defaults(handler=queue_move_command)
    clear = _command(actions, "clear", "remove every queued item (of one campaign)")
    clear.add_argument("--campaign", type=int, metavar="ID", help="only this campaign's items")
    clear.set_defaults(handler=queue_clear_command)

    history = _command(commands, "history", "what the daemon did, newest first")
    history.add_argument("--limit", type=int, default=20, help="entries to show (default 20)")
    history.add_argument("--before", type=int, metavar="ID", help="entries older than this id")
    history.add_argument("--campaign", type=int, metavar="ID", help="only this campaign")
    history.add_argument("--item", type=int, metavar="ID", help="only this queue item")
    history.set_defaults(handler=history_command)

    pause = _command(commands, "pause", "pause after the current trial (--now: stop it now)")
    pause.add_argument("--now", action="store_true",
                       help="stop the current trial at once (controlled stop; it is requeued)")
    pause.set_defaults(handler=pause_command)
    _command(commands, "resume", "resume a paused run").set_defaults(handler=resume_command)
    _command(commands, "abort", "stop the current trial now; it is recorded as aborted"
             ).set_defaults(handler=abort_command)


def _command(commands: argparse._SubParsersAction, name: str,
             help_text: str) -> argparse.ArgumentParser:
    parser = commands.add_parser(name, help=help_text, description=help_text, epilog=EPILOG)
    parser.add_argument("--json", action="store_true", help="print the API's result as JSON")
    return parser


def connect(args: argparse.Namespace, timeout_s: float = 30.0) -> Client:
    """A client of the daemon the config names, failing fast when nothing listens there."""
    api = load_settings(args.config).api
    return Client(api.endpoint, timeout_s=timeout_s, connect_timeout_s=CONNECT_TIMEOUT_S,
                  keys=load_client_keys(api.curve_client), fail_if_refused=True)


def call(args: argparse.Namespace, method: str, params: dict[str, Any] | None = None) -> Any:
    with connect(args) as labd:
        return labd.call(method, params)


def print_json(value: Any) -> None:
    print(json.dumps(value, indent=2))


def submission(path: Path) -> dict[str, Any]:
    """`queue.add` params for a recipe file, a folder of recipe files, or a campaign TOML."""
    if path.suffix == ".toml":
        return {"campaign": load_campaign(path)}
    if path.is_dir():
        files = sorted(path.glob("*.json"))
        if not files:
            raise ValueError(f"{path.resolve()} holds no recipe .json files")
        return {"recipes": [Recipe.load(f) for f in files], "name": path.name}
    return {"recipe": Recipe.load(path)}


def submit_command(args: argparse.Namespace) -> int:
    params = submission(args.path)
    with connect(args) as labd:
        added = labd.add(**params)
        if args.start:
            labd.call("queue.start")
    if args.json:
        print_json(added)
    else:
        ids = added["item_ids"]
        print(f"queued {len(ids)} trial{'s' * (len(ids) != 1)} (items {ids[0]}–{ids[-1]}) in"
              f" campaign {added['campaign_id']}" + ("; the queue is started" * args.start))
    return 0


# -- status --------------------------------------------------------------------------------------

def run_line(run: dict[str, Any]) -> str:
    """One line for the run state: "running: trap-1200ms (item 4, attempt 1)"."""
    line = run["state"]
    if run.get("reason"):
        line += f" ({run['reason']})"
    current = run.get("current")
    if current:
        line += (f": {current['recipe']} (item {current['item_id']}, campaign"
                 f" {current['campaign']}, attempt {current['attempt']})")
    return line


def status_command(args: argparse.Namespace) -> int:
    reply = call(args, "status")
    if args.json:
        print_json(reply)
        return 0
    print(f"run:    {run_line(reply['run'])}")
    if last := reply["run"].get("last"):
        print(f"last:   {last_line(last)}")
    counts = reply["queue"]
    print("queue:  " + (", ".join(f"{n} {state}" for state, n in counts.items() if n)
                        or "empty"))
    for campaign in reply["campaigns"]:
        c = campaign["counts"]
        finished = sum(c.get(s, 0) for s in ("done", "failed", "aborted", "interrupted"))
        total = finished + c.get("queued", 0) + c.get("running", 0)
        print(f"campaign {campaign['id']} {campaign['name']}: {campaign['state']},"
              f" {finished}/{total} trials finished")
    return 0


def last_line(result: dict[str, Any]) -> str:
    """The last trial's outcome: "done, peak η 13.06 mm measured / 17.92 mm predicted"."""
    line = result["status"]
    measured, predicted = result.get("peak_eta_measured_m"), result.get("peak_eta_predicted_m")
    if measured is not None and predicted is not None:
        line += f", peak η {measured * 1e3:.2f} mm measured / {predicted * 1e3:.2f} mm predicted"
    if result.get("error"):
        line += f": {result['error']}"
    return line


# -- queue ---------------------------------------------------------------------------------------

def item_line(item: dict[str, Any]) -> str:
    return (f"{item['id']:>5}  {item['state']:<11} {item['campaign']:<16} "
            f"{item['recipe_name']:<28} {item['duration_s']:6.2f} s  attempts {item['attempts']}")


def queue_list_command(args: argparse.Namespace) -> int:
    params = {"states": ALL_ITEM_STATES} if args.all else {}
    items = call(args, "queue.list", params)["items"]
    if args.json:
        print_json(items)
    elif not items:
        print("no items" if args.all else "the queue is empty (nothing queued or running)")
    else:
        for item in items:
            print(item_line(item))
    return 0


def queue_remove_command(args: argparse.Namespace) -> int:
    removed = []
    with connect(args) as labd:
        for item_id in args.ids:
            removed.append(labd.call("queue.remove", {"id": item_id}))
            if not args.json:
                print(f"removed item {item_id} ({removed[-1]['recipe_name']})")
    if args.json:
        print_json(removed)
    return 0


def queue_move_command(args: argparse.Namespace) -> int:
    item = call(args, "queue.move", {"id": args.id, "position": args.position})
    if args.json:
        print_json(item)
    else:
        print(f"item {item['id']} ({item['recipe_name']}) is now at position {item['position']}")
    return 0


def queue_clear_command(args: argparse.Namespace) -> int:
    params = {} if args.campaign is None else {"campaign_id": args.campaign}
    reply = call(args, "queue.clear", params)
    if args.json:
        print_json(reply)
    else:
        print(f"removed {reply['removed']} queued item{'s' * (reply['removed'] != 1)}")
    return 0


# -- history -------------------------------------------------------------------------------------

def history_command(args: argparse.Namespace) -> int:
    params = {key: value for key, value in (
        ("limit", args.limit), ("before_id", args.before), ("campaign_id", args.campaign),
        ("item_id", args.item)) if value is not None}
    page = call(args, "history.list", params)
    if args.json:
        print_json(page)
        return 0
    if not page["entries"]:
        print("no history" + (" before that id" if args.before is not None else " yet"))
        return 0
    for entry in page["entries"]:
        at = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(entry["at"]))
        print(f"{entry['id']:>6}  {at}  {entry['event']:<18} {entry['message']}")
    if page["next_before_id"] is not None:
        print(f"(older: labd history --before {page['next_before_id']})")
    return 0


# -- run control ---------------------------------------------------------------------------------

def _run_control(args: argparse.Namespace, method: str,
                 params: dict[str, Any] | None = None) -> int:
    run = call(args, method, params)
    if args.json:
        print_json(run)
    else:
        print(run_line(run))
    return 0


def pause_command(args: argparse.Namespace) -> int:
    return _run_control(args, "run.pause", {"immediate": args.now})


def resume_command(args: argparse.Namespace) -> int:
    return _run_control(args, "run.resume")


def abort_command(args: argparse.Namespace) -> int:
    return _run_control(args, "run.abort")


def progress_bar(fraction: float, width: int = 30) -> str:
    filled = round(max(0.0, min(1.0, fraction)) * width)
    return "[" + "#" * filled + "-" * (width - filled) + "]"
