"""A recorded campaign for the report's tests and benchmark, written by labd's own recorder and
journal: real MCAP files (lz4, indexed, with the daemon's schemas and metadata) and a real
SQLite journal, filled without a robot so a 50-trial night takes seconds, not an hour.

The "liquid" is the MSD model with a heavier damping (c1 = 1.4) and 0.05 mm of noise; the
prediction is the default analytic model, and a second model ("gru") plays a learned one (its
η in `/model/eta`, its figures nested in the result's `metrics`, as the daemon records them). The
camera frame is a backlit flask: bright above the surface line, dark below, so the line the
report draws over it can be checked against the image.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from labd.journal import Journal, TrialResult
from labd.recorder import Recorder
from labd.recorder.naming import part_path
from labd.recorder.recovery import recover_part
from labd.recorder.trial import Tap
from plans.campaign import Campaign, CampaignPolicy
from plans.models.msd import EXAMPLE_TANK, MSDModel
from plans.recipe import Recipe
from plans.validation import masked_metrics

EXAMPLES = Path(__file__).resolve().parents[1] / "recipes" / "examples"
RECIPES = ("trapezoid-1200ms.json", "trapezoid-1200ms-zv.json", "trapezoid-1200ms-zv-ts.json",
           "scurve-928ms.json", "optimal-time-5mm.json", "optimal-slosh-1332ms.json")
FPS = 180.0
PIXEL_M = 1e-4
BRIGHT, DARK = 210, 35
LEARNED_META = {  # what plans.ocp.learned adds to a recipe's meta (three iterations, one refused)
    "learned_model": {"name": "gru", "architecture": "gru", "source": "gru.onnx"},
    "learned_method": "sequential convex programming with a trust region",
    "learned_converged": True,
    "learned_iterations": [
        {"stage": "slosh", "index": 0, "duration_s": 1.3, "learned_peak_m": 0.0062,
         "accepted": True, "detail": {}},
        {"stage": "slosh", "index": 1, "duration_s": 1.3, "learned_peak_m": 0.0071,
         "accepted": False, "detail": {}},
        {"stage": "slosh", "index": 2, "duration_s": 1.3, "learned_peak_m": 0.0051,
         "accepted": True, "detail": {}}],
    "predicted_peaks_m": {"analytic": 0.0049, "gru": 0.0051},
}


@dataclass
class Recorded:
    root: Path
    campaign: str
    files: list[Path] = field(default_factory=list)
    missing: list[Path] = field(default_factory=list)
    recovered: list[Path] = field(default_factory=list)

    @property
    def state_dir(self) -> Path:
        return self.root / "state"

    @property
    def data_dir(self) -> Path:
        return self.root / "data"


def frame(eta_m: float, shape: tuple[int, int]) -> tuple[np.ndarray, float, float]:
    """A Mono8 frame with the surface at η at the right wall; (image, image_slope, intercept)."""
    height, width = shape
    slope = eta_m / (0.5 * (width - 1) * PIXEL_M)  # dz/ds of the tilted surface, both in px
    image_slope = -slope  # rows grow downwards
    intercept = height / 2 - image_slope * (width - 1) / 2
    line = intercept + image_slope * np.arange(width)
    image = np.where(np.arange(height)[:, None] < line[None, :], BRIGHT, DARK).astype(np.uint8)
    return image, float(image_slope), float(intercept)


def write_campaign(root: Path, trials: int, *, name: str = "night",
                   image_shape: tuple[int, int] = (100, 320), missing: tuple[int, ...] = (),
                   crashed: tuple[int, ...] = (), failed: tuple[int, ...] = (),
                   learned: tuple[int, ...] = (), tap: Tap | None = None) -> Recorded:
    """`trials` trial runs of the example recipes in turn. Indices (0-based) in `missing` lose
    their file after the run, those in `crashed` are left as a `.part` and recovered (as the
    daemon does at start-up), those in `failed` stop half-way with an error, those in `learned`
    carry the meta of a recipe planned on a learned model (`plans.ocp.learned`). `tap` is the
    recorder's (the live view's `offer`)."""
    recipes = [Recipe.load(EXAMPLES / RECIPES[i % len(RECIPES)]) for i in range(trials)]
    for i in learned:
        recipes[i] = recipes[i].model_copy(update={"meta": {**recipes[i].meta, **LEARNED_META}})
    out = Recorded(root, name)
    predicted_model = MSDModel(tank=EXAMPLE_TANK)
    liquid = MSDModel(tank=EXAMPLE_TANK, c1=1.4)
    rng = np.random.default_rng(7)
    with Journal.in_state_dir(out.state_dir) as journal:
        journal.add_campaign(Campaign(name=name, recipes=recipes,
                                      policy=CampaignPolicy(retry={"max_attempts": 1})))
        recorder = Recorder(out.data_dir, tap=tap)
        for index, recipe in enumerate(recipes):
            claimed = journal.claim_next()
            assert claimed is not None
            is_failed = index in failed
            started_at = time.time()
            recording = recorder.open_trial(name, claimed.item_id, recipe.file_stem,
                                            recipe_json=recipe.to_json(), config={},
                                            calibration=None)
            row = _record(recording, recipe, predicted_model, liquid, rng, image_shape,
                          is_failed)
            row.update(started_at=started_at, finished_at=time.time())
            path = recording.finish(row, row["status"]).result(timeout=60)
            if index in crashed:  # the daemon died here and restarted (max_attempts 1: no retry)
                path = _crash(path)
                out.recovered.append(path)
                [interrupted] = journal.recover()
                journal.set_result_file(interrupted.result_id, str(path))
            else:
                journal.finish(claimed.item_id, TrialResult(**{**row, "file_path": str(path)}))
            if index in missing:
                path.unlink()
                out.missing.append(path)
            out.files.append(path)
    return out


def _crash(path: Path) -> Path:
    """What a crash two thirds into the trial leaves (the file cut mid-record, no summary, as
    a `.part`), recovered as the daemon does at start-up; the recovered file's path."""
    data = path.read_bytes()
    part = part_path(path)
    part.write_bytes(data[: len(data) * 2 // 3])
    path.unlink()
    return recover_part(part)


def _record(recording, recipe: Recipe, predicted_model: MSDModel, liquid: MSDModel,  # type: ignore[no-untyped-def]
            rng: np.random.Generator, image_shape: tuple[int, int],
            failed: bool) -> dict:
    s, v, a = recipe.arrays
    dt = recipe.dt
    sent = len(a) // 2 if failed else len(a)
    settle = 0 if failed else round(recipe.settle_s / dt)
    acc = np.concatenate([a[:sent], np.zeros(settle)])
    truth = liquid.simulate(acc, dt)
    prediction = predicted_model.simulate(acc, dt)
    learned = 0.6 * prediction + 0.4 * truth
    t0 = time.monotonic_ns()
    step_ns = round(dt * 1e9)
    recording.event(t0, "started", recipe=recipe.name)
    for i in range(sent):
        t = t0 + i * step_ns
        pose = {"x_mm": 300.0 + s[i] * 1e3, "y_mm": 0.0, "z_mm": 250.0, "o_deg": 0.0,
                "a_deg": 180.0, "t_deg": 0.0}
        recording.setpoint(t, {"seq": i, "s": float(s[i]), "v": float(v[i]), "a": float(a[i]),
                               "pose": pose})
        lag = s[max(i - 3, 0)]
        recording.feedback(t, {"pose": {**pose, "x_mm": 300.0 + lag * 1e3}, "buffer_length": 8,
                               "rtc_switch": True, "error_code": 0, "seq": i})
    end_ns = t0 + (len(acc) - 1) * step_ns
    recording.event(t0 + sent * step_ns, "aborted" if failed else "motion_done")
    for i in range(len(acc)):
        recording.model_eta(t0 + i * step_ns, {"analytic": float(prediction[i]),
                                               "gru": float(learned[i])})
    grid_t = np.arange(len(acc)) * dt
    frame_times = np.arange(0.0, grid_t[-1], 1.0 / FPS)
    measured = np.interp(frame_times, grid_t, truth) + rng.normal(0, 5e-5, frame_times.size)
    for frame_id, (t_s, eta) in enumerate(zip(frame_times, measured, strict=True)):
        t = t0 + round(t_s * 1e9)
        image, image_slope, intercept = frame(float(eta), image_shape)
        recording.image(t, frame_id, image)
        recording.eta(t, {"frame_id": frame_id, "ok": True, "eta_m": float(eta),
                          "slope": float(-image_slope), "image_slope": image_slope,
                          "intercept_px": intercept, "points_used": image_shape[1]})
    recording.event(end_ns, "finished", status="failed" if failed else "done")
    on_grid = np.interp(grid_t, frame_times, measured)
    mask = np.ones_like(on_grid, dtype=bool)
    metrics: dict = {k: float(v[0]) for k, v in masked_metrics(on_grid, prediction, mask).items()}
    metrics["gru"] = {k: float(v[0]) for k, v in masked_metrics(on_grid, learned, mask).items()}
    return {"status": "failed" if failed else "done",
            "error": "RTC switch dropped: E-stop (simulated)" if failed else None,
            "peak_eta_measured_m": float(np.max(np.abs(measured))),
            "peak_eta_predicted_m": float(np.max(np.abs(prediction))),
            "metrics": {} if failed else metrics, "frame_drops": 0 if failed else 1,
            "stream_jitter_p99_s": 2e-4 + 1e-5 * len(recipe.name),
            "details": json.loads(json.dumps({"frames": int(frame_times.size),
                                              "settle": {"mode": "camera", "waited_s": 1.5},
                                              "mirrored": False}))}
