"""Results: one line per trial run from the journal, and each campaign's seed Table 1.

A *trial* here is one result row (one attempt of one queue item). Its line joins the result with
its item, campaign and recipe: the recipe's name, sha256 and profile kind (from the recipe's
meta, read inside SQLite so the samples never leave the file), the peaks and the seed's metrics
(MAE, RMSE, max error in m, P2P in %), the camera's frames and drops, the stream's p99 period
error, the settle wait and the actuation delay the prediction was stamped with (s), and for a
learning campaign's run its iteration, the limit it was planned for and what the loop did next.
A campaign's summary is the mean ± std over its finished (`done`) trials of each metric, for
every model whose figures the trials carry (`analytic` today; a learned model's figures ride
in `metrics` under its name), with the seed's Table 1 beside.

`labd results` and the API's `results.list` / `results.summary` both use these, so they give the
same fields. Everything reads in one snapshot, so it works against a running daemon's journal
and a stopped one alike.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from labd.journal.store import Journal
from plans.kinds import kind_from_meta
from plans.validation import METRICS, SEED_TABLE1, Figure, table1

ANALYTIC = "analytic"
"""The model whose figures are the journal's flat `metrics` (the analytic MSD model)."""


class TrialLine(BaseModel):
    """One trial run. Lengths in m, times in s (timestamps: Unix seconds), P2P in %."""

    model_config = ConfigDict(frozen=True)

    result_id: int
    item_id: int
    campaign_id: int
    campaign: str
    trial_index: int
    attempt: int
    recipe: str
    recipe_sha256: str
    kind: str
    duration_s: float
    state: str = Field(description="done, failed, aborted or interrupted")
    peak_eta_measured_m: float | None
    peak_eta_predicted_m: float | None
    mae_m: float | None
    rmse_m: float | None
    max_error_m: float | None
    p2p_percent: float | None
    frames: int | None
    frame_drops: int | None
    stream_p99_s: float | None
    settle_wait_s: float | None
    actuation_delay_s: float | None = Field(
        description="how long after its setpoints the arm moved, as the prediction was stamped")
    actuation_measured: bool | None = Field(
        description="the delay was measured on the trial; False: the configured fallback")
    mirrored: bool | None
    file: str | None
    started_at: float | None
    finished_at: float | None
    models: dict[str, dict[str, float | None]] = Field(
        description="every model's metrics by name (mae, rmse, max_error in m; p2p_ratio %)")
    learn_iteration: int | None = Field(
        default=None, description="a learning campaign's iteration (1, 2, …) this run was")
    planned_limit_m: float | None = Field(
        default=None, description="the η limit the learning loop planned this run for")
    learn_action: str | None = Field(
        default=None, description="what the learning loop did after this run")
    learn_residual_m: float | None = Field(
        default=None, description="the largest measured |η| of the settle window after the "
        "motion, as the learning loop saw it")
    learn_cost_s: float | None = Field(
        default=None, description="the η part of the cost J (s) on the measured η, what the "
        "slosh loop compares its trials by")


class CampaignSummary(BaseModel):
    """A campaign's Table 1: mean ± std (mm, %) over its `done` trials, per model."""

    model_config = ConfigDict(frozen=True)

    campaign_id: int
    campaign: str
    trials: int
    states: dict[str, int]
    models: dict[str, dict[str, Figure]]
    seed: dict[str, tuple[float, float]] = Field(default_factory=lambda: dict(SEED_TABLE1))


_SELECT = """
SELECT r.id, r.item_id, i.campaign_id, c.name, i.trial_index, r.attempt, rc.name, rc.sha256,
       json_extract(rc.body, '$.meta'), rc.duration_s, r.status, r.peak_eta_measured_m,
       r.peak_eta_predicted_m, r.metrics, json_extract(r.row, '$.details.frames'),
       r.frame_drops, r.stream_jitter_p99_s, json_extract(r.row, '$.details.settle.waited_s'),
       json_extract(r.row, '$.details.mirrored'), r.file_path, r.started_at, r.finished_at,
       li.iteration, li.planned_limit_m, li.action,
       json_extract(r.row, '$.details.actuation.delay_s'),
       json_extract(r.row, '$.details.actuation.measured'),
       li.measured_residual_m, li.measured_cost
FROM results r
JOIN items i ON i.id = r.item_id
JOIN campaigns c ON c.id = i.campaign_id
JOIN recipes rc ON rc.id = i.recipe_id
LEFT JOIN learn_iterations li ON li.result_id = r.id
"""


