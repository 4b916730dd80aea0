"""What a report covers: campaigns, their trials (a result line joined with its file), and the
failures and pauses of the night.

Trial lines and Table 1 come from `labd.journal.results` (the same figures as `labd results`);
incidents from the journal's history. A report can also be made from MCAP files alone (no
journal): each file's `labd.trial` metadata record then stands in for its result line.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from labd.journal.results import CampaignSummary, TrialLine, summaries, trial_lines
from labd.journal.store import Journal
from labd.report.trial_file import TrialFile, read_trial_file
from plans.kinds import kind_from_meta
from plans.validation import METRICS

INCIDENT_EVENTS = ("trial.failed", "trial.aborted", "trial.interrupted", "campaign.paused",
                   "campaign.stopped", "item.rejected")
"""History events a lab engineer wants to see in the morning, with their reasons."""


@dataclass(frozen=True)
class Incident:
    at: float | None  # Unix s
    event: str
    message: str


@dataclass
class Trial:
    line: TrialLine
    file: TrialFile

    @property
    def variant(self) -> str:
        """What kind of motion this was, in the seed's words (for the comparisons)."""
        return variant_of(self.file.recipe.get("meta") if self.file.recipe else None,
                          self.line.kind)


@dataclass
class CampaignReport:
    name: str
    trials: list[Trial]
    summary: CampaignSummary | None
    incidents: list[Incident] = field(default_factory=list)


def variant_of(meta: dict[str, Any] | None, kind: str) -> str:
    """"unshaped trapezoid", "ZV", "ZV time-scaled", "OCP time", "hybrid OCP + ZV"…"""
    if not isinstance(meta, dict):
        return kind
    shaper = meta.get("shaper")
    if isinstance(shaper, dict):
        name = str(shaper.get("kind", "shaped")).upper()
        return f"{name} time-scaled" if meta.get("time_scaled") else name
    problem = meta.get("problem")
    if meta.get("generator") == "ocp" and isinstance(problem, dict):
        learned = meta.get("learned_model")
        if isinstance(learned, dict):
            return f"OCP {problem.get('goal', '?')} on {learned.get('name', 'a learned model')}"
        if problem.get("hybrid"):
            return "hybrid OCP + ZV"
        return f"OCP {problem.get('goal', '?')}"
    generator = meta.get("generator")
    if generator in ("trapezoid", "scurve", "cycloidal", "harmonic"):
        return f"unshaped {generator}"
    return kind_from_meta(meta)


ReadFiles = Callable[[Sequence[str | None]], list[TrialFile]]


def _read_here(paths: Sequence[str | None]) -> list[TrialFile]:
    return [read_trial_file(path) for path in paths]


def from_journal(journal: Journal, campaigns: Sequence[str | int] = (), *,
                 since: float | None = None,
                 read_files: ReadFiles = _read_here) -> list[CampaignReport]:
    """The campaigns named (names or ids; none: every campaign), their trials and incidents.
    `read_files` reads the trials' files (`ReportWorkers.read_files` spreads it over
    processes)."""
    lines = trial_lines(journal, campaigns=campaigns, since=since)
    tables = {table.campaign_id: table for table in summaries(lines)}
    files = iter(read_files([line.file for line in lines]))
    reports = []
    for campaign_id, group in _by_campaign(lines).items():
        trials = [Trial(line, next(files)) for line in group]
        reports.append(CampaignReport(group[0].campaign, trials, tables.get(campaign_id),
                                      _incidents(journal, campaign_id)))
    return reports


