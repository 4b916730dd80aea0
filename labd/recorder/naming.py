"""Where a trial's file goes and what it is called at each stage of its life.

`<data_dir>/<campaign>/<UTC time>_<seq>_<recipe>.mcap`, written as `….mcap.part` and renamed
when finished; a `.part` recovered after a crash becomes `….recovered.mcap` (still a `.mcap`,
so every tool opens it, and the name says it was not closed normally).
"""

from __future__ import annotations

import re
from datetime import UTC, datetime
from pathlib import Path
from typing import Final

PART_SUFFIX: Final = ".mcap.part"
FINAL_SUFFIX: Final = ".mcap"
RECOVERED_SUFFIX: Final = ".recovered.mcap"
RECOVERING_SUFFIX: Final = ".recovering"
_MAX_NAME = 80
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


def safe_name(text: str, what: str) -> str:
    """`text` as one portable path component: runs of anything but letters, digits, `.`, `_`
    and `-` become `-`, and it is cut to 80 characters. Raises if nothing usable is left."""
    cleaned = _UNSAFE.sub("-", text).strip("-.")[:_MAX_NAME].rstrip("-.")
    if not cleaned:
        raise ValueError(f"{what} {text!r} has no usable characters for a file name")
    return cleaned


def utc_stamp(wall_ns: int) -> str:
    """Sortable UTC time with milliseconds, e.g. `20261213T035351.123Z`."""
    seconds, remainder_ns = divmod(wall_ns, 10**9)  # integers: no float rounding of the ms
    moment = datetime.fromtimestamp(seconds, tz=UTC)
    return moment.strftime("%Y%m%dT%H%M%S.") + f"{remainder_ns // 10**6:03d}Z"


def trial_stem(wall_ns: int, seq: int, recipe_name: str) -> str:
    """The file name without suffix: UTC time, the trial's sequence number, the recipe."""
    if seq < 0:
        raise ValueError(f"seq must be ≥ 0, got {seq}")
    return f"{utc_stamp(wall_ns)}_{seq:04d}_{safe_name(recipe_name, 'recipe name')}"


def campaign_dir(data_dir: Path, campaign: str) -> Path:
    return data_dir / safe_name(campaign, "campaign")


def part_path(final_path: Path) -> Path:
    """`x.mcap` → `x.mcap.part`."""
    return final_path.with_name(final_path.name + ".part")


def recovered_path(part: Path) -> Path:
    """`x.mcap.part` → `x.recovered.mcap`."""
    return part.with_name(part.name.removesuffix(PART_SUFFIX) + RECOVERED_SUFFIX)


def recovering_path(part: Path) -> Path:
    """The scratch file a recovery writes before renaming it into place."""
    return part.with_name(part.name.removesuffix(PART_SUFFIX) + RECOVERING_SUFFIX)
