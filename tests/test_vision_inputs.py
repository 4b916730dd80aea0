"""Bad input at the vision boundary: clear errors that name the problem; and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from drivers.twin import RenderSpec, render_frame
from labd.cli import main
from labd.vision import FrameError, MeasuredRegion, SurfaceExtractor, VisionConfig

GOOD = np.full((400, 1920), 100, dtype=np.uint8)


@pytest.mark.parametrize(("frame", "message"), [
    (GOOD.astype(np.uint16), "uint8"),
    (GOOD.astype(np.float32), "uint8"),
    (np.zeros((400, 1920, 3), dtype=np.uint8), "2-D"),
    (np.zeros((0, 1920), dtype=np.uint8), "empty"),
    (GOOD.tolist(), "numpy array"),
    (np.zeros((10, 1920), dtype=np.uint8), "too small"),
])
def test_frames_the_pipeline_cannot_take(frame: object, message: str) -> None:
    with pytest.raises(FrameError, match=message):
        SurfaceExtractor().extract(frame)  # type: ignore[arg-type]


def test_roi_outside_the_frame() -> None:
    config = VisionConfig(roi=MeasuredRegion(x=100, y=0, width=1900, height=400))
    with pytest.raises(FrameError, match=r"roi x=100.*outside the 1920×400 frame"):
        SurfaceExtractor(config).extract(GOOD)


@pytest.mark.parametrize("roi", [
    {"x": 0, "y": 0, "width": 0, "height": 10},
    {"x": -1, "y": 0, "width": 10, "height": 10},
    {"x": 0, "y": 0, "width": 10, "height": 0},
])
def test_empty_or_negative_roi_is_refused(roi: dict[str, int]) -> None:
    with pytest.raises(ValidationError, match=r"width|height|x"):
        VisionConfig(roi=roi)


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValidationError, match="column_bin"):
        VisionConfig(subpixel={"column_bin": 8, "column_step": 4})
    with pytest.raises(ValidationError, match="axis_sign"):
        VisionConfig(axis_sign=0)
    with pytest.raises(ValidationError, match="method"):
        VisionConfig(method="hough")
    with pytest.raises(ValidationError, match="extra"):
        VisionConfig(exposure=2)
    with pytest.raises(ValueError, match="tank_length"):
        SurfaceExtractor(tank_length=0.0)


def test_flat_field_of_the_wrong_size_is_refused() -> None:
    extractor = SurfaceExtractor(flat_field=np.ones((100, 100)))
    with pytest.raises(FrameError, match="flat field"):
        extractor.extract(GOOD)
    with pytest.raises(FrameError, match="positive"):
        SurfaceExtractor(flat_field=np.zeros((400, 1920)))


@given(st.text(max_size=40))
def test_roi_parser_accepts_only_four_integers(text: str) -> None:
    try:
        roi = MeasuredRegion.parse(text)
    except (ValueError, ValidationError):
        return
    assert [roi.x, roi.y, roi.width, roi.height] == [int(p) for p in text.split(",")]


@given(st.tuples(st.integers(0, 5000), st.integers(0, 5000), st.integers(1, 5000),
                 st.integers(1, 5000)))
def test_roi_round_trips_through_its_text(values: tuple[int, int, int, int]) -> None:
    roi = MeasuredRegion.parse(",".join(map(str, values)))
    assert (roi.x, roi.y, roi.width, roi.height) == values


def write_frame(path: Path, eta_m: float, seed: int) -> float:
    image, truth = render_frame(RenderSpec(), eta_m, np.random.default_rng(seed))
    cv2.imwrite(str(path), image)
    return truth.eta_m


def test_cli_prints_one_json_line_per_image(tmp_path: Path, capsys) -> None:
    etas = [write_frame(tmp_path / f"f{i}.png", eta, i) for i, eta in enumerate((-0.002, 0.001))]
    code = main(["vision", "extract", str(tmp_path / "f0.png"), str(tmp_path / "f1.png"),
                 "--tank-length", "0.06"])
    assert code == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [row["image"] for row in rows] == [str(tmp_path / "f0.png"), str(tmp_path / "f1.png")]
    for row, eta in zip(rows, etas, strict=True):
        assert row["ok"] is True and row["method"] == "subpixel"
        assert row["eta_m"] == pytest.approx(eta, abs=1e-6)


def test_cli_classic_with_roi_and_a_bad_image(tmp_path: Path, capsys) -> None:
    eta = write_frame(tmp_path / "f.png", 0.0015, 3)
    big = np.full((500, 2000), 30, dtype=np.uint8)
    big[50:450, 40:1960] = cv2.imread(str(tmp_path / "f.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(tmp_path / "big.png"), big)
    cv2.imwrite(str(tmp_path / "colour.png"), np.zeros((50, 50, 3), dtype=np.uint8))
    (tmp_path / "junk.png").write_text("not an image")
    code = main(["vision", "extract", str(tmp_path / "big.png"), str(tmp_path / "colour.png"),
                 str(tmp_path / "junk.png"), "--method", "classic", "--roi", "40,50,1920,400"])
    assert code == 1
    good, colour, junk = (json.loads(line) for line in capsys.readouterr().out.splitlines())
    assert good["ok"] is True and good["method"] == "classic"
    assert good["eta_m"] == pytest.approx(eta, abs=2e-6)
    assert colour["ok"] is False and "Mono8" in colour["error"]
    assert junk["ok"] is False and "not a readable image" in junk["error"]


def test_cli_refuses_a_malformed_roi(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["vision", "extract", "x.png", "--roi", "1,2,3"])
    assert "roi must be X,Y,W,H (four integers)" in capsys.readouterr().err