def trial_lines(journal: Journal, *, campaigns: Sequence[str | int] = (),
                since: float | None = None, limit: int | None = None,
                offset: int = 0) -> list[TrialLine]:
    """Trial runs in the order they were recorded, optionally only those of `campaigns` (names
    or ids) and those that started at or after `since` (Unix seconds)."""
    where, args = _filters(campaigns, since)
    sql = f"{_SELECT} {where} ORDER BY r.id LIMIT ? OFFSET ?"
    with journal.snapshot() as conn:
        rows = conn.execute(sql, [*args, -1 if limit is None else limit, offset]).fetchall()
    return [_line(row) for row in rows]


def summaries(lines: Sequence[TrialLine]) -> list[CampaignSummary]:
    """Each campaign's Table 1 over its `done` trials, campaigns in order of first appearance."""
    groups: dict[int, list[TrialLine]] = {}
    for line in lines:
        groups.setdefault(line.campaign_id, []).append(line)
    out = []
    for campaign_id, group in groups.items():
        done = [line for line in group if line.state == "done"]
        names = sorted({name for line in done for name in line.models},
                       key=lambda name: (name != ANALYTIC, name))
        models = {name: table1({metric: [line.models.get(name, {}).get(metric) for line in done]
                                for metric in METRICS}) for name in names}
        states: dict[str, int] = {}
        for line in group:
            states[line.state] = states.get(line.state, 0) + 1
        out.append(CampaignSummary(campaign_id=campaign_id, campaign=group[0].campaign,
                                   trials=len(group), states=states, models=models))
    return out


def _filters(campaigns: Sequence[str | int], since: float | None) -> tuple[str, list[Any]]:
    clauses: list[str] = []
    args: list[Any] = []
    if campaigns:
        ids = [c for c in campaigns if isinstance(c, int)]
        names = [c for c in campaigns if isinstance(c, str)]
        either = []
        if ids:
            either.append(f"c.id IN ({', '.join('?' * len(ids))})")
            args.extend(ids)
        if names:
            either.append(f"c.name IN ({', '.join('?' * len(names))})")
            args.extend(names)
        clauses.append(f"({' OR '.join(either)})")
    if since is not None:
        clauses.append("COALESCE(r.started_at, r.recorded_at) >= ?")
        args.append(since)
    return ("WHERE " + " AND ".join(clauses)) if clauses else "", args


def _line(row: Sequence[Any]) -> TrialLine:
    meta = json.loads(row[8]) if row[8] else {}
    metrics = json.loads(row[13]) if row[13] else {}
    models = _models(metrics)
    analytic = models.get(ANALYTIC, {})
    return TrialLine(
        result_id=row[0], item_id=row[1], campaign_id=row[2], campaign=row[3],
        trial_index=row[4], attempt=row[5], recipe=row[6], recipe_sha256=row[7],
        kind=kind_from_meta(meta), duration_s=row[9], state=row[10],
        peak_eta_measured_m=row[11], peak_eta_predicted_m=row[12],
        mae_m=analytic.get("mae"), rmse_m=analytic.get("rmse"),
        max_error_m=analytic.get("max_error"), p2p_percent=analytic.get("p2p_ratio"),
        frames=row[14], frame_drops=row[15], stream_p99_s=row[16], settle_wait_s=row[17],
        mirrored=None if row[18] is None else bool(row[18]), file=row[19], started_at=row[20],
        finished_at=row[21], models=models, learn_iteration=row[22], planned_limit_m=row[23],
        learn_action=row[24], actuation_delay_s=row[25],
        actuation_measured=None if row[26] is None else bool(row[26]),
        learn_residual_m=row[27], learn_cost_s=row[28])


def _models(metrics: dict[str, Any]) -> dict[str, dict[str, float | None]]:
    """The journal's metrics by model: the flat figures are the analytic model's; a nested
    object of figures is the model named by its key."""
    flat = {key: metrics[key] for key in METRICS if key in metrics}
    out = {ANALYTIC: flat} if flat else {}
    for name, value in metrics.items():
        if isinstance(value, dict):
            out[name] = {key: value.get(key) for key in METRICS}
    return out
