"""One trial's MCAP file, read back for the report with the official mcap reader.

Everything is on the trial's own time axis: seconds from its first setpoint (the start of the
motion), so η, the models and the robot line up. Lengths in m, velocity m/s, acceleration m/s².
A file that is gone, or that cannot be read, is not an error here: it becomes a `TrialFile` whose
`state` says so, so a report over a night with one bad file still gets written.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader
from numpy.typing import NDArray

from labd.recorder import metadata, topics
from labd.recorder.naming import RECOVERED_SUFFIX

FloatArray = NDArray[np.float64]


class FileState(StrEnum):
    RECORDED = "recorded"        # closed normally
    RECOVERED = "recovered"      # rebuilt from a `.part` a crash left behind
    MISSING = "missing"          # the journal names it, the disk does not have it
    UNREADABLE = "unreadable"    # there, but the reader refused it
    NOT_RECORDED = "not recorded"  # the trial never opened a file (it failed before motion)


@dataclass(frozen=True)
class Series:
    """Samples `t` (s from the first setpoint) and their values, both 1-D."""

    t: FloatArray
    y: FloatArray

    @classmethod
    def empty(cls) -> Series:
        return cls(np.zeros(0), np.zeros(0))

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class PeakFrame:
    """The stored camera frame nearest the measured η's peak (the peak's own frame when it was
    kept whole), with that frame's fitted surface line (frame px)."""

    t: float
    frame_id: int
    image: NDArray[np.uint8]
    image_slope: float | None
    intercept_px: float | None
    eta_m: float


@dataclass(frozen=True)
class Event:
    t: float
    kind: str
    detail: dict[str, Any]


@dataclass
class TrialFile:
    """What the report needs from one trial file; every series may be empty."""

    path: Path | None
    state: FileState
    note: str = ""
    trial_row: dict[str, Any] = field(default_factory=dict)
    recipe: dict[str, Any] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    recovery: dict[str, Any] = field(default_factory=dict)
    clock: dict[str, Any] = field(default_factory=dict)
    eta: Series = field(default_factory=Series.empty)
    models: dict[str, Series] = field(default_factory=dict)
    setpoint: dict[str, Series] = field(default_factory=dict)
    feedback: dict[str, Series] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)
    peak: PeakFrame | None = None
    t0_ns: int = 0

    @property
    def readable(self) -> bool:
        return self.state in (FileState.RECORDED, FileState.RECOVERED)


def read_trial_file(path: str | Path | None) -> TrialFile:
    """Read `path` (None: the trial has no file). Never raises for a missing or broken file."""
    if path is None:
        return TrialFile(None, FileState.NOT_RECORDED)
    path = Path(path)
    if not path.is_file():
        return TrialFile(path, FileState.MISSING, note=f"{path} is not on disk")
    try:
        return _read(path)
    except Exception as exc:  # a damaged file must not stop the report; it says what broke
        return TrialFile(path, FileState.UNREADABLE, note=f"{type(exc).__name__}: {exc}")


_JSON_TOPICS = [spec.topic for spec in topics.JSON_TOPICS]


def _read(path: Path) -> TrialFile:
    with path.open("rb") as stream:
        reader = make_reader(stream)
        records = {record.name: metadata.decode(record.metadata)
                   for record in reader.iter_metadata()}
        columns: dict[str, list[tuple[int, dict[str, Any]]]] = {t: [] for t in _JSON_TOPICS}
        # In file order (the writer's), sorted per topic below: merging the chunks by log time
        # costs the reader more than decompressing them.
        for _schema, channel, message in reader.iter_messages(topics=_JSON_TOPICS,
                                                              log_time_order=False):
            columns[channel.topic].append((message.log_time, json.loads(message.data)))
        for rows in columns.values():
            rows.sort(key=lambda row: row[0])
        recovered = metadata.RECOVERY in records or path.name.endswith(RECOVERED_SUFFIX)
        trial = TrialFile(path, FileState.RECOVERED if recovered else FileState.RECORDED,
                          trial_row=records.get(metadata.TRIAL, {}),
                          recipe=records.get(metadata.RECIPE, {}),
                          config=records.get(metadata.CONFIG, {}),
                          recovery=records.get(metadata.RECOVERY, {}),
                          clock=records.get(metadata.CLOCK, {}))
        if recovered:
            trial.note = _recovery_note(trial.recovery)
        _fill_series(trial, columns)
        trial.peak = _peak_frame(reader, trial, columns[topics.SLOSH_ETA])
    return trial


def _recovery_note(recovery: dict[str, Any]) -> str:
    if not recovery:
        return "recovered after a crash"
    kept = sum(recovery.get("messages", {}).values())
    return (f"recovered after a crash from {recovery.get('source', 'a .part file')}: "
            f"{kept} messages kept, {recovery.get('bytes_recovered', '?')} of "
            f"{recovery.get('bytes_in_part', '?')} bytes; stopped by "
            f"{recovery.get('stopped_by', 'end of data')}")


