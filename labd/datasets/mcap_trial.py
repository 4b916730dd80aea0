"""One recorded trial (an MCAP file from `labd.recorder`) as series on the 4 ms grid.

The grid is the trial's own: sample k is setpoint k, at the time the model's prediction
(`/model/eta`, written one per sample from the first setpoint on) puts it, and it runs through
the settle time. The daemon stamps that prediction where the arm moves, its actuation delay
after the first setpoint (`labd.scheduler.actuation`), so the commanded acceleration and the
measured η are on the same motion. A recording made before labd measured that delay (its trial
row has no `details.actuation`) stamped it at the first setpoint: its grid is moved by the delay
measured here from its setpoints and feedback (`plans.delay.trial_delay`), or, when the motion
is too short for that, by the default of its recorded config, and a note says so. On it:

- `acc`, `s_cmd`, `v_cmd` are the `/robot/setpoint` messages, sample for sample (after the last
  setpoint the arm is at rest: a = v = 0, s held);
- `eta` is `/slosh/eta` (or, with `reextract`, the current extractor run on `/camera/image`)
  read linearly between the two frames around each sample, and only when both are valid frames
  with consecutive frame ids: a dropped or refused frame leaves the samples around it missing
  (NaN), never filled in;
- `s_fb` is `/robot/feedback`'s pose, projected on the flask axis from the start pose.

A trial is skipped, with its reason, when it did not finish `done`, when its measurement has
holes (too many missing samples, or a gap too long), or when a crash-recovered file lacks what
a dataset needs; what a recovered file was missing is said. A file that is not an MCAP, or is
truncated, is an error: `McapInputError`.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from numpy.typing import NDArray
from pydantic import ValidationError

from labd.config import DEFAULT_SERVO_LAG_S
from labd.datasets.splits import recipe_hash
from labd.datasets.trial import TrialInfo, TrialSeries
from labd.recorder import metadata, topics
from labd.vision.config import VisionConfig
from plans.delay import trial_delay
from plans.kinds import family_of, kind_of
from plans.models import Fluid, Tank
from plans.recipe import Limits, Recipe

FloatArray = NDArray[np.float64]

MCAP_MAGIC: Final = b"\x89MCAP0\r\n"


class McapInputError(ValueError):
    """The file cannot be read as a trial at all: not an MCAP, truncated, or not labd's."""


@dataclass(frozen=True)
class Quality:
    """When a measurement has holes: more than `max_missing` of the trial's samples missing,
    or a run of missing samples longer than `max_gap_s` (s)."""

    max_missing: float = 0.1
    max_gap_s: float = 0.1


DEFAULT_QUALITY: Final = Quality()


@dataclass(frozen=True)
class Extracted:
    """A trial ready for the dataset, with the setup it was recorded with."""

    trial: TrialSeries
    tank: Tank
    fluid: Fluid
    dt: float
    notes: tuple[str, ...] = ()
    bytes_read: int = 0


@dataclass(frozen=True)
class Skipped:
    """A trial left out: `reason` is "not done", "holes", "recovered, incomplete" or "no
    setpoints" (`labd.datasets.build` adds "unreadable file"); `detail` says more."""

    source: str
    reason: str
    detail: str
    notes: tuple[str, ...] = field(default=())
    bytes_read: int = 0


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        while block := f.read(1 << 20):
            digest.update(block)
    return digest.hexdigest()


