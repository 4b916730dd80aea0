"""`labd watch`: the current campaign's progress, the trial running, the time left, last peaks.

Everything shown comes from polling the API (`status`, `queue.list`, `queue.get`,
`history.list`), not from PUB events, which a subscriber misses while it connects: the trial
that is running when watch starts is shown from its first poll.

The time left is an estimate from the recipes and the campaign's settle rule: each remaining
trial takes its motion, its recorded tail (`settle_s`), and the settle wait before the next one.
With the camera deciding, that wait is how long the model's residual slosh takes to decay below
the threshold, plus `hold_s`, at most `timeout_s`; with the model deciding, `model_cycles`/(ζω₁)
after the motion. Repositioning moves between trials are not counted.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, field
from typing import Any

from labd.api.client import Client
from labd.api.preview import residual_amplitudes
from labd.cli.client import connect, progress_bar
from labd.config import load_settings
from plans.campaign import SettleRule
from plans.models import MSDModel
from plans.recipe import Recipe

FINISHED_STATES = ("done", "failed", "aborted", "interrupted")
LAST_PEAKS = 3
POLL_S = 0.5
REPLY_TIMEOUT_S = 5.0


def register(commands: argparse._SubParsersAction) -> None:
    watch = commands.add_parser("watch", help="live progress of the current campaign")
    watch.add_argument("--until-idle", action="store_true",
                       help="exit when the queue is empty and nothing runs")
    watch.add_argument("--json", action="store_true",
                       help="print one JSON object per change instead of a status line")
    watch.set_defaults(handler=watch_command)


def settle_wait_s(recipe: Recipe, rule: SettleRule, model: MSDModel) -> float:
    """The expected wait (s) after `recipe`'s tail before the liquid counts as settled."""
    decay_rate = float(model.zeta[0] * model.omega[0])  # 1/s, the first mode's envelope
    if rule.mode == "model":
        return max(0.0, model.settle_time(rule.model_cycles) - recipe.settle_s)
    _, _, a = recipe.arrays
    _, state = model.simulate(a, recipe.dt, return_state=True)
    residual = float(residual_amplitudes(model, state).sum())
    below_after = (math.log(residual / rule.threshold_m) / decay_rate
                   if residual > rule.threshold_m else 0.0)
    return min(rule.timeout_s, max(0.0, below_after - recipe.settle_s) + rule.hold_s)


def trial_time_s(recipe: Recipe, rule: SettleRule, model: MSDModel) -> float:
    """Expected wall time (s) of one trial: the motion, its tail and the settle wait."""
    return recipe.duration + recipe.settle_s + settle_wait_s(recipe, rule, model)


def format_duration(seconds: float) -> str:
    seconds = round(seconds)
    if seconds < 60:
        return f"{seconds} s"
    minutes, seconds = divmod(seconds, 60)
    if minutes < 60:
        return f"{minutes} min {seconds:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


@dataclass
class Snapshot:
    """What one line of `labd watch` shows."""

    state: str
    campaign: str | None = None
    finished: int = 0
    total: int = 0
    current: str | None = None
    current_elapsed_s: float | None = None
    remaining_s: float | None = None
    last_peaks: list[dict[str, Any]] = field(default_factory=list)

    def line(self) -> str:
        parts = [f"{progress_bar(self.finished / self.total if self.total else 1.0)}"
                 f" {self.finished}/{self.total}"]
        if self.campaign is not None:
            parts.append(f"campaign {self.campaign}")
        parts.append(self.state)
        if self.current is not None:
            elapsed = ("" if self.current_elapsed_s is None
                       else f", {format_duration(self.current_elapsed_s)} in")
            parts.append(f"now: {self.current}{elapsed}")
        if self.remaining_s is not None:
            parts.append(f"~{format_duration(self.remaining_s)} left")
        if self.last_peaks:
            peaks = ", ".join(_peak_pair(p) for p in self.last_peaks)
            parts.append(f"last η meas/pred mm: {peaks}")
        return "  ".join(parts)


def _peak_pair(peak: dict[str, Any]) -> str:
    def mm(value: float | None) -> str:
        return "-" if value is None else f"{value * 1e3:.1f}"
    return f"{mm(peak['measured_m'])}/{mm(peak['predicted_m'])}"


