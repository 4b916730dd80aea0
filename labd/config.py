"""labd's configuration: TOML on disk, `LABD_…` environment overrides, validated by pydantic.

The file is `$LABD_CONFIG` if set, else `/etc/labd/labd.toml` if it exists; with neither, the
embedded defaults describe the simulation (example tank, emulated controller), so `labd` runs on
any machine. Nested keys are overridden with a double underscore: `LABD_TANK__LENGTH=0.07`.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from drivers.ids.config import CameraConfig, Roi, SyntheticConfig
from drivers.kawasaki.emulator.config import EmulatorConfig
from drivers.kawasaki.robot import RobotConfig
from drivers.twin.liquid import LiquidTruthConfig
from labd.api.sockets import ApiConfig
from labd.recorder.modes import ImageRecording
from labd.report.config import ReportConfig
from labd.scheduler.placement import RepositionConfig, Workspace
from labd.telemetry.config import MqttConfig
from labd.telemetry.live_config import LiveConfig
from labd.vision.config import QualityLimits, SubpixelTuning, VisionConfig
from plans.errors import InputFileError, describe
from plans.models import EXAMPLE_TANK, Fluid, MSDModel, Tank
from plans.recipe import Limits

SYSTEM_CONFIG = Path("/etc/labd/labd.toml")


class ModelConfig(BaseModel):
    """The analytical MSD model's parameters (seed §2.1), and a learned model to run beside it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    n_modes: int = Field(default=4, ge=1, le=64, description="antisymmetric modes kept")
    c1: float = Field(default=1.0, gt=0, allow_inf_nan=False, description="damping constant C1")
    n1: float = Field(default=0.3, allow_inf_nan=False, description="damping exponent n1")
    g: float = Field(default=9.81, gt=0, allow_inf_nan=False, description="gravity (m/s²)")
    learned: Path | None = Field(
        default=None, description="a learned model (.onnx, `labd model train`) whose η each "
        "trial records beside the analytic one; refused unless made for this tank, fluid and dt")


def _env_dir(variable: str, fallback: str) -> Path:
    # systemd's StateDirectory=/LogsDirectory= export these; a shell run falls back to ./…
    return Path(os.environ.get(variable, fallback).split(":")[0])


class PathsConfig(BaseModel):
    """Where labd keeps its journal (`state_dir/labd.db`) and its MCAP files (`data_dir`).

    Relative paths are resolved against the working directory when the config is loaded, so
    every path labd records (a trial's `file_path`, say) is absolute."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)

    state_dir: Path = Field(default_factory=lambda: _env_dir("STATE_DIRECTORY", "state"))
    data_dir: Path = Field(
        default_factory=lambda: _env_dir("STATE_DIRECTORY", "state") / "data")

    @field_validator("state_dir", "data_dir")
    @classmethod
    def _absolute(cls, path: Path) -> Path:
        return path.expanduser().resolve()


class RobotSection(BaseModel):
    """The arm: `driver = "emulator"` starts the controller emulator in-process on loopback;
    `"krnx"` drives a real F60 through the vendor's libkrnx and the AS command server."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    driver: Literal["emulator", "krnx"] = "emulator"
    controller_host: str = Field(default="127.0.0.1", min_length=1,
                                 description="F60 address (krnx driver)")
    command_port: int = Field(default=49200, ge=1, le=65535,
                              description="AS command server TCP port (krnx driver)")
    libkrnx: Path | None = Field(default=None, description="path of the vendor's libkrnx.so")
    rt_process: bool = Field(default=True,
                             description="stream from a child process with its own interpreter")
    home_pose_mm_deg: tuple[float, float, float, float, float, float] | None = Field(
        default=None, description="pose positions are measured from (XYZOAT mm/deg); "
                                  "None: the pose at start-up")
    actuation_delay_s: float | None = Field(
        default=None, ge=0, le=0.25, allow_inf_nan=False,
        description="how long after a setpoint is sent the arm follows it (s); a trial's "
                    "prediction is stamped with the delay its own recording measures, and "
                    "with this when it cannot; None: motion.buffer_depth × limits.dt + "
                    "DEFAULT_SERVO_LAG_S")
    motion: RobotConfig = RobotConfig()
    emulator: EmulatorConfig = EmulatorConfig()


