"""`labd report CAMPAIGN… | MCAP… -o report.html`: one self-contained HTML report.

Campaigns (names or ids; none: every campaign) are read from the journal, read-only, so it works
beside a running daemon; MCAP files alone make a report from their own metadata. A trial whose
file is missing or was recovered after a crash appears as such.
"""

from __future__ import annotations

import argparse
import datetime as dt_
import os
from pathlib import Path

from labd.cli.results import parse_since
from labd.config import load_settings
from labd.journal import DB_NAME, Journal
from labd.report.campaign import CampaignReport, ReadFiles, from_files, from_journal


def register(commands: argparse._SubParsersAction) -> None:
    parser = commands.add_parser("report", help="an HTML report of campaigns or MCAP files")
    parser.add_argument("sources", nargs="*", metavar="CAMPAIGN|MCAP",
                        help="campaign names or ids from the journal (default: every campaign),"
                             " or trial .mcap files")
    parser.add_argument("-o", "--output", type=Path, default=Path("report.html"),
                        help="the HTML file to write (default: report.html)")
    parser.add_argument("--since", help="campaign trials started since: an ISO date or time, "
                                        "or an age such as 12h")
    parser.add_argument("--title", default="labd campaign report")
    parser.add_argument("--workers", type=int, default=min(os.cpu_count() or 1, 4),
                        help="processes reading the files and drawing (default: the CPUs, "
                             "at most 4)")
    parser.add_argument("--state-dir", type=Path,
                        help="where labd.db is (default: the configured paths.state_dir)")
    parser.set_defaults(handler=report_command)


def is_mcap(source: str) -> bool:
    return source.endswith(".mcap") or Path(source).is_file()


def report_command(args: argparse.Namespace) -> int:
    # matplotlib loads with these, not when `labd` starts
    from labd.report.workers import ReportWorkers
    from labd.report.writer import write_report

    if args.workers < 1:
        raise ValueError(f"--workers must be ≥ 1, got {args.workers}")
    with ReportWorkers(args.workers) as workers:
        campaigns = _campaigns(args, workers.read_files)
        path = write_report(campaigns, args.output, title=args.title, workers=workers)
    trials = sum(len(c.trials) for c in campaigns)
    print(f"labd report: {path} ({trials} trial runs, {len(campaigns)} campaign(s))")
    return 0


def _campaigns(args: argparse.Namespace, read_files: ReadFiles) -> list[CampaignReport]:
    files = [s for s in args.sources if is_mcap(s)]
    if files:
        if len(files) != len(args.sources):
            others = [s for s in args.sources if not is_mcap(s)]
            raise ValueError(f"give campaigns or MCAP files, not both (campaigns: {others})")
        if args.since is not None:
            raise ValueError("--since applies to campaigns from the journal, not to MCAP files")
        for name in files:
            if not Path(name).is_file():
                raise FileNotFoundError(2, "No such file", name)
        return from_files(files, read_files=read_files)
    state_dir = args.state_dir or load_settings(args.config).paths.state_dir
    db = Path(state_dir) / DB_NAME
    if not db.is_file():
        raise FileNotFoundError(f"no journal at {db} (set --state-dir or paths.state_dir)")
    since = (None if args.since is None
             else parse_since(args.since, dt_.datetime.now().timestamp()))
    keys = [int(s) if s.isdigit() else s for s in args.sources]
    with Journal(db, read_only=True) as journal:
        campaigns = from_journal(journal, keys, since=since, read_files=read_files)
    if not campaigns and args.sources:
        raise ValueError(f"no trials recorded for {', '.join(args.sources)}")
    return campaigns