class CampaignWatch:
    """Builds `Snapshot`s from the API; remembers what does not change (recipes, estimates)."""

    def __init__(self, labd: Client, model: MSDModel) -> None:
        self._labd = labd
        self._model = model
        self._trial_s: dict[int, float] = {}
        self._campaign_of: dict[int, int] = {}
        self._peaks_key: tuple[int, int] | None = None
        self._peaks: list[dict[str, Any]] = []

    def snapshot(self) -> tuple[Snapshot, bool]:
        """The snapshot now, and whether the daemon is idle (nothing queued or running)."""
        status = self._labd.call("status")
        run, campaigns = status["run"], status["campaigns"]
        current = run.get("current")
        idle = current is None and status["queue"].get("queued", 0) == 0
        snap = Snapshot(state=run["state"])
        campaign = self._current_campaign(current, campaigns)
        if campaign is None:
            return snap, idle
        counts = campaign["counts"]
        snap.campaign = f"{campaign['name']} ({campaign['id']})"
        snap.finished = sum(counts.get(s, 0) for s in FINISHED_STATES)
        snap.total = snap.finished + counts.get("queued", 0) + counts.get("running", 0)
        rule = SettleRule.model_validate(campaign["policy"]["settle"])
        remaining = 0.0
        if current is not None:
            snap.current = f"{current['recipe']} (item {current['item_id']})"
            started = self._labd.call("queue.get", {"id": current["item_id"]})["item"][
                "started_at"]
            if started is not None:
                snap.current_elapsed_s = max(0.0, time.time() - started)
                remaining += max(0.0, self._trial_time(current["item_id"], rule)
                                 - snap.current_elapsed_s)
        queued = self._labd.call("queue.list", {"states": ["queued"],
                                                "campaign_id": campaign["id"]})["items"]
        remaining += sum(self._trial_time(item["id"], rule) for item in queued)
        snap.remaining_s = remaining
        snap.last_peaks = self._last_peaks(campaign["id"], snap.finished)
        return snap, idle

    def _current_campaign(self, current: dict[str, Any] | None,
                          campaigns: list[dict[str, Any]]) -> dict[str, Any] | None:
        """The running trial's campaign, else the first one still to run."""
        if current is not None:
            item_id = current["item_id"]
            if item_id not in self._campaign_of:
                detail = self._labd.call("queue.get", {"id": item_id})
                self._campaign_of[item_id] = detail["item"]["campaign_id"]
            for campaign in campaigns:
                if campaign["id"] == self._campaign_of[item_id]:
                    return campaign
        return campaigns[0] if campaigns else None

    def _trial_time(self, item_id: int, rule: SettleRule) -> float:
        if item_id not in self._trial_s:
            detail = self._labd.call("queue.get", {"id": item_id, "include_recipe": True})
            recipe = Recipe.model_validate(detail["recipe"])
            self._trial_s[item_id] = trial_time_s(recipe, rule, self._model)
        return self._trial_s[item_id]

    def _last_peaks(self, campaign_id: int, finished: int) -> list[dict[str, Any]]:
        """Measured and predicted peaks of the campaign's last finished trials (re-read only
        when a trial has finished since)."""
        if self._peaks_key == (campaign_id, finished):
            return self._peaks
        page = self._labd.call("history.list", {"campaign_id": campaign_id, "limit": 50})
        item_ids: list[int] = []
        for entry in page["entries"]:
            if (entry["event"].startswith("trial.") and entry["item_id"] is not None
                    and entry["item_id"] not in item_ids):
                item_ids.append(entry["item_id"])
        peaks = []
        for item_id in item_ids[:LAST_PEAKS]:
            results = self._labd.call("queue.get", {"id": item_id})["results"]
            if results:
                last = results[-1]
                peaks.append({"item_id": item_id, "status": last["status"],
                              "measured_m": last["peak_eta_measured_m"],
                              "predicted_m": last["peak_eta_predicted_m"]})
        self._peaks_key, self._peaks = (campaign_id, finished), peaks[::-1]
        return self._peaks


def watch_command(args: argparse.Namespace) -> int:
    model = load_settings(args.config).msd_model()
    # A status reply takes milliseconds: a daemon silent for seconds has gone away.
    with connect(args, timeout_s=REPLY_TIMEOUT_S) as labd:
        watch = CampaignWatch(labd, model)
        last_line = ""
        while True:
            snap, idle = watch.snapshot()
            line = snap.line()
            if line != last_line:
                if args.json:
                    print(json.dumps(snap.__dict__), flush=True)
                else:
                    print("\r" + line.ljust(len(last_line)), end="", flush=True)
                last_line = line
            if args.until_idle and idle:
                if not args.json:
                    print()
                return 0
            time.sleep(POLL_S)