def read_trial(path: str | Path, *, quality: Quality = DEFAULT_QUALITY, reextract: bool = False,
               vision: VisionConfig | None = None) -> Extracted | Skipped:
    """Read one trial file (see the module docstring). `vision` is the extractor's config for
    `reextract` (default: the one recorded in the file)."""
    path = Path(path)
    with path.open("rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise McapInputError(f"{path}: not an MCAP file (no MCAP magic at the start)")
        f.seek(0)
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
        except (McapError, ValueError, EOFError) as exc:
            raise McapInputError(f"{path}: truncated or damaged MCAP ({exc}); an unfinished "
                                 f"trial's .part is recovered by labd at start-up") from None
        if summary is None:
            raise McapInputError(f"{path}: truncated or damaged MCAP (no summary section); "
                                 f"an unfinished trial's .part is recovered by labd at start-up")
        records = {m.name: metadata.decode(m.metadata) for m in reader.iter_metadata()}
        wanted = [topics.ROBOT_SETPOINT, topics.ROBOT_FEEDBACK, topics.SLOSH_ETA,
                  topics.MODEL_ETA, topics.TRIAL_EVENT]
        if reextract:
            wanted.append(topics.CAMERA_IMAGE)
        messages: dict[str, list[tuple[int, Any]]] = {topic: [] for topic in wanted}
        try:
            for _, channel, message in reader.iter_messages(topics=wanted):
                if channel.topic == topics.CAMERA_IMAGE:
                    messages[channel.topic].append((message.log_time, message))
                else:
                    messages[channel.topic].append((message.log_time, json.loads(message.data)))
        except (McapError, ValueError, EOFError) as exc:
            raise McapInputError(f"{path}: damaged MCAP, reading stopped: {exc}") from None
    size = path.stat().st_size
    return _assemble(path, records, messages, quality, reextract, vision, size)


def _assemble(path: Path, records: dict[str, dict[str, Any]],
              messages: dict[str, list[tuple[int, Any]]], quality: Quality, reextract: bool,
              vision: VisionConfig | None, size: int) -> Extracted | Skipped:
    source = str(path)
    config = records.get(metadata.CONFIG)
    if config is None or metadata.RECIPE not in records:
        raise McapInputError(f"{path}: not a labd trial file (no {metadata.CONFIG} or "
                             f"{metadata.RECIPE} metadata)")
    notes = _recovery_notes(records, messages)
    tank, fluid = Tank.model_validate(config["tank"]), Fluid.model_validate(config["fluid"])
    limits = Limits.model_validate(config["limits"])
    try:
        recipe = Recipe.model_validate(records[metadata.RECIPE], context={"limits": limits})
    except ValidationError as exc:
        raise McapInputError(f"{path}: its recipe does not validate: {exc}") from None
    trial = records.get(metadata.TRIAL)
    if trial is None:
        return Skipped(source, "recovered, incomplete",
                       "no trial result (the run was interrupted)", notes, size)
    if trial.get("status") != "done":
        return Skipped(source, "not done", f"status {trial.get('status')!r}: "
                       f"{trial.get('error') or 'no error recorded'}", notes, size)
    setpoints = sorted((m for _, m in messages[topics.ROBOT_SETPOINT]), key=lambda m: m["seq"])
    if not setpoints:
        return Skipped(source, "no setpoints", "the file holds no /robot/setpoint", notes, size)
    seqs = np.array([m["seq"] for m in setpoints])
    if not np.array_equal(seqs, np.arange(seqs[0], seqs[0] + seqs.size)):
        return Skipped(source, "no setpoints", "setpoint sequence numbers are not contiguous",
                       notes, size)
    dt = limits.dt
    axis = np.asarray(config["robot"]["motion"]["axis"], dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    grid = _grid(messages, setpoints, recipe, dt)
    if "actuation" not in (trial.get("details") or {}):
        delay, how = _older_recording_delay(messages, setpoints, config, axis, dt)
        grid = grid + round(delay * 1e9)
        notes = (*notes, f"recorded before labd measured the actuation delay: aligned by "
                         f"{delay * 1e3:.1f} ms ({how})")
    n = grid.size
    acc, s_cmd, v_cmd = (_held([m[key] for m in setpoints], n, hold=key == "s")
                         for key in ("a", "s", "v"))
    frames = (_reextracted(messages[topics.CAMERA_IMAGE], vision or
                           VisionConfig.model_validate(config["vision"]), tank.length)
              if reextract else _frames(messages[topics.SLOSH_ETA]))
    frame_times, frame_ids, frame_eta, refused = frames
    eta = frames_on_grid(grid, frame_times, frame_ids, frame_eta)
    missing = ~np.isfinite(eta)
    longest = _longest_run(missing) * dt
    if missing.mean() > quality.max_missing or longest > quality.max_gap_s:
        return Skipped(source, "holes", f"{missing.mean():.1%} of samples missing, longest gap "
                       f"{longest:.3f} s (limits {quality.max_missing:.0%}, "
                       f"{quality.max_gap_s:g} s)", notes, size)
    s_fb = _feedback_on_grid(grid, messages[topics.ROBOT_FEEDBACK], setpoints[0]["pose"], axis)
    events = Counter(m["kind"] for _, m in messages[topics.TRIAL_EVENT])
    kind = kind_of(recipe)
    info = TrialInfo(
        name=recipe.name, recipe_hash=recipe_hash(recipe), kind=kind, family=family_of(kind),
        campaign=str(records.get(metadata.CLOCK, {}).get("campaign", "")), source=source,
        source_sha256=file_sha256(path), frame_drops=int(trial.get("frame_drops") or 0),
        vision_refusals=refused, faults=events.get("fault", 0))
    series = TrialSeries(acc=acc, s_cmd=s_cmd, v_cmd=v_cmd, s_fb=s_fb, eta=eta, info=info)
    return Extracted(series, tank, fluid, dt, notes, size)


def _recovery_notes(records: dict[str, dict[str, Any]],
                    messages: dict[str, list[tuple[int, Any]]]) -> tuple[str, ...]:
    recovery = records.get(metadata.RECOVERY)
    if recovery is None:
        return ()
    missing = [name for name in (metadata.TRIAL, metadata.CLOCK) if name not in records]
    empty = [topic for topic, found in messages.items() if not found]
    return (f"recovered from {recovery.get('source')} ({recovery.get('bytes_recovered')} of "
            f"{recovery.get('bytes_in_part')} bytes, stopped by {recovery.get('stopped_by')}); "
            f"missing: {', '.join(missing + empty) or 'nothing'}",)


def _grid(messages: dict[str, list[tuple[int, Any]]], setpoints: list[dict[str, Any]],
          recipe: Recipe, dt: float) -> NDArray[np.int64]:
    """Sample times (log time, ns): the model's prediction times when recorded, else the first
    setpoint's time plus k·dt, through the settle time."""
    model_times = np.array(sorted(t for t, _ in messages[topics.MODEL_ETA]), dtype=np.int64)
    if model_times.size >= len(setpoints):
        return model_times
    start = min(t for t, m in messages[topics.ROBOT_SETPOINT] if m["seq"] == setpoints[0]["seq"])
    count = len(setpoints) + round(recipe.settle_s / dt)
    return start + np.round(np.arange(count) * dt * 1e9).astype(np.int64)


def _older_recording_delay(messages: dict[str, list[tuple[int, Any]]],
                           setpoints: list[dict[str, Any]], config: dict[str, Any],
                           axis: FloatArray, dt: float) -> tuple[float, str]:
    """The actuation delay (s) of a trial recorded before the daemon measured it, and how it
    was found: from the file's setpoints and feedback, else the recorded config's default."""
    first_ns = min(t for t, m in messages[topics.ROBOT_SETPOINT]
                   if m["seq"] == setpoints[0]["seq"])
    times, s_fb = _feedback_along(messages[topics.ROBOT_FEEDBACK], setpoints[0]["pose"], axis)
    fit = trial_delay(first_ns, np.array([m["s"] for m in setpoints]), dt, times, s_fb)
    if fit is not None:
        return fit.delay_s, "measured from its setpoints and feedback"
    robot = config["robot"]
    if robot.get("actuation_delay_s") is not None:
        return float(robot["actuation_delay_s"]), "its robot.actuation_delay_s"
    return (robot["motion"]["buffer_depth"] * dt + DEFAULT_SERVO_LAG_S,
            "the default for its RTC buffer depth")


def _held(values: list[float], n: int, *, hold: bool) -> FloatArray:
    out = np.zeros(n)
    k = min(n, len(values))
    out[:k] = values[:k]
    if hold and k < n:
        out[k:] = values[k - 1]
    return out


Frames = tuple[NDArray[np.int64], NDArray[np.int64], FloatArray, int]
"""Frame log times (ns), frame ids, η (m, NaN when refused), and the count of refused fits."""


def _frames(eta_messages: list[tuple[int, Any]]) -> Frames:
    rows = sorted(eta_messages, key=lambda tm: tm[0])
    times = np.array([t for t, _ in rows], dtype=np.int64)
    ids = np.array([m["frame_id"] for _, m in rows], dtype=np.int64)
    eta = np.array([m["eta_m"] if m["ok"] and m.get("eta_m") is not None else np.nan
                    for _, m in rows], dtype=np.float64)
    return times, ids, eta, int(np.count_nonzero(~np.isfinite(eta)))


def _reextracted(images: list[tuple[int, Any]], vision: VisionConfig,
                 tank_length: float) -> Frames:
    """The current extractor over the recorded frames, in frame order."""
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

    from labd.vision.extractor import SurfaceExtractor

    extractor = SurfaceExtractor(vision, tank_length)
    times, ids, eta = [], [], []
    for t, message in sorted(images, key=lambda tm: tm[0]):
        image = RawImage()
        image.ParseFromString(message.data)
        pixels = np.frombuffer(image.data, dtype=np.uint8).reshape(image.height, image.step)
        fit = extractor.extract(pixels[:, : image.width])
        times.append(t)
        ids.append(message.sequence)
        eta.append(fit.eta_m if fit.ok else np.nan)
    values = np.array(eta, dtype=np.float64)
    return (np.array(times, dtype=np.int64), np.array(ids, dtype=np.int64), values,
            int(np.count_nonzero(~np.isfinite(values))))


def frames_on_grid(grid: NDArray[np.int64], times: NDArray[np.int64], ids: NDArray[np.int64],
                   eta: FloatArray) -> FloatArray:
    """η (m) at each grid time, linear between the frames on either side; NaN unless both are
    valid and consecutive (frame ids one apart), and outside the frames' span."""
    out = np.full(grid.size, np.nan)
    if times.size < 2:
        return out
    after = np.searchsorted(times, grid, side="right")
    inside = (after > 0) & (after < times.size)
    i1 = after[inside]
    i0 = i1 - 1
    weight = (grid[inside] - times[i0]) / (times[i1] - times[i0])
    value = (1.0 - weight) * eta[i0] + weight * eta[i1]
    value[ids[i1] - ids[i0] != 1] = np.nan  # NaN η of a refused frame carries through too
    out[inside] = value
    return out


def _longest_run(flags: NDArray[np.bool_]) -> int:
    if not flags.any():
        return 0
    edges = np.diff(np.concatenate([[0], flags.astype(np.int8), [0]]))
    return int((np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)).max())


def _feedback_on_grid(grid: NDArray[np.int64], feedback: list[tuple[int, Any]],
                      start_pose: dict[str, float], axis: FloatArray) -> FloatArray:
    """Feedback position along the axis (m) from the start pose, linear between messages and
    held beyond them."""
    if not feedback:
        return np.full(grid.size, np.nan)
    times, s = _feedback_along(feedback, start_pose, axis)
    return np.interp((grid - grid[0]) / 1e9, (times - grid[0]) / 1e9, s)


def _feedback_along(feedback: list[tuple[int, Any]], start_pose: dict[str, float],
                    axis: FloatArray) -> tuple[NDArray[np.int64], FloatArray]:
    """The feedback's log times (ns) and positions along the axis (m) from the start pose."""
    rows = sorted(feedback, key=lambda tm: tm[0])
    origin = np.array([start_pose["x_mm"], start_pose["y_mm"], start_pose["z_mm"]])
    times = np.array([t for t, _ in rows], dtype=np.int64)
    xyz = np.array([[m["pose"]["x_mm"], m["pose"]["y_mm"], m["pose"]["z_mm"]] for _, m in rows])
    return times, (xyz - origin) @ axis / 1000.0
