"""The end-of-campaign report: the engine calls the hook once per campaign, after its last
trial, and the hook runs the real `labd report` in a child process beside the MCAP files."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from labd.config import Settings
from labd.report.hook import CampaignReports
from labd.scheduler.engine import RunEngine
from tests.report_campaign import write_campaign
from tests.test_run_engine import Station, no_idle_poll, recipe, until

__all__ = ["no_idle_poll"]  # the engine tests' autouse fixture, so no idle poll here either


async def test_the_engine_calls_the_hook_when_a_campaign_is_done(tmp_path: Path) -> None:
    ended: list[tuple[int, str, list[str]]] = []
    st = Station(tmp_path)
    items: list[int] = []

    def hook(campaign_id: int, name: str) -> None:  # what the journal says at that moment
        ended.append((campaign_id, name, [st.state(i) for i in items]))

    st.engine = RunEngine(st.journal, st.ctx, st.publish, on_campaign_end=hook)
    async with st:
        items += st.add(recipe("a"), recipe("b"), name="first")
        await st.engine.start()
        await until(lambda: len(ended) == 1, "the first campaign to end")
        items += st.add(recipe("c"), name="second")
        await until(lambda: len(ended) == 2, "the second campaign to end")
        ids = [st.sync.item(i).campaign.id for i in (items[0], items[2])]
    assert ended == [(ids[0], "first", ["done", "done"]),
                     (ids[1], "second", ["done", "done", "done"])]


@pytest.mark.slow
async def test_the_hook_writes_the_report_beside_the_files(tmp_path: Path) -> None:
    night = write_campaign(tmp_path, 3, failed=(1,))
    reports = CampaignReports(night.state_dir, night.data_dir)
    path = await reports.write(1, "night")
    assert path == night.files[0].parent / "report-1.html"
    html = path.read_text()
    assert len(re.findall(r'<section class="trial"', html)) == 3
    assert "labd campaign night" in html
    assert await reports.write(99, "night") is None  # no such campaign: logged, not raised


def test_on_by_default() -> None:
    assert Settings().report.on_campaign_end is True


def test_the_demo_writes_its_campaigns_report(tmp_path: Path) -> None:
    from labd.cli.demo import daemon_environment, write_demo_report

    night = write_campaign(tmp_path, 2)
    path = write_demo_report(tmp_path, 1)
    assert path == (tmp_path / "report.html").resolve()
    assert len(re.findall(r'<section class="trial"', path.read_text())) == 2
    assert night.files[0].name in path.read_text()
    assert daemon_environment(tmp_path)["LABD_REPORT__ON_CAMPAIGN_END"] == "false"


@pytest.mark.slow
def test_the_daemon_writes_the_report_when_the_campaign_ends(tmp_path: Path) -> None:
    from tests.daemon_helpers import QUICK_POLICY, item_states, quick_recipe, running, wait_for

    with running(tmp_path, LABD_REPORT__ON_CAMPAIGN_END="true") as (daemon, client):
        added = client.add(recipes=[quick_recipe("h1"), quick_recipe("h2")], name="hooked",
                           policy=QUICK_POLICY)
        client.call("queue.start")
        wait_for(lambda: set(item_states(client, added["item_ids"])) <= {"done", "failed"},
                 120, "the campaign", daemon)
        path = daemon.data_dir / "hooked" / f"report-{added['campaign_id']}.html"
        wait_for(path.exists, 120, "the end-of-campaign report", daemon)
    assert len(re.findall(r'<section class="trial"', path.read_text())) == 2
    assert '"report.written"' in (tmp_path / "daemon.log").read_text()
