"""MCAP metadata records: string→string maps, so every value is stored JSON-encoded.

A reader gets the original back with `{k: json.loads(v) for k, v in record.metadata.items()}`.
"""

from __future__ import annotations

import functools
import json
import platform
from importlib.metadata import PackageNotFoundError, version
from typing import Any, Final

RECIPE: Final = "labd.recipe"
CONFIG: Final = "labd.config"
CALIBRATION: Final = "labd.calibration"
VERSIONS: Final = "labd.versions"
CLOCK: Final = "labd.clock"
TRIAL: Final = "labd.trial"
RECOVERY: Final = "labd.recovery"
MODELS: Final = "labd.models"
"""The learned models' cards, by model name (the fields of `/model/eta` beside `analytic`)."""

_VERSIONED_PACKAGES: Final = ("labd", "mcap", "mcap-protobuf-support", "foxglove-schemas-protobuf",
                              "protobuf", "lz4", "numpy", "pydantic")


def encode(record: dict[str, Any], what: str) -> dict[str, str]:
    """JSON-encode each top-level value. Raises ValueError naming the key whose value is not
    JSON (NaN and infinity included: JSON has neither)."""
    encoded = {}
    for key, value in record.items():
        if not isinstance(key, str):
            raise ValueError(f"{what}: keys must be strings, got {key!r}")
        try:
            encoded[key] = json.dumps(value, allow_nan=False, separators=(",", ":"))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{what}.{key} is not JSON-serialisable: {exc}") from None
    return encoded


def decode(record: dict[str, str]) -> dict[str, Any]:
    """The inverse of `encode`."""
    return {key: json.loads(value) for key, value in record.items()}


def parse_json_object(text: str, what: str) -> dict[str, Any]:
    """Parse strict JSON (no NaN/Infinity) that must be an object."""
    def reject(constant: str) -> None:
        raise ValueError(f"{what} contains {constant}, which is not JSON")

    try:
        value = json.loads(text, parse_constant=reject)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{what} is not valid JSON: {exc}") from None
    if not isinstance(value, dict):
        raise ValueError(f"{what} must be a JSON object, got {type(value).__name__}")
    return value


@functools.cache  # reading package metadata touches the disk; the answer never changes
def software_versions() -> dict[str, str]:
    """The versions of Python and of the packages that shape the file."""
    versions = {"python": platform.python_version(), "platform": platform.platform()}
    for package in _VERSIONED_PACKAGES:
        try:
            versions[package] = version(package)
        except PackageNotFoundError:
            versions[package] = "not installed"
    return versions
