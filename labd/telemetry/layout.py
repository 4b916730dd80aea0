"""The Foxglove layout shipped with labd: a trial file (or the live view) ready to read.

The camera image; η measured against every model's prediction; the commanded setpoint against
the fed-back pose; the commanded s, v, a; the trial's events. It is built here from the topic
names the recorder uses (`labd.recorder.topics`) with the `foxglove.layouts` types of the
foxglove-sdk, and written to `LAYOUT_FILE`, the file the README tells people to import; a test
checks that file is what this module builds and that every path exists in a recorded file.

Poses are plotted per Cartesian axis (mm) because the motion axis is configuration
(`robot.motion.axis`, +y by default): the moving coordinate shows setpoint and feedback apart.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Final

import foxglove.layouts as fl

from labd.recorder import topics

LAYOUT_FILE: Final = Path(__file__).with_name("foxglove-layout.json")
MODELS: Final = ("analytic",)
"""Model fields the layout plots; learned models appear under their own names in
`/model/eta` and can be added in Foxglove with one click."""


def _plot(title: str, series: list[tuple[str, str]]) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=path, label=label, timestamp_method="receiveTime")
               for path, label in series]))


def build_layout() -> fl.Layout:
    eta = _plot("η at the wall (m): measured against predicted",
                [(f"{topics.SLOSH_ETA}.eta_m", "measured η"),
                 *((f"{topics.MODEL_ETA}.{name}", f"predicted η ({name})") for name in MODELS)])
    pose = _plot("setpoint against feedback (mm)",
                 [(f"{source}.pose.{axis}_mm", f"{label} {axis}")
                  for axis in ("x", "y", "z")
                  for source, label in ((topics.ROBOT_SETPOINT, "setpoint"),
                                        (topics.ROBOT_FEEDBACK, "feedback"))])
    motion = _plot("commanded s (m), v (m/s), a (m/s²)",
                   [(f"{topics.ROBOT_SETPOINT}.{key}", key) for key in ("s", "v", "a")])
    events = fl.StateTransitionsPanel(title="trial events", config=fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(value=f"{topics.TRIAL_EVENT}.kind",
                                         label="event")]))
    raw_events = fl.RawMessagesPanel(title="last trial event", config=fl.RawMessagesConfig(
        topic_path=topics.TRIAL_EVENT, expansion="all"))
    image = fl.ImagePanel(title="camera", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic=topics.CAMERA_IMAGE)))
    return fl.Layout(content=fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=1, content=image),
            fl.SplitItem(proportion=1, content=eta)])),
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=1, content=pose),
            fl.SplitItem(proportion=1, content=motion)])),
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(proportion=2, content=events),
            fl.SplitItem(proportion=1, content=raw_events)])),
    ]))


def layout_json() -> str:
    """The layout as the file holds it (indented, so a diff of it reads)."""
    return json.dumps(json.loads(build_layout().to_json()), indent=2, ensure_ascii=False) + "\n"


def referenced_paths(layout: dict) -> list[str]:  # type: ignore[type-arg]
    """Every topic path the layout reads: plot and state series values, raw-message topics,
    image topics."""
    found: list[str] = []

    def walk(node: object) -> None:
        if isinstance(node, list):
            for item in node:
                walk(item)
        elif isinstance(node, dict):
            for key, value in node.items():
                if key in ("value", "topicPath", "imageTopic") and isinstance(value, str):
                    found.append(value)
                else:
                    walk(value)

    walk(layout)
    return found


def problems_against(mcap_path: Path, layout: dict | None = None) -> list[str]:  # type: ignore[type-arg]
    """What in `layout` (default: the shipped file) a recorded trial file does not have: a
    topic with no channel, a field its JSON Schema does not define, an image topic that is not
    a `foxglove.RawImage`, or a topic with no message. Empty: the layout fits the file."""
    from mcap.reader import make_reader  # the daemon never needs the reader for this

    layout = layout if layout is not None else json.loads(LAYOUT_FILE.read_text("utf-8"))
    with Path(mcap_path).open("rb") as stream:
        summary = make_reader(stream).get_summary()
    if summary is None:
        return [f"{mcap_path} has no summary section"]
    by_topic = {channel.topic: channel for channel in summary.channels.values()}
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    out = []
    for path in referenced_paths(layout):
        topic, _, field = path.partition(".")
        channel = by_topic.get(topic)
        if channel is None:
            out.append(f"{path}: no channel {topic!r} in the file")
            continue
        if not counts.get(channel.id):
            out.append(f"{path}: {topic} has no message in the file")
        schema = summary.schemas[channel.schema_id]
        if not field:
            continue
        if schema.encoding != "jsonschema":
            out.append(f"{path}: {topic} is {schema.encoding} {schema.name}, not JSON")
            continue
        node = json.loads(schema.data)
        for part in field.split("."):
            node = node.get("properties", {}).get(part)
            if node is None:
                out.append(f"{path}: {schema.name} has no field {field!r}")
                break
    image_topics = [p for p in referenced_paths(layout) if "." not in p and p in by_topic]
    for topic in image_topics:
        schema = summary.schemas[by_topic[topic].schema_id]
        if topic == topics.CAMERA_IMAGE and schema.name != "foxglove.RawImage":
            out.append(f"{topic}: schema {schema.name}, expected foxglove.RawImage")
    return out


if __name__ == "__main__":  # python -m labd.telemetry.layout: rewrite the shipped file
    LAYOUT_FILE.write_text(layout_json(), encoding="utf-8")
    print(LAYOUT_FILE)
