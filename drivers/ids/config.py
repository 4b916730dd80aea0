"""The camera's configuration, one pydantic model the daemon's Settings embed as `camera`.

`driver` picks the frame source: the IDS peak camera (`ids`), a recording played back (`replay`)
or the digital twin's synthetic camera (`synthetic`). Units are SI (s, Hz) except the ROI, which is
in sensor pixels. Every field is validated here, so a bad value is refused before a device opens.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

FrameIds = tuple[Annotated[int, Field(ge=0)], ...]


class Roi(BaseModel):
    """A region of interest on the sensor, the window the camera reads out: top-left `x`, `y`
    and size `width` × `height` (sensor px). (The part of a frame the vision measures is
    `labd.vision.config.MeasuredRegion`.)"""

    model_config = ConfigDict(frozen=True, extra="forbid")

    x: int = Field(default=0, ge=0, description="left column (px)")
    y: int = Field(default=400, ge=0, description="top row (px)")
    width: int = Field(default=1920, ge=1, le=65_536, description="columns (px)")
    height: int = Field(default=400, ge=1, le=65_536, description="rows (px)")

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns), the numpy shape of a frame with this ROI."""
        return (self.height, self.width)


class TriggerMode(StrEnum):
    """How exposures start: the camera's own clock, a software command, or an input line."""

    FREE_RUN = "free_run"
    SOFTWARE = "software"
    HARDWARE = "hardware"


class ReplayConfig(BaseModel):
    """Where the file-backed mock reads frames, and how fast it plays them."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    path: Path | None = Field(default=None, description="an MCAP file or a folder of images")
    topic: str = Field(default="/camera/image", min_length=1, description="MCAP image topic")
    speed: float = Field(default=1.0, ge=0, le=1000, allow_inf_nan=False,
                         description="playback speed (1 = recorded rate, 0 = as fast as possible)")
    folder_rate: float = Field(default=180.0, gt=0, le=100_000, allow_inf_nan=False,
                               description="frame rate (Hz) given to an image folder's frames")
    loop: bool = Field(default=False, description="start again at the end instead of stopping")


class SyntheticConfig(BaseModel):
    """The synthetic camera: where the flask sits on the sensor, what the picture suffers from
    (noise, uneven light, droplets, a bright band, a meniscus), its drifting device clock, and
    frames it loses on purpose."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    realtime: bool = Field(default=True,
                           description="pace frames on the monotonic clock (False: as fast as "
                                       "possible, on a simulated clock)")
    pixel_size_m: float = Field(default=0.060 / 1920, gt=0, le=0.01, allow_inf_nan=False,
                                description="object-plane pixel size (m/px)")
    surface_row_px: float = Field(default=600.0, allow_inf_nan=False,
                                  description="sensor row of the resting surface at the centre")
    centre_column_px: float = Field(default=959.5, allow_inf_nan=False,
                                    description="sensor column of the tank centre")
    axis_sign: Literal[1, -1] = Field(default=1, description="+1: s grows with the image column")
    noise: bool = Field(default=True, description="add shot and read noise")
    electrons_per_dn: float = Field(default=40.0, gt=0, le=1e5, allow_inf_nan=False,
                                    description="conversion gain for shot noise (e⁻/DN)")
    read_noise_dn: float = Field(default=0.7, ge=0, le=64, allow_inf_nan=False,
                                 description="Gaussian read noise (DN rms)")
    light_falloff: float = Field(default=0.0, ge=0, lt=1, allow_inf_nan=False,
                                 description="backlight loss at the far ROI corner (fraction)")
    droplets: int = Field(default=0, ge=0, le=1000, description="droplets on the glass")
    bright_band: bool = Field(default=False, description="a bright band under the surface")
    meniscus: bool = Field(default=False,
                           description="draw a meniscus (exact renderer only: much slower)")
    exact: bool = Field(default=False,
                        description="draw every frame with the full renderer (slow) instead "
                                    "of the compositor")
    clock_drift_ppm: float = Field(default=40.0, ge=-1000, le=1000, allow_inf_nan=False,
                                   description="device clock rate error (parts per million)")
    clock_offset_s: float = Field(default=1234.5, ge=0, le=1e6, allow_inf_nan=False,
                                  description="device clock reading at start (s)")
    latch_jitter_s: float = Field(default=20e-6, ge=0, le=0.01, allow_inf_nan=False,
                                  description="host-side uncertainty of a timestamp latch (s)")
    drop_frames: FrameIds = Field(default=(), description="frame ids never delivered")
    incomplete_frames: FrameIds = Field(default=(),
                                               description="frame ids delivered incomplete")
    drop_probability: float = Field(default=0.0, ge=0, lt=1, allow_inf_nan=False,
                                    description="chance that any other frame is lost")
    seed: int = Field(default=0, ge=0, description="random seed for noise and random drops")


class CameraConfig(BaseModel):
    """Everything a frame source needs: which one, the sensor settings, and buffering."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    driver: Literal["ids", "replay", "synthetic"] = Field(
        default="synthetic", description="frame source implementation")
    serial: str | None = Field(default=None, min_length=1,
                               description="IDS camera serial number (None: the first camera)")
    roi: Roi = Roi()
    exposure_s: float = Field(default=0.002, gt=0, le=10.0, allow_inf_nan=False,
                              description="exposure time (s)")
    frame_rate: float = Field(default=180.0, gt=0, le=10_000, allow_inf_nan=False,
                              description="acquisition frame rate (Hz)")
    trigger: TriggerMode = TriggerMode.FREE_RUN
    trigger_line: str = Field(default="Line0", pattern=r"^Line[0-9]$",
                              description="input line for the hardware trigger")
    buffer_count: int = Field(default=16, ge=2, le=1024,
                              description="driver buffers announced to the data stream")
    queue_size: int = Field(default=64, ge=1, le=100_000,
                            description="frames held between the acquisition thread and asyncio")
    frame_timeout_s: float = Field(default=1.0, gt=0, le=60, allow_inf_nan=False,
                                   description="longest wait for one frame before it is an error")
    clock_latch_period_s: float = Field(default=0.5, gt=0, le=60, allow_inf_nan=False,
                                        description="how often the device clock is latched (s)")
    replay: ReplayConfig = ReplayConfig()
    synthetic: SyntheticConfig = SyntheticConfig()

    @model_validator(mode="after")
    def _exposure_fits_frame_period(self) -> CameraConfig:
        period = 1.0 / self.frame_rate
        if self.exposure_s > period:
            raise ValueError(
                f"exposure_s = {self.exposure_s} s is longer than the frame period "
                f"1/frame_rate = {period:.6g} s; lower the exposure or the frame rate"
            )
        if self.driver == "replay" and self.replay.path is None:
            raise ValueError("replay.path is required when driver = 'replay'")
        return self
