"""The camera's configuration sequence, run against the recorded U3-3160CP node map."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError
from test_ids_fakes import RecordedNodeMap

from drivers.ids.config import CameraConfig, Roi, TriggerMode
from drivers.ids.nodemap import CameraConfigError, configure_nodes, probe_latch
from drivers.ids.source import FrameRateUnreachableError


def test_default_config_runs_the_whole_sequence_in_order() -> None:
    nodes = RecordedNodeMap()
    nodes.values["OffsetY"] = 8  # left over from another program; the user set clears it
    settings = configure_nodes(nodes, CameraConfig(driver="ids"))
    writes = nodes.writes()
    order = [name for name, _ in writes]
    assert writes[:3] == [("TLParamsLocked", 0), ("UserSetSelector", "Default"),
                          ("UserSetLoad", None)]
    assert order.index("PixelFormat") < order.index("Width")
    # Offsets go to zero before the size changes, and take their value after it.
    assert writes[order.index("Width") - 2:order.index("Width")] == [("OffsetX", 0),
                                                                      ("OffsetY", 0)]
    assert order.index("Height") < len(order) - 1 - order[::-1].index("OffsetY")
    assert order.index("ExposureTime") < order.index("AcquisitionFrameRate")
    assert nodes.values["PixelFormat"] == "Mono8"
    assert nodes.values["ExposureTime"] == 2000.0
    assert nodes.values["AcquisitionFrameRate"] == 180.0
    assert nodes.values["TriggerMode"] == "Off"
    assert settings.roi == Roi(x=0, y=400, width=1920, height=400)
    assert settings.exposure_s == pytest.approx(0.002)
    assert settings.frame_rate == 180.0
    assert settings.max_frame_rate == pytest.approx(1 / (1 / (165.3 * 1216) * 416), rel=1e-9)


def test_full_frame_at_180_fps_names_the_reachable_maximum() -> None:
    config = CameraConfig(driver="ids", roi=Roi(x=0, y=0, width=1920, height=1200))
    with pytest.raises(FrameRateUnreachableError, match=r"maximum is 165\.30 fps") as info:
        configure_nodes(RecordedNodeMap(), config)
    assert "frame_rate = 180" in str(info.value) and "1920×1200" in str(info.value)
    assert info.value.max_hz == pytest.approx(165.3)


@pytest.mark.parametrize(("roi", "message"), [
    (Roi(x=0, y=400, width=1917, height=400),
     r"roi\.width = 1917 px .* 16 px step .* 1904 or 1920"),
    (Roi(x=0, y=400, width=1920, height=401), r"roi\.height = 401 px .* 2 px step"),
    (Roi(x=8, y=400, width=1904, height=400), r"roi\.x = 8 px .* 16 px step"),
    (Roi(x=32, y=400, width=1904, height=400), r"roi\.x = 32 px puts the ROI past"),
    (Roi(x=0, y=1000, width=1920, height=400), r"roi\.y = 1000 px puts the ROI past"),
    (Roi(x=0, y=0, width=128, height=400), r"roi\.width = 128 px is outside .* 256…1920"),
])
def test_bad_roi_is_refused_before_anything_is_written(roi: Roi, message: str) -> None:
    nodes = RecordedNodeMap()
    with pytest.raises(CameraConfigError, match=message):
        configure_nodes(nodes, CameraConfig(driver="ids", roi=roi))
    assert nodes.log == []


def test_a_long_exposure_first_lowers_the_rate_that_caps_it() -> None:
    # A camera left at 165 fps (and without a Default user set to reset it) caps the exposure
    # at about 6 ms; a 12 ms exposure must lower the rate first, then set 50 fps.
    nodes = RecordedNodeMap()
    nodes.values["AcquisitionFrameRate"] = 165.0
    nodes.enumerations = {**nodes.enumerations, "UserSetSelector": ("UserSet0",)}
    config = CameraConfig(driver="ids", exposure_s=0.012, frame_rate=50.0)
    settings = configure_nodes(nodes, config)
    assert settings.exposure_s == pytest.approx(0.012)
    assert settings.frame_rate == 50.0
    assert ("AcquisitionFrameRate", 1.0) in nodes.writes()


@pytest.mark.parametrize(("mode", "expected"), [
    (TriggerMode.FREE_RUN, {"TriggerMode": "Off"}),
    (TriggerMode.SOFTWARE, {"TriggerMode": "On", "TriggerSource": "Software"}),
    (TriggerMode.HARDWARE, {"TriggerMode": "On", "TriggerSource": "Line2",
                            "TriggerActivation": "RisingEdge"}),
])
def test_trigger_modes(mode: TriggerMode, expected: dict[str, str]) -> None:
    nodes = RecordedNodeMap()
    configure_nodes(nodes, CameraConfig(driver="ids", trigger=mode, trigger_line="Line2"))
    assert nodes.values["TriggerSelector"] == "ExposureStart"
    for name, value in expected.items():
        assert nodes.values[name] == value


def test_an_absent_trigger_line_lists_the_ones_there_are() -> None:
    config = CameraConfig(driver="ids", trigger=TriggerMode.HARDWARE, trigger_line="Line7")
    with pytest.raises(CameraConfigError, match=r"'Line7' is not available.*Line0, Line2"):
        configure_nodes(RecordedNodeMap(), config)


def test_latch_probing_finds_sfnc_then_gev_then_nothing() -> None:
    ticks = iter([8_000, 16_000])
    sfnc = probe_latch(RecordedNodeMap(latch="sfnc", device_clock=lambda: next(ticks)))
    assert sfnc is not None and sfnc.command == "TimestampLatch" and sfnc.ns_per_tick == 1.0
    gev_nodes = RecordedNodeMap(latch="gev", device_clock=lambda: 800)
    gev = probe_latch(gev_nodes)
    assert gev is not None and gev.command == "GevTimestampControlLatch"
    assert gev.read(gev_nodes) == 800  # 100 ticks of 8 ns
    assert probe_latch(RecordedNodeMap(latch=None)) is None


@settings(max_examples=150, deadline=None)
@given(x=st.integers(0, 2000), y=st.integers(0, 1300), width=st.integers(1, 2100),
       height=st.integers(1, 1300))
def test_any_roi_is_applied_exactly_or_refused_untouched(x: int, y: int, width: int,
                                                         height: int) -> None:
    nodes = RecordedNodeMap()
    config = CameraConfig(driver="ids", roi=Roi(x=x, y=y, width=width, height=height),
                          frame_rate=30.0)
    try:
        settings = configure_nodes(nodes, config)
    except CameraConfigError as exc:
        assert nodes.log == []
        assert str(exc).startswith(("roi.x", "roi.y", "roi.width", "roi.height"))
        return
    assert settings.roi == config.roi
    assert (nodes.values["OffsetX"], nodes.values["OffsetY"]) == (x, y)
    assert x + width <= 1920 and y + height <= 1200
    assert width % 16 == 0 and height % 2 == 0 and x % 16 == 0 and y % 2 == 0


@settings(max_examples=150, deadline=None)
@given(exposure=st.floats(1e-6, 0.1), rate=st.floats(0.5, 2000))
def test_camera_config_either_fits_exposure_in_the_frame_period_or_says_so(
        exposure: float, rate: float) -> None:
    try:
        config = CameraConfig(exposure_s=exposure, frame_rate=rate)
    except ValidationError as exc:
        assert "exposure_s" in str(exc)
        assert exposure > 1 / rate
        return
    assert config.exposure_s <= 1 / config.frame_rate
