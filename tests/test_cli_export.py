"""`labd export frames`: a real trial file written by the recorder, read back with the official
MCAP reader, frames out as PNG with their id and time in the name."""

from __future__ import annotations

import argparse
import json
import re
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from labd.cli import main as labd
from labd.cli.exits import ExitCode
from labd.cli.export import time_range
from labd.recorder import Recorder

FRAME_PERIOD_NS = 5_555_556  # 180 fps
NAME = re.compile(r"^frame_(\d{6})_t(\d{3}\.\d{4})s\.png$")


def image(k: int) -> np.ndarray:
    """A frame whose pixels say which frame it is."""
    rng = np.random.default_rng(k)
    return rng.integers(0, 256, size=(40, 64), dtype=np.uint8)


@pytest.fixture(scope="module")
def trial_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("data")
    recording = Recorder(folder).open_trial("c", 1, "export", recipe_json="{}", config={},
                                            calibration=None)
    t0 = time.monotonic_ns()
    ids = [*range(0, 10), *range(12, 30)]  # frames 10 and 11 were dropped
    for k in ids:
        assert recording.image(t0 + k * FRAME_PERIOD_NS, 100 + k, image(k))
    return recording.finish({}, "completed").result(timeout=30)


def exported(folder: Path) -> list[tuple[int, float]]:
    names = sorted(p.name for p in folder.iterdir())
    matches = [NAME.match(name) for name in names]
    assert all(matches), names
    return [(int(m.group(1)), float(m.group(2))) for m in matches if m]


def test_every_frame_round_trips(trial_file: Path, tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    assert labd(["export", "frames", str(trial_file), "-o", str(tmp_path / "all")]) == 0
    assert "wrote 28 frames" in capsys.readouterr().out
    frames = exported(tmp_path / "all")
    assert [frame_id - 100 for frame_id, _ in frames] == [*range(0, 10), *range(12, 30)]
    for frame_id, t_s in frames:
        k = frame_id - 100
        assert t_s == pytest.approx(k * FRAME_PERIOD_NS / 1e9, abs=1e-4)
        png = tmp_path / "all" / f"frame_{frame_id:06d}_t{t_s:08.4f}s.png"
        assert np.array_equal(cv2.imread(str(png), cv2.IMREAD_UNCHANGED), image(k))


def test_every_and_range_select_frames(trial_file: Path, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "some"
    code = labd(["export", "frames", str(trial_file), "-o", str(out), "--every", "3",
                 "--range", "0.02:0.1", "--json"])
    assert code == 0
    written = json.loads(capsys.readouterr().out)
    frames = exported(out)
    assert len(written) == len(frames)
    inside = [k for k in [*range(0, 10), *range(12, 30)]
              if 0.02 <= k * FRAME_PERIOD_NS / 1e9 <= 0.1]
    assert [f - 100 for f, _ in frames] == inside[::3]


def test_bad_arguments_are_named(trial_file: Path, tmp_path: Path,
                                 capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        labd(["export", "frames", str(trial_file), "-o", str(tmp_path), "--every", "0"])
    assert "--every: must be at least 1" in capsys.readouterr().err
    assert labd(["export", "frames", str(tmp_path / "none.mcap"), "-o", str(tmp_path)]) == \
        ExitCode.USAGE
    assert f"no such file: {(tmp_path / 'none.mcap').resolve()}" in capsys.readouterr().err


@pytest.mark.parametrize(("text", "expected"), [
    ("0.5:1.5", (0.5, 1.5)), (":2", (0.0, 2.0)), ("1:", (1.0, float("inf")))])
def test_time_ranges(text: str, expected: tuple[float, float]) -> None:
    assert time_range(text) == expected


@pytest.mark.parametrize("text", ["1", "a:b", "2:1", "-1:2"])
def test_bad_time_ranges(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError):
        time_range(text)