DEFAULT_SERVO_LAG_S = 0.022
"""What the arm adds (s) to `buffer_depth` cycles of RTC FIFO, as measured on the twin: 54 ms
in all with its 8-sample FIFO, i.e. its servo's 2ζ/ω = 26.5 ms less the part of a cycle by which
the first sample waits less than the FIFO's full time. The lab's own is calibrated from
`labd results` (README, "Actuation delay")."""


class SchedulerConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    autostart: bool = Field(default=True, description="take queue items as soon as labd runs")
    workspace: Workspace = Workspace()
    reposition: RepositionConfig = RepositionConfig()


class RecorderConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    flush_interval_s: float = Field(default=0.1, gt=0, le=0.1, allow_inf_nan=False,
                                    description="longest wait before data reaches the file (s)")
    queue_mib: int = Field(default=512, ge=16, le=16384,
                           description="per-trial write backlog before messages are dropped")
    images: ImageRecording = ImageRecording()
    min_free_mib: int = Field(default=256, ge=0, le=1_048_576,
                              description="space left free on the data disk beyond the next "
                                          "trial's expected size; short of it the run pauses")


class DatasetsConfig(BaseModel):
    """Where `labd dataset build` reads trial files: a local process pool of `workers`, or the
    workers of the Dask distributed cluster at `scheduler`."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    scheduler: str | None = Field(default=None, pattern=r"^(tcp|tls)://[^\s]+:\d+$",
                                  description="Dask scheduler address, e.g. tcp://host:8786")
    workers: int = Field(default=2, ge=1, le=256, description="local pool processes")


class LogConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    level: Literal["debug", "info", "warning", "error"] = "info"
    json_lines: bool = Field(default=True, description="JSON for journald; False: console text")


SIM_CAMERA = CameraConfig(
    driver="synthetic", roi=Roi(x=0, y=400, width=640, height=400),
    synthetic=SyntheticConfig(pixel_size_m=1e-4, surface_row_px=600.0, centre_column_px=319.5))
"""The simulation's camera: 0.1 mm pixels, the 60 mm flask across 600 of 640 columns and ±20 mm
of wave height in 400 rows; small enough to keep the demo light on a 2-core machine."""


SIM_VISION = VisionConfig(
    pixel_size_m=1e-4,
    subpixel=SubpixelTuning(band_half_height=48),
    quality=QualityLimits(max_abs_slope=1.0, max_slope_stderr=1e-4))
"""Vision for the simulation's camera: a 48-row tracking band follows the fastest wall motion
(≈ 20 px per frame at 0.1 mm/px) and slopes up to 1 (η = ±30 mm) are credible. The flask spans
600 columns, not the lab's 1,900, and a line's slope error grows as width^-1.5, so the trusted
slope error is 1e-4 (η ± 3 µm), not the lab's 5e-5: the seed's classic pipeline, whose edges are
whole pixels, measures 7e-5 here."""


SIM_BUFFER_DEPTH = 8
"""RTC FIFO depth in simulation (32 ms). The emulator shares a machine, often a VM, whose
scheduler stalls any thread for tens of ms now and then; a deeper FIFO keeps such a stall from
starving the emulated servo. The lab config sets the seed's single-sample buffer."""