def _fill_series(trial: TrialFile, columns: dict[str, list[tuple[int, dict[str, Any]]]]) -> None:
    setpoints = columns[topics.ROBOT_SETPOINT]
    firsts = [rows[0][0] for rows in columns.values() if rows]
    trial.t0_ns = setpoints[0][0] if setpoints else min(firsts, default=0)

    def seconds(rows: list[tuple[int, dict[str, Any]]]) -> FloatArray:
        return (np.array([t for t, _ in rows], dtype=np.int64) - trial.t0_ns) / 1e9

    ok = [(t, m) for t, m in columns[topics.SLOSH_ETA] if m.get("ok") and "eta_m" in m]
    trial.eta = Series(seconds(ok), np.array([m["eta_m"] for _, m in ok], dtype=float))
    predictions = columns[topics.MODEL_ETA]
    names = list(dict.fromkeys(k for _, m in predictions for k in m))
    for name in names:
        rows = [(t, m) for t, m in predictions if isinstance(m.get(name), int | float)]
        trial.models[name] = Series(seconds(rows), np.array([m[name] for _, m in rows], float))
    if setpoints:
        t = seconds(setpoints)
        for key in ("s", "v", "a"):
            trial.setpoint[key] = Series(t, np.array([m[key] for _, m in setpoints], float))
        trial.feedback = _feedback_motion(setpoints, columns[topics.ROBOT_FEEDBACK], trial.t0_ns)
    trial.events = [Event((t - trial.t0_ns) / 1e9, m["kind"], m.get("detail", {}))
                    for t, m in columns[topics.TRIAL_EVENT]]


def _xyz(message: dict[str, Any]) -> FloatArray:
    pose = message["pose"]
    return np.array([pose["x_mm"], pose["y_mm"], pose["z_mm"]], dtype=float) / 1e3


FEEDBACK_DT_S = 0.004
"""The grid the fed-back position is put on before it is differentiated (the controller cycle)."""
SMOOTHING_SAMPLES = 5
"""Moving-average width (samples, 20 ms) applied to each derivative: read-backs arrive a few to a
cycle, and a plain difference of their stamps turns that into spikes of tens of m/s²."""


def _feedback_motion(setpoints: list[tuple[int, dict[str, Any]]],
                     feedback: list[tuple[int, dict[str, Any]]], t0_ns: int) -> dict[str, Series]:
    """The fed-back s, v, a: the actual pose projected on the motion axis, put on the 4 ms grid,
    then differentiated and smoothed over 20 ms.

    The axis is read off the commanded poses themselves (start + s·axis), so no config is
    needed; a trial that never moved has no axis and no fed-back motion."""
    if len(feedback) < 3:
        return {}
    s = np.array([m["s"] for _, m in setpoints], dtype=float)
    positions = np.array([_xyz(m) for _, m in setpoints])
    far = int(np.argmax(np.abs(s - s[0])))
    if abs(s[far] - s[0]) < 1e-6:
        return {}
    axis = (positions[far] - positions[0]) / (s[far] - s[0])
    axis /= np.linalg.norm(axis)
    t = (np.array([ts for ts, _ in feedback], dtype=np.int64) - t0_ns) / 1e9
    actual = s[0] + (np.array([_xyz(m) for _, m in feedback]) - positions[0]) @ axis
    unique = np.concatenate([[True], np.diff(t) > 0])  # one value per instant
    t, actual = t[unique], actual[unique]
    if len(t) < 3:
        return {}
    grid = t[0] + FEEDBACK_DT_S * np.arange(int((t[-1] - t[0]) / FEEDBACK_DT_S + 1e-9) + 1)
    position = np.interp(grid, t, actual)
    velocity = _smoothed(np.gradient(position, FEEDBACK_DT_S))
    acceleration = _smoothed(np.gradient(velocity, FEEDBACK_DT_S))
    return {"s": Series(grid, position), "v": Series(grid, velocity),
            "a": Series(grid, acceleration)}


def _smoothed(values: FloatArray) -> FloatArray:
    if len(values) < SMOOTHING_SAMPLES:
        return values
    kernel = np.ones(SMOOTHING_SAMPLES) / SMOOTHING_SAMPLES
    padded = np.pad(values, SMOOTHING_SAMPLES // 2, mode="edge")
    return np.convolve(padded, kernel, mode="valid")


PEAK_SEARCH_NS = 100_000_000
"""How far from the peak of |η| a stored frame may be (ns): in `band` or `decimate` recording
mode not every frame is kept whole, so the report shows the nearest one that is."""


def _peak_frame(reader: Any, trial: TrialFile,
                etas: list[tuple[int, dict[str, Any]]]) -> PeakFrame | None:
    ok = {t: m for t, m in etas if m.get("ok") and "eta_m" in m}
    if not ok:
        return None
    peak_time = max(ok, key=lambda t: abs(ok[t]["eta_m"]))
    best: tuple[int, Any] | None = None
    for _schema, _channel, message in reader.iter_messages(
            topics=[topics.CAMERA_IMAGE], starting_at=peak_time - PEAK_SEARCH_NS,
            ending_at=peak_time + PEAK_SEARCH_NS):
        distance = abs(message.log_time - peak_time)
        if message.log_time in ok and (best is None or distance < best[0]):
            best = (distance, message)
    if best is None:
        return None
    message = best[1]
    fit = ok[message.log_time]
    image = RawImage()
    image.ParseFromString(message.data)
    pixels = np.frombuffer(image.data, dtype=np.uint8)
    pixels = pixels.reshape(image.height, image.step)[:, :image.width]
    return PeakFrame(t=(message.log_time - trial.t0_ns) / 1e9, frame_id=fit["frame_id"],
                     image=pixels, image_slope=fit.get("image_slope"),
                     intercept_px=fit.get("intercept_px"), eta_m=fit["eta_m"])
