"""The shipped Foxglove layout: it is what `labd.telemetry.layout` builds, and every topic and
field it reads exists (with messages) in a trial file written by labd's recorder."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from labd.telemetry.layout import LAYOUT_FILE, layout_json, problems_against, referenced_paths
from tests.report_campaign import write_campaign


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_campaign(tmp_path_factory.mktemp("layout"), 1).files[0]


def test_the_shipped_file_is_the_built_layout() -> None:
    assert LAYOUT_FILE.read_text("utf-8") == layout_json(), (
        "rewrite it: python -m labd.telemetry.layout")


def test_it_shows_the_image_eta_setpoint_feedback_and_events() -> None:
    paths = referenced_paths(json.loads(LAYOUT_FILE.read_text("utf-8")))
    assert "/camera/image" in paths
    assert {"/slosh/eta.eta_m", "/model/eta.analytic"} <= set(paths)
    assert {"/robot/setpoint.pose.y_mm", "/robot/feedback.pose.y_mm"} <= set(paths)
    assert "/trial/event.kind" in paths and "/trial/event" in paths


def test_every_path_exists_in_a_recorded_file(recorded: Path) -> None:
    assert problems_against(recorded) == []


def test_a_wrong_path_is_reported(recorded: Path) -> None:
    layout = json.loads(LAYOUT_FILE.read_text("utf-8"))
    layout["content"]["items"][0]["content"]["items"][1]["content"]["config"]["paths"][0][
        "value"] = "/slosh/eta.height"
    layout["content"]["items"][0]["content"]["items"][0]["content"]["config"]["imageMode"][
        "imageTopic"] = "/camera/raw"
    assert problems_against(recorded, layout) == [
        "/camera/raw: no channel '/camera/raw' in the file",
        "/slosh/eta.height: labd.SurfaceEta has no field 'height'"]
