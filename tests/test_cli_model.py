"""`labd model …` as a user runs it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from labd.cli import main

EXAMPLE = Path(__file__).resolve().parents[1] / "recipes" / "examples" / "cycloidal-1200ms.json"


def test_model_info_prints_the_modal_table(capsys) -> None:
    assert main(["model", "info"]) == 0
    out = capsys.readouterr().out
    assert "3.020" in out and "0.0317" in out and "0.65369" in out


def test_model_info_takes_a_tank_from_the_command_line(capsys) -> None:
    assert main(["model", "info", "--length", "0.12", "--modes", "2"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 + 2
    assert "120.0 mm" in lines[0]


def test_model_info_rejects_a_bad_tank(capsys) -> None:
    assert main(["model", "info", "--length", "-1"]) == 2
    assert "length" in capsys.readouterr().err


def test_model_simulate_writes_the_series(tmp_path: Path, capsys) -> None:
    out = tmp_path / "eta.csv"
    assert main(["model", "simulate", str(EXAMPLE), "-o", str(out)]) == 0
    assert "peak_eta_m" in capsys.readouterr().out
    table = np.loadtxt(out, delimiter=",", skiprows=1)
    assert table.shape[1] == 3
    assert np.allclose(np.diff(table[:, 0]), 0.004)
    assert np.abs(table[:, 2]).max() > 1e-3
