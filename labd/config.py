"""labd's configuration: TOML on disk, `LABD_…` environment overrides, validated by pydantic.

The file is `$LABD_CONFIG` if set, else `/etc/labd/labd.toml` if it exists; with neither, the
embedded defaults describe the simulation (example tank, emulated controller), so `labd` runs on
any machine. Nested keys are overridden with a double underscore: `LABD_TANK__LENGTH=0.07`.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from plans.models import EXAMPLE_TANK, Fluid, MSDModel, Tank
from plans.recipe import Limits

SYSTEM_CONFIG = Path("/etc/labd/labd.toml")


class ModelConfig(BaseModel):
    """The analytical MSD model's parameters (seed §2.1)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    n_modes: int = Field(default=4, ge=1, le=64, description="antisymmetric modes kept")
    c1: float = Field(default=1.0, gt=0, allow_inf_nan=False, description="damping constant C1")
    n1: float = Field(default=0.3, allow_inf_nan=False, description="damping exponent n1")
    g: float = Field(default=9.81, gt=0, allow_inf_nan=False, description="gravity (m/s²)")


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

    def msd_model(self) -> MSDModel:
        """The analytical model of the configured tank and fluid."""
        return MSDModel(tank=self.tank, fluid=self.fluid, **self.model.model_dump())


def config_path(explicit: str | Path | None = None) -> Path | None:
    """The config file to read: the explicit one, `$LABD_CONFIG`, the system file, or none."""
    if explicit is not None:
        return Path(explicit)
    if env := os.environ.get("LABD_CONFIG"):
        return Path(env)
    return SYSTEM_CONFIG if SYSTEM_CONFIG.exists() else None


def load_settings(path: str | Path | None = None) -> Settings:
    """Read and validate the configuration (see the module docstring for where it comes from)."""
    resolved = config_path(path)
    data: dict[str, Any] = {}
    if resolved is not None:
        with resolved.open("rb") as f:
            data = tomllib.load(f)
    return Settings(**data)
