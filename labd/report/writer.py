"""Writing a report: `write_report` is what `labd report` and `labd demo` call (the daemon's
end-of-campaign hook runs `labd report` in a child process)."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

from labd.report.campaign import CampaignReport, Trial
from labd.report.page import Page
from labd.report.workers import ReportWorkers


def write_report(campaigns: Sequence[CampaignReport], out: str | Path, *,
                 title: str = "labd campaign report",
                 workers: ReportWorkers | None = None) -> Path:
    """Write the report to `out` (written beside it first, then renamed, so a reader never
    sees half a file); returns the path. `workers` draws the trials' figures (default: here)."""
    out = Path(out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    render: Callable[[Trial], dict[str, bytes]] | None = None
    if workers is not None:
        drawn = workers.draw([trial for campaign in campaigns for trial in campaign.trials])

        def render(trial: Trial) -> dict[str, bytes]:
            return drawn[id(trial)]

    text = Page(campaigns, report_dir=out.parent, title=title, render=render).html()
    scratch = out.with_name(out.name + ".tmp")
    scratch.write_text(text, encoding="utf-8")
    os.replace(scratch, out)
    return out