def from_files(paths: Iterable[str | Path], *,
               read_files: ReadFiles = _read_here) -> list[CampaignReport]:
    """A report of MCAP files without their journal: one campaign per campaign name found."""
    files = read_files([str(path) for path in paths])
    names: dict[str, int] = {}
    lines = []
    for index, trial_file in enumerate(files):
        campaign = str(trial_file.clock.get("campaign", "files"))
        campaign_id = names.setdefault(campaign, len(names) + 1)
        lines.append(line_from_file(trial_file, index + 1, campaign, campaign_id))
    tables = {table.campaign_id: table for table in summaries(lines)}
    reports = []
    for campaign_id, group in _by_campaign(lines).items():
        trials = [Trial(line, files[line.result_id - 1]) for line in group]
        incidents = [Incident(t.line.started_at, f"trial.{t.line.state}",
                              f"{t.line.recipe}: {t.file.trial_row.get('error') or t.file.note}")
                     for t in trials if t.line.state != "done"]
        reports.append(CampaignReport(group[0].campaign, trials, tables.get(campaign_id),
                                      incidents))
    return reports


def line_from_file(trial_file: TrialFile, index: int, campaign: str,
                   campaign_id: int) -> TrialLine:
    """A result line from a file's own metadata (`labd.trial`, `labd.clock`, `labd.recipe`)."""
    row, clock, recipe = trial_file.trial_row, trial_file.clock, trial_file.recipe
    metrics = row.get("metrics") or {}
    models = {"analytic": {k: metrics.get(k) for k in METRICS}} if metrics else {}
    models.update({name: {k: value.get(k) for k in METRICS}
                   for name, value in metrics.items() if isinstance(value, dict)})
    details = row.get("details") or {}
    state = row.get("status") or ("interrupted" if trial_file.recovery else "unknown")
    if state not in ("done", "failed", "aborted", "interrupted"):
        state = "interrupted"
    meta = recipe.get("meta") if isinstance(recipe.get("meta"), dict) else {}
    dt = recipe.get("dt") or 0.0
    samples = len(recipe.get("s") or [])
    analytic = models.get("analytic", {})
    return TrialLine(
        result_id=index, item_id=int(clock.get("seq", index)), campaign_id=campaign_id,
        campaign=campaign, trial_index=int(clock.get("seq", index)), attempt=1,
        recipe=str(clock.get("recipe_name") or recipe.get("name") or trial_file.path),
        recipe_sha256="", kind=kind_from_meta(meta),
        duration_s=float(dt * max(samples - 1, 0)), state=state,
        peak_eta_measured_m=row.get("peak_eta_measured_m"),
        peak_eta_predicted_m=row.get("peak_eta_predicted_m"),
        mae_m=analytic.get("mae"), rmse_m=analytic.get("rmse"),
        max_error_m=analytic.get("max_error"), p2p_percent=analytic.get("p2p_ratio"),
        frames=details.get("frames"), frame_drops=row.get("frame_drops"),
        stream_p99_s=row.get("stream_jitter_p99_s"),
        settle_wait_s=(details.get("settle") or {}).get("waited_s"),
        actuation_delay_s=(details.get("actuation") or {}).get("delay_s"),
        actuation_measured=(details.get("actuation") or {}).get("measured"),
        mirrored=details.get("mirrored"),
        file=None if trial_file.path is None else str(trial_file.path),
        started_at=row.get("started_at"), finished_at=row.get("finished_at"), models=models)


def _by_campaign(lines: Sequence[TrialLine]) -> dict[int, list[TrialLine]]:
    groups: dict[int, list[TrialLine]] = {}
    for line in lines:
        groups.setdefault(line.campaign_id, []).append(line)
    return groups


def _incidents(journal: Journal, campaign_id: int) -> list[Incident]:
    """The campaign's failures, aborts, interruptions and pauses, oldest first. Trial events
    are logged against the item (with the campaign), so they come with the campaign's page."""
    entries = []
    before: int | None = None
    while True:
        page = journal.history(limit=500, before_id=before, campaign_id=campaign_id)
        entries.extend(e for e in page.entries if e.event in INCIDENT_EVENTS)
        if page.next_before_id is None:
            break
        before = page.next_before_id
    return [Incident(e.at, e.event, e.message) for e in reversed(entries)]
