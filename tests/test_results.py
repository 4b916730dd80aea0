"""`labd results` and the API's `results.list` / `results.summary` over a real SQLite journal.

The figures are checked against a Table 1 computed here by hand from the same rows; the MCAP
round trip (results equal to what the files say) is in `test_dataset_roundtrip.py`.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest

from labd.api import Client, RemoteError
from labd.cli import main
from labd.cli.results import parse_since
from labd.journal import Journal, TrialResult
from labd.journal.results import summaries, trial_lines
from plans import profiles
from plans.campaign import Campaign, CampaignPolicy
from tests.test_api import ServerThread

FIGURES = [  # (mae, rmse, max_error m, p2p %) of three done trials; one more trial fails
    (0.0010, 0.0014, 0.0040, 5.0),
    (0.0020, 0.0025, 0.0050, -3.0),
    (0.0006, 0.0009, 0.0021, 12.5),
]


def _fill(journal: Journal, name: str = "night") -> None:
    recipes = [profiles.cycloidal(0.1 * (i + 1), 1.0, name=f"cyc-{i}") for i in range(3)]
    recipes.append(profiles.trapezoid(0.2, 1.2, name="trap"))
    policy = CampaignPolicy(retry={"max_attempts": 1})
    journal.add_campaign(Campaign(name=name, policy=policy, recipes=recipes))
    for i, (mae, rmse, max_error, p2p) in enumerate(FIGURES):
        claimed = journal.claim_next()
        assert claimed is not None
        journal.finish(claimed.item_id, TrialResult(
            status="done", started_at=1000.0 + i, finished_at=1001.0 + i,
            peak_eta_measured_m=0.005 + i * 1e-3, peak_eta_predicted_m=0.006,
            metrics={"mae": mae, "rmse": rmse, "max_error": max_error, "p2p_ratio": p2p},
            file_path=f"/data/{name}/t{i}.mcap", frame_drops=i, stream_jitter_p99_s=1e-4,
            details={"frames": 300 + i, "settle": {"mode": "camera", "waited_s": 2.5},
                     "mirrored": bool(i % 2),
                     "actuation": {"delay_s": 0.054 + i * 1e-3, "measured": i != 2,
                                   "fit_error_m": 2e-4 if i != 2 else None}}))
    claimed = journal.claim_next()
    assert claimed is not None
    journal.finish(claimed.item_id, TrialResult(status="failed", started_at=2000.0,
                                                error="camera lost"))


def _expected_table() -> dict[str, tuple[float, float]]:
    values = np.array(FIGURES)
    out = {}
    for j, key in enumerate(("mae", "rmse", "max_error", "p2p_ratio")):
        scale = 1.0 if key == "p2p_ratio" else 1e3
        out[key] = (values[:, j].mean() * scale, values[:, j].std(ddof=1) * scale)
    return out


def test_lines_and_table1_from_the_journal(tmp_path: Path) -> None:
    with Journal.in_state_dir(tmp_path) as journal:
        _fill(journal)
        lines = trial_lines(journal)
        assert [line.recipe for line in lines] == ["cyc-0", "cyc-1", "cyc-2", "trap"]
        first = lines[0]
        assert first.kind == "cycloidal" and first.state == "done"
        assert first.duration_s == pytest.approx(1.0)
        assert first.mae_m == FIGURES[0][0] and first.p2p_percent == FIGURES[0][3]
        assert first.frames == 300 and first.settle_wait_s == 2.5 and first.mirrored is False
        assert first.file == "/data/night/t0.mcap" and len(first.recipe_sha256) == 64
        assert first.actuation_delay_s == 0.054 and first.actuation_measured is True
        assert lines[2].actuation_measured is False  # the configured fallback
        assert lines[3].state == "failed" and lines[3].mae_m is None
        assert lines[3].actuation_delay_s is None and lines[3].actuation_measured is None
        assert lines[3].kind == "trapezoid"
        [table] = summaries(lines)
        assert table.trials == 4 and table.states == {"done": 3, "failed": 1}
        for key, (mean, std) in _expected_table().items():
            figure = table.models["analytic"][key]
            assert figure["mean"] == pytest.approx(mean) and figure["std"] == pytest.approx(std)
            assert figure["n"] == 3
        assert trial_lines(journal, since=1001.5)[0].recipe == "cyc-2"
        assert trial_lines(journal, campaigns=["other"]) == []
        assert len(trial_lines(journal, campaigns=[1])) == 4
        assert [x.recipe for x in trial_lines(journal, limit=2, offset=1)] == ["cyc-1", "cyc-2"]


def test_cli_formats_work_on_a_stopped_daemons_journal(tmp_path: Path, capsys) -> None:
    with Journal.in_state_dir(tmp_path) as journal:
        _fill(journal)
        _fill(journal, "second")
    argv = ["results", "--state-dir", str(tmp_path)]
    assert main([*argv, "night", "--format", "json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert len(data["trials"]) == 4 and data["summaries"][0]["campaign"] == "night"
    assert data["summaries"][0]["seed"]["rmse"] == [1.4, 1.8]
    assert main([*argv, "--format", "csv"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert len(rows) == 8 and rows[1]["rmse_m"] == str(FIGURES[1][1])
    assert rows[1]["actuation_delay_s"] == "0.055" and rows[1]["actuation_measured"] == "True"
    assert main([*argv, "second"]) == 0
    text = capsys.readouterr().out
    assert "cyc-0" in text and "campaign second" in text and "1.4 ±  1.8" in text
    assert "delay ms" in text and " 54.0 " in text and " 56.0* " in text
    assert "* delay not measurable on the trial" in text
    mean, std = _expected_table()["rmse"]
    assert f"{mean:8.2f} ± {std:6.2f}" in text


def test_cli_errors_are_clear(tmp_path: Path, capsys) -> None:
    assert main(["results", "--state-dir", str(tmp_path)]) == 2
    assert "no journal at" in capsys.readouterr().err
    with Journal.in_state_dir(tmp_path) as journal:
        _fill(journal)
    assert main(["results", "--state-dir", str(tmp_path), "--since", "yesterday"]) == 2
    assert "--since 'yesterday'" in capsys.readouterr().err


def test_parse_since() -> None:
    assert parse_since("12h", now=100_000.0) == 100_000.0 - 12 * 3600
    assert parse_since("1970-01-02", now=0.0) == 86400.0
    assert parse_since("1970-01-01T01:00+01:00", now=0.0) == 0.0


def test_api_gives_the_same_fields(tmp_path: Path) -> None:
    server = ServerThread(tmp_path)
    try:
        with Journal.in_state_dir(tmp_path) as journal:
            _fill(journal)
            expected = [line.model_dump(mode="json") for line in trial_lines(journal)]
            expected_summary = [s.model_dump(mode="json") for s in
                                summaries(trial_lines(journal))]
        with Client(server.endpoint, timeout_s=30) as client:
            listed = client.call("results.list", {"campaigns": ["night"]})
            assert listed["trials"] == expected
            assert client.call("results.list", {"limit": 1, "offset": 3})["trials"] == \
                expected[3:]
            assert client.call("results.summary", {})["summaries"] == expected_summary
            before = server.inspector.dump()
            for bad in ({"limit": 0}, {"campaigns": ["bad name!"]}, {"since": "yesterday"},
                        {"extra": 1}):
                with pytest.raises(RemoteError) as refused:
                    client.call("results.list", bad)
                assert refused.value.code == -32602
            assert server.inspector.dump() == before
    finally:
        server.stop()
