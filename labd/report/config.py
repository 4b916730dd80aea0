"""The `report` table of the config."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class ReportConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    on_campaign_end: bool = Field(
        default=True, description="write `report-<id>.html` beside a campaign's MCAP files "
                                  "when its last trial is recorded (in a child process)")