class Settings(BaseSettings):
    """Everything labd reads at start-up. Every value is validated; errors name the key."""

    model_config = SettingsConfigDict(
        env_prefix="LABD_", env_nested_delimiter="__", extra="forbid", frozen=True
    )

    station: str = Field(default="sim", min_length=1, pattern=r"^[A-Za-z0-9_-]+$",
                         description="station name used in MQTT topics and logs")
    tank: Tank = EXAMPLE_TANK
    fluid: Fluid = Fluid()
    model: ModelConfig = ModelConfig()
    limits: Limits = Limits()
    paths: PathsConfig = Field(default_factory=PathsConfig)
    robot: RobotSection = RobotSection()
    camera: CameraConfig = SIM_CAMERA
    vision: VisionConfig = SIM_VISION
    twin: LiquidTruthConfig = LiquidTruthConfig()
    scheduler: SchedulerConfig = SchedulerConfig()
    recorder: RecorderConfig = RecorderConfig()
    api: ApiConfig = ApiConfig()
    mqtt: MqttConfig = MqttConfig()
    datasets: DatasetsConfig = DatasetsConfig()
    report: ReportConfig = ReportConfig()
    live: LiveConfig = LiveConfig()
    log: LogConfig = LogConfig()

    @model_validator(mode="after")
    def _one_set_of_limits(self) -> Settings:
        # The stream layer re-checks against the same limits the submission was checked with.
        if self.robot.motion.limits != self.limits:
            motion = self.robot.motion.model_copy(update={"limits": self.limits})
            object.__setattr__(self, "robot", self.robot.model_copy(update={"motion": motion}))
        return self

    @property
    def simulated(self) -> bool:
        return self.robot.driver == "emulator"

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # The file's values arrive as init arguments; the environment must still win over them.
        return env_settings, init_settings

    def actuation_delay(self) -> float:
        """`robot.actuation_delay_s`, or its default: the RTC FIFO's time plus the servo lag."""
        if self.robot.actuation_delay_s is not None:
            return self.robot.actuation_delay_s
        return self.robot.motion.buffer_depth * self.limits.dt + DEFAULT_SERVO_LAG_S

    def msd_model(self) -> MSDModel:
        """The analytical model of the configured tank and fluid."""
        return MSDModel(tank=self.tank, fluid=self.fluid,
                        **self.model.model_dump(exclude={"learned"}))


def config_path(explicit: str | Path | None = None) -> Path | None:
    """The config file to read: the explicit one, `$LABD_CONFIG`, the system file, or none."""
    if explicit is not None:
        return Path(explicit)
    if env := os.environ.get("LABD_CONFIG"):
        return Path(env)
    return SYSTEM_CONFIG if SYSTEM_CONFIG.exists() else None


def _merged(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in override.items():
        out[key] = (_merged(out[key], value)
                    if isinstance(value, dict) and isinstance(out.get(key), dict) else value)
    return out


def _defaults() -> dict[str, Any]:
    """Every table's defaults as plain values: a file or a `LABD_…` variable that sets one key
    of a table is merged into them (pydantic would otherwise take the partial table as the
    whole one and miss its other keys)."""
    data: dict[str, Any] = {}
    for name, field in Settings.model_fields.items():
        default = field.get_default(call_default_factory=True)
        if isinstance(default, BaseModel):
            data[name] = default.model_dump(mode="json")
    return _merged(data, {"robot": {"motion": {"buffer_depth": SIM_BUFFER_DEPTH}}})


def load_settings(path: str | Path | None = None) -> Settings:
    """Read and validate the configuration (see the module docstring for where it comes from).

    Partial tables are merged with the defaults (`_defaults`). A file that is not TOML, or a
    value that fails validation, raises InputFileError naming the file and the line or key."""
    resolved = config_path(path)
    data = _defaults()
    if resolved is not None:
        with resolved.open("rb") as f:
            try:
                document = tomllib.load(f)
            except tomllib.TOMLDecodeError as exc:
                raise InputFileError(resolved, f"not valid TOML: {exc}") from None
        data = _merged(data, document)
    try:
        return Settings(**data)
    except ValidationError as exc:
        raise InputFileError(_sources(resolved), describe(exc)) from None


def _sources(file: Path | None) -> str:
    """What the settings were read from, for an error message."""
    variables = any(key.startswith("LABD_") and key != "LABD_CONFIG" for key in os.environ)
    if file is None:
        return "the LABD_… variables" if variables else "the built-in configuration"
    return f"{file} (with the LABD_… variables)" if variables else str(file)
