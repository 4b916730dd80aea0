"""`labd results [CAMPAIGN…]`: one line per trial run, then each campaign's seed Table 1.

It reads the journal (`<state_dir>/labd.db`) read-only, so it works while the daemon runs and
when it is stopped. CAMPAIGN is a campaign name or id.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt_
import json
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from labd.config import load_settings
from labd.journal import DB_NAME, Journal
from labd.journal.results import ANALYTIC, CampaignSummary, TrialLine, summaries, trial_lines
from plans.validation import METRICS, SEED_TABLE1, UNITS

_RELATIVE = re.compile(r"^(\d+(?:\.\d+)?)([smhd])$")
_SECONDS = {"s": 1, "m": 60, "h": 3600, "d": 86400}


def register(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser("results", help="trial results and each campaign's Table 1")
    parser.add_argument("campaigns", nargs="*", metavar="CAMPAIGN",
                        help="campaign names or ids (default: every campaign)")
    parser.add_argument("--since", help="only trials started since: an ISO date or time "
                                        "(UTC unless given), or an age such as 12h or 7d")
    parser.add_argument("--format", choices=["table", "csv", "json"], default="table")
    parser.add_argument("--state-dir", type=Path,
                        help="where labd.db is (default: the configured paths.state_dir)")
    parser.set_defaults(handler=results_command)


def parse_since(text: str, now: float) -> float:
    """Unix seconds from an ISO 8601 date/time (naive means UTC) or an age (`90m`, `12h`)."""
    if match := _RELATIVE.match(text.strip()):
        return now - float(match[1]) * _SECONDS[match[2]]
    try:
        when = dt_.datetime.fromisoformat(text.strip())
    except ValueError:
        raise ValueError(f"--since {text!r}: expected an ISO date or time (2026-12-18, "
                         f"2026-12-18T02:00) or an age (90m, 12h, 7d)") from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=dt_.UTC)
    return when.timestamp()


def _campaign_keys(values: Sequence[str]) -> list[str | int]:
    return [int(v) if v.isdigit() else v for v in values]


def results_command(args: argparse.Namespace) -> int:
    state_dir = args.state_dir or load_settings(args.config).paths.state_dir
    path = Path(state_dir) / DB_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no journal at {path} (set --state-dir or paths.state_dir)")
    since = None if args.since is None else parse_since(args.since, dt_.datetime.now().timestamp())
    with Journal(path, read_only=True) as journal:
        lines = trial_lines(journal, campaigns=_campaign_keys(args.campaigns), since=since)
    tables = summaries(lines)
    if args.format == "json":
        print(json.dumps({"trials": [line.model_dump(mode="json") for line in lines],
                          "summaries": [s.model_dump(mode="json") for s in tables]}, indent=2))
    elif args.format == "csv":
        write_csv(lines, sys.stdout)
    else:
        print(render(lines, tables))
    return 0


CSV_FIELDS = [name for name in TrialLine.model_fields if name != "models"]


def write_csv(lines: Sequence[TrialLine], out: object) -> None:
    """One CSV row per trial run, SI units as the field names say; a learned model's figures in
    columns of its own (`<model>_rmse_m`, …), empty where it did not predict the trial."""
    learned = sorted({name for line in lines for name in line.models} - {ANALYTIC})
    columns = {(name, key): f"{name}_{key}_{'pct' if key == 'p2p_ratio' else 'm'}"
               for name in learned for key in METRICS}
    writer = csv.DictWriter(out, fieldnames=[*CSV_FIELDS, *columns.values()])  # type: ignore[arg-type]
    writer.writeheader()
    for line in lines:
        row = line.model_dump(include=set(CSV_FIELDS))
        for (name, key), column in columns.items():
            row[column] = line.models.get(name, {}).get(key)
        writer.writerow(row)


def _mm(value: float | None) -> str:
    return "-" if value is None else f"{value * 1e3:.2f}"


def _num(value: float | int | None, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def _iterations(lines: Sequence[TrialLine]) -> list[str]:
    """Each learning campaign's iterations: the limit planned for, the duration, the peaks, the
    residual after the motion and the measured cost (the slosh loop's yardstick), and what the
    loop did next."""
    out: list[str] = []
    for campaign in dict.fromkeys(line.campaign for line in lines if line.learn_iteration):
        out += ["", f"learning campaign {campaign}:",
                f"  {'iter':>4} {'limit mm':>8} {'dur s':>6} {'η pred mm':>9} {'η meas mm':>9}"
                f" {'resid mm':>8} {'J s':>6}  action"]
        for line in lines:
            if line.campaign == campaign and line.learn_iteration is not None:
                out.append(f"  {line.learn_iteration:>4} {_mm(line.planned_limit_m):>8} "
                           f"{line.duration_s:6.3f} {_mm(line.peak_eta_predicted_m):>9} "
                           f"{_mm(line.peak_eta_measured_m):>9} {_mm(line.learn_residual_m):>8} "
                           f"{_num(line.learn_cost_s, '.3f'):>6}  {line.learn_action}")
    return out


def _delay(line: TrialLine) -> str:
    """The actuation delay in ms; a `*` marks the configured fallback (not measured)."""
    if line.actuation_delay_s is None:
        return "-"
    return f"{line.actuation_delay_s * 1e3:.1f}{'' if line.actuation_measured else '*'}"


def render(lines: Sequence[TrialLine], tables: Sequence[CampaignSummary]) -> str:
    """The trial table and, per campaign, Table 1 beside the seed's."""
    if not lines:
        return "no trials recorded (for these campaigns and dates)"
    header = (f"{'trial':<26} {'kind':<16} {'state':<11} {'dur s':>6} {'η meas':>7} "
              f"{'η pred':>7} {'MAE':>6} {'RMSE':>6} {'max':>6} {'P2P %':>6} {'frames':>6} "
              f"{'drops':>5} {'p99 ms':>7} {'settle s':>8} {'delay ms':>8}  file")
    units = f"{'':<61}{'mm':>7} {'mm':>7} {'mm':>6} {'mm':>6} {'mm':>6}"
    out = [header, units]
    for line in lines:
        file = "-" if line.file is None else "…" + Path(line.file).name[-34:]
        out.append(
            f"{line.recipe[:26]:<26} {line.kind[:16]:<16} {line.state:<11} "
            f"{line.duration_s:6.2f} {_mm(line.peak_eta_measured_m):>7} "
            f"{_mm(line.peak_eta_predicted_m):>7} {_mm(line.mae_m):>6} {_mm(line.rmse_m):>6} "
            f"{_mm(line.max_error_m):>6} {_num(line.p2p_percent, '.1f'):>6} "
            f"{_num(line.frames, 'd'):>6} {_num(line.frame_drops, 'd'):>5} "
            f"{_num(None if line.stream_p99_s is None else line.stream_p99_s * 1e3, '.3f'):>7} "
            f"{_num(line.settle_wait_s, '.2f'):>8} {_delay(line):>8}  {file}")
    if any(line.actuation_delay_s is not None and not line.actuation_measured
           for line in lines):
        out.append("* delay not measurable on the trial (too short or small a motion, or the arm "
                   "did not follow it steadily): the configured robot.actuation_delay_s")
    out += _iterations(lines)
    for table in tables:
        states = ", ".join(f"{k} {v}" for k, v in sorted(table.states.items()))
        out += ["", f"campaign {table.campaign} (#{table.campaign_id}): {table.trials} trials "
                    f"({states}); Table 1 over the done trials, mean ± std"]
        if not table.models:
            out.append("  no metrics (no trial finished with enough frames)")
        for model, figures in table.models.items():
            out.append(f"  {model:<12} {'labd':>18}   {'seed':>12}   n")
            for key, figure in figures.items():
                seed_mean, seed_std = SEED_TABLE1[key]
                out.append(f"  {key:<9} {UNITS[key]:<2} {figure['mean']:8.2f} ± "
                           f"{figure['std']:6.2f}   {seed_mean:5.1f} ± {seed_std:4.1f}   "
                           f"{figure['n']}")
    return "\n".join(out)
