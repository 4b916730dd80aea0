"""Writing a report: `write_report` is what `labd report` and `labd demo` call (the daemon's
end-of-campaign hook runs `labd report` in a child process)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from labd.report.campaign import CampaignReport
from labd.report.page import Page


def write_report(campaigns: Sequence[CampaignReport], out: str | Path, *,
                 title: str = "labd campaign report") -> Path:
    """Write the report to `out` (written beside it first, then renamed, so a reader never
    sees half a file); returns the path."""
    out = Path(out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    text = Page(campaigns, report_dir=out.parent, title=title).html()
    scratch = out.with_name(out.name + ".tmp")
    scratch.write_text(text, encoding="utf-8")
    os.replace(scratch, out)
    return out
