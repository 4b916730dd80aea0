"""Benchmark: `labd report` of a 50-trial campaign (target: under a minute on this machine).

The campaign is recorded by labd's own recorder and journal (tests/report_campaign.py) with the
simulation's 640 × 400 camera frames at 180 fps, one file deleted and one crashed-and-recovered.
The baseline, measured in the same run, is reading every message of the 50 files with the
official mcap reader in one process (the I/O and decompression a report has to do).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mcap.reader import make_reader

from labd.journal import Journal
from labd.report.campaign import from_journal
from labd.report.workers import ReportWorkers
from labd.report.writer import write_report
from tests.report_campaign import write_campaign

TRIALS = 50
FRAME = (400, 640)
WORKERS = min(os.cpu_count() or 1, 4)  # what `labd report` uses by default


def read_everything(paths: list[Path]) -> int:
    count = 0
    for path in paths:
        with path.open("rb") as f:
            for _ in make_reader(f).iter_messages():
                count += 1
    return count


def main() -> int:
    root = Path(tempfile.mkdtemp(prefix="labd-bench-report-"))
    started = time.perf_counter()
    night = write_campaign(root, TRIALS, image_shape=FRAME, missing=(7,), crashed=(13,),
                           failed=(21,))
    recorded_s = time.perf_counter() - started
    files = [p for p in night.files if p.exists()]
    size = sum(p.stat().st_size for p in files)

    started = time.perf_counter()
    messages = read_everything(files)
    baseline_s = time.perf_counter() - started

    started = time.perf_counter()
    with ReportWorkers(WORKERS) as workers:
        with Journal.in_state_dir(night.state_dir, read_only=True) as journal:
            campaigns = from_journal(journal, read_files=workers.read_files)
        loaded_s = time.perf_counter() - started
        out = write_report(campaigns, root / "report.html", workers=workers)
    report_s = time.perf_counter() - started

    print(f"campaign: {TRIALS} trials, {len(files)} files, {size / 2**20:.0f} MiB, "
          f"{messages} messages (recorded in {recorded_s:.1f} s)")
    print(f"baseline, reading every message: {baseline_s:.2f} s")
    print(f"labd report, {WORKERS} worker processes: {report_s:.2f} s (reading the files "
          f"{loaded_s:.2f} s, drawing and writing {report_s - loaded_s:.2f} s); "
          f"{out.stat().st_size / 2**20:.1f} MiB of HTML")
    print(f"report / baseline: {report_s / baseline_s:.2f}; "
          f"target < 60 s: {'met' if report_s < 60 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
