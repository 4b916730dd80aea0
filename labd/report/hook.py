"""The daemon's end-of-campaign report (`report.on_campaign_end`).

`labd report` runs in a child process at a lower CPU priority: drawing a night's figures takes
tens of seconds of CPU-bound Python, which in the daemon would compete for the GIL with the
4 ms stream of the next campaign's first trial. The daemon only waits for it at shutdown.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import sys
from pathlib import Path
from typing import Final

import structlog

from labd.recorder.naming import campaign_dir

log = structlog.get_logger("labd.report")

NICENESS: Final = 10
"""How much nicer than the daemon the report's process is."""


class CampaignReports:
    """Called with (campaign id, name) when a campaign's last trial is recorded; writes
    `<data_dir>/<campaign>/report-<id>.html` beside its MCAP files."""

    def __init__(self, state_dir: Path, data_dir: Path) -> None:
        self.state_dir = Path(state_dir)
        self.data_dir = Path(data_dir)
        self._tasks: set[asyncio.Task[Path | None]] = set()

    def path_for(self, campaign_id: int, campaign: str) -> Path:
        return campaign_dir(self.data_dir, campaign) / f"report-{campaign_id}.html"

    def __call__(self, campaign_id: int, campaign: str) -> None:
        task = asyncio.get_running_loop().create_task(self.write(campaign_id, campaign),
                                                      name=f"report {campaign_id}")
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def write(self, campaign_id: int, campaign: str) -> Path | None:
        """Run `labd report` for the campaign; its path, or None if it failed (logged)."""
        out = self.path_for(campaign_id, campaign)
        process = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "labd", "report", "--state-dir", str(self.state_dir),
            str(campaign_id), "-o", str(out), "--title", f"labd campaign {campaign}",
            "--workers", "1",  # one core: the next campaign may already be streaming
            stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE)
        with contextlib.suppress(OSError):  # it may already have finished
            os.setpriority(os.PRIO_PROCESS, process.pid, NICENESS)
        _, stderr = await process.communicate()
        if process.returncode != 0:
            log.warning("report.failed", campaign=campaign, campaign_id=campaign_id,
                        code=process.returncode, error=stderr.decode(errors="replace")[-2000:])
            return None
        log.info("report.written", campaign=campaign, campaign_id=campaign_id, path=str(out))
        return out

    async def wait(self) -> None:
        """Let the reports being written finish (at shutdown)."""
        await asyncio.gather(*self._tasks, return_exceptions=True)
