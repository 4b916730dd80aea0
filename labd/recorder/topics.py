"""The trial file's topics: one pydantic model per JSON topic, and the JSON Schema written for it.

The model is the boundary check (finite numbers, the right fields, nothing extra: NaN is not
JSON) and the schema is generated from the same model, so the file's schema always describes
what is in the file. Foxglove reads `jsonschema` schemas to list a topic's fields, and its parser
handles plain `type`/`properties` best, so the schema is flattened: nested models are inlined
rather than `$ref`-erenced, and optional fields are simply not `required` (a missing value is
left out of the message instead of written as `null`).

Units: the recipe coordinate s (m), v (m/s), a (m/s²) and η (m) are SI as everywhere in labd;
the robot pose is the Kawasaki XYZOAT the controller speaks (mm, deg), as docs/architecture.md
fixes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Final

from pydantic import BaseModel, ConfigDict, Field, JsonValue

CAMERA_IMAGE: Final = "/camera/image"
CAMERA_BAND: Final = "/camera/band"
CAMERA_BAND_GEOMETRY: Final = "/camera/band_geometry"
IMAGE_TOPICS: Final = (CAMERA_IMAGE, CAMERA_BAND)
ROBOT_SETPOINT: Final = "/robot/setpoint"
ROBOT_FEEDBACK: Final = "/robot/feedback"
SLOSH_ETA: Final = "/slosh/eta"
MODEL_ETA: Final = "/model/eta"
TRIAL_EVENT: Final = "/trial/event"


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class PoseXyzoat(_Message):
    """Tool pose in the robot base frame as the controller reports it: XYZ (mm), OAT (deg)."""

    x_mm: float
    y_mm: float
    z_mm: float
    o_deg: float
    a_deg: float
    t_deg: float


class Setpoint(_Message):
    """One 4 ms setpoint streamed to the controller."""

    seq: int = Field(ge=0, description="setpoint sequence number within the trial")
    s: float = Field(description="position along the flask axis (m)")
    v: float = Field(description="velocity along the flask axis (m/s)")
    a: float = Field(description="acceleration along the flask axis (m/s²)")
    pose: PoseXyzoat = Field(description="commanded Cartesian pose (mm, deg)")


class Feedback(_Message):
    """The controller's state as read back during streaming."""

    pose: PoseXyzoat = Field(description="actual Cartesian pose (mm, deg)")
    buffer_length: int = Field(ge=0, description="RTC buffer fill (setpoints)")
    rtc_switch: bool = Field(description="RTC mode is on")
    error_code: int = Field(description="controller error code, 0 when none")
    seq: int | None = Field(default=None, ge=0, description="last setpoint sent (seq)")


class SurfaceEta(_Message):
    """One frame's measured free surface (labd.vision's SurfaceFit plus its frame id).

    When the fit is not to be trusted `ok` is false and the numbers it could not measure are
    left out (JSON has no NaN)."""

    frame_id: int = Field(ge=0, description="camera frame id of the image measured")
    ok: bool = Field(description="the fit passed every quality gate")
    eta_m: float | None = Field(default=None, description="wave height at s = +L/2 (m)")
    theta_rad: float | None = Field(default=None, description="surface angle atan(slope) (rad)")
    slope: float | None = Field(default=None, description="surface slope dz/ds")
    residual_px: float | None = Field(default=None, ge=0, description="fit rms residual (px)")
    points_used: int = Field(ge=0, description="edge points kept by the fit")
    points_found: int | None = Field(default=None, ge=0, description="edge candidates found")
    coverage: float | None = Field(default=None, ge=0, le=1,
                                   description="share of columns with an edge")
    image_slope: float | None = Field(default=None,
                                      description="line slope in the ROI (rows/column)")
    intercept_px: float | None = Field(default=None, description="line row at ROI column 0 (px)")
    level_m: float | None = Field(default=None, description="surface height at the ROI centre (m)")
    method: str | None = Field(default=None, description="edge method used")
    reason: str | None = Field(default=None, description="why the fit was rejected")


class BandGeometry(_Message):
    """Where a `/camera/band` image was cut (recording mode `band`, `labd.recorder.modes`):
    band pixel (k, x) is frame pixel (first_row(x) + k, x), first_row(x) =
    clip(round(image_slope·x + intercept_px) − half_height_px, 0, frame_height − band rows)."""

    frame_id: int = Field(ge=0, description="camera frame id of the band (its sequence)")
    image_slope: float = Field(description="surface line slope in the frame (rows/column)")
    intercept_px: float = Field(description="surface line row at frame column 0 (px)")
    half_height_px: int = Field(ge=0, description="rows kept each side of the line")
    frame_width: int = Field(ge=1, description="the whole frame's columns (px)")
    frame_height: int = Field(ge=1, description="the whole frame's rows (px)")


class ModelEta(_Message):
    """The models' predicted η (m) at the wall, one field per model."""

    model_config = ConfigDict(extra="allow")
    __pydantic_extra__: dict[str, float] = Field(init=False)

    analytic: float = Field(description="analytical MSD model prediction (m)")
    enhanced: float | None = Field(default=None, description="enhanced model prediction (m)")


class TrialEventKind(StrEnum):
    STARTED = "started"
    MOTION_DONE = "motion_done"
    SETTLED = "settled"
    ABORTED = "aborted"
    FAULT = "fault"  # something failed without stopping the motion (the camera, say)
    FINISHED = "finished"


class TrialEvent(_Message):
    """A milestone of the trial, with free-form JSON detail."""

    kind: TrialEventKind
    detail: dict[str, JsonValue] = Field(default_factory=dict, description="what happened")


@dataclass(frozen=True)
class JsonTopic:
    """A JSON topic: its name, the model that checks its messages, and the schema's name."""

    topic: str
    model: type[_Message]
    schema_name: str

    def schema_json(self) -> bytes:
        """The topic's JSON Schema (Foxglove-friendly: flat, no `$ref`, no `anyOf`)."""
        schema = flatten_schema(self.model.model_json_schema())
        schema["title"] = self.schema_name
        return json.dumps(schema, separators=(",", ":")).encode()

    def validate(self, payload: dict[str, Any]) -> _Message:
        """Check one message; the ValidationError names the topic's field that is wrong."""
        return self.model.model_validate(payload)


JSON_TOPICS: Final[tuple[JsonTopic, ...]] = (
    JsonTopic(ROBOT_SETPOINT, Setpoint, "labd.Setpoint"),
    JsonTopic(ROBOT_FEEDBACK, Feedback, "labd.Feedback"),
    JsonTopic(SLOSH_ETA, SurfaceEta, "labd.SurfaceEta"),
    JsonTopic(MODEL_ETA, ModelEta, "labd.ModelEta"),
    JsonTopic(TRIAL_EVENT, TrialEvent, "labd.TrialEvent"),
    JsonTopic(CAMERA_BAND_GEOMETRY, BandGeometry, "labd.BandGeometry"),
)
JSON_TOPIC_BY_NAME: Final = {spec.topic: spec for spec in JSON_TOPICS}
ALL_TOPICS: Final = (*IMAGE_TOPICS, *(spec.topic for spec in JSON_TOPICS))


def flatten_schema(schema: dict[str, Any]) -> dict[str, Any]:
    """Inline `$ref`s from `$defs`, and turn `anyOf: [X, null]` (pydantic's Optional) into X.

    Optional values are dropped from messages rather than written as null, so the non-null
    branch alone describes every message; `default: null` goes too."""
    definitions = schema.get("$defs", {})

    def resolve(node: Any) -> Any:
        if isinstance(node, list):
            return [resolve(item) for item in node]
        if not isinstance(node, dict):
            return node
        if "$ref" in node:
            name = node["$ref"].rsplit("/", 1)[-1]
            merged = {**definitions[name], **{k: v for k, v in node.items() if k != "$ref"}}
            return resolve(merged)
        if "anyOf" in node:
            branches = [b for b in node["anyOf"] if b != {"type": "null"}]
            if len(branches) == 1:
                rest = {k: v for k, v in node.items() if k not in ("anyOf", "default")}
                return resolve({**branches[0], **rest})
        return {k: resolve(v) for k, v in node.items() if k != "$defs"}

    return resolve(schema)
