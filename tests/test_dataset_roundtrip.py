"""The round trip: a campaign through the simulated daemon, then `labd dataset build` on its
MCAP files, checked sample for sample against the messages read with the official reader; the
same recipes through `dataset synth`; `labd results` against figures recomputed from the files;
the pool and a Dask LocalCluster against the single-process build; and bad input.

The daemon runs once for the module (a few trials, about a minute on a loaded machine).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from drivers.twin.liquid import LiquidTruth
from labd.cli import main
from labd.config import Settings
from labd.datasets.format import SERIES, TRIAL_COUNTS, TRIAL_TEXT
from labd.datasets.splits import recipe_hash
from labd.journal import Journal
from labd.journal.results import trial_lines
from labd.recorder import metadata
from labd.recorder.recovery import recover_part
from labd.recorder.topics import MODEL_ETA, ROBOT_FEEDBACK, ROBOT_SETPOINT, SLOSH_ETA
from plans import profiles
from plans.campaign import CampaignPolicy, SettleRule
from plans.metrics import compare
from plans.recipe import Recipe
from tests.daemon_helpers import item_states, running, wait_for

pytestmark = pytest.mark.slow

FINAL = {"done", "failed", "aborted", "interrupted"}
# Keep every trial: on a loaded 2-core VM the synthetic camera drops most frames at times.
LENIENT = ["--max-missing", "1", "--max-gap", "60"]
DROPPED = (150, 151, 152, 400, 401)  # frame ids the synthetic camera never delivers


def _recipes() -> list[Recipe]:
    return [profiles.cycloidal(0.1, 0.6, name="rt-cyc", settle_s=0.8),
            profiles.trapezoid(0.12, 0.8, name="rt-trap", settle_s=0.8),
            profiles.harmonic(-0.12, 0.8, name="rt-harm", settle_s=0.8)]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    folder = tmp_path_factory.mktemp("roundtrip")
    # The liquid is let settle well (0.2 mm) so that each trial starts from rest, as the twin's
    # truth is re-run from rest below.
    policy = CampaignPolicy(alternate=False, settle=SettleRule(
        mode="camera", threshold_m=0.0002, hold_s=0.5, timeout_s=60.0))
    drops = json.dumps(list(DROPPED))
    with running(folder, LABD_CAMERA__SYNTHETIC__DROP_FRAMES=drops) as (daemon, client):
        added = client.add(recipes=_recipes(), name="rt", policy=policy)
        ids = added["item_ids"]  # the wait below takes minutes on a loaded VM
        wait_for(lambda: set(item_states(client, ids)) <= FINAL, 600, "the campaign", daemon)
        details = [client.call("queue.get", {"id": i}) for i in ids]
    assert [d["item"]["state"] for d in details] == ["done"] * 3, details
    assert not any(d["results"][-1]["details"]["mirrored"] for d in details)
    yield {"folder": folder, "data": folder / "data", "state": folder / "state",
           "files": [Path(d["results"][-1]["file_path"]) for d in details],
           "results": [d["results"][-1] for d in details]}


def _messages(path: Path) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    out: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(
                topics=[ROBOT_SETPOINT, ROBOT_FEEDBACK, SLOSH_ETA, MODEL_ETA]):
            out.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    return out


def _read(path: Path) -> dict[str, Any]:
    with h5py.File(path, "r") as f:
        out: dict[str, Any] = {name: f[name][...] for name in SERIES}
        out.update({key: f["trials"][key].asstr()[...].tolist() for key in TRIAL_TEXT})
        out.update({key: f["trials"][key][...] for key in TRIAL_COUNTS})
        out["attrs"] = dict(f.attrs)
    return out


@pytest.fixture(scope="module")
def built(recorded: dict[str, Any]) -> dict[str, Any]:
    out = recorded["folder"] / "built.h5"
    assert main(["dataset", "build", str(recorded["data"]), "-o", str(out), "--workers", "1",
                 *LENIENT]) == 0
    return _read(out)


def test_acc_and_eta_match_the_mcap_messages_sample_for_sample(recorded, built) -> None:
    order = np.argsort([str(p) for p in recorded["files"]])  # build sorts its inputs
    files = [recorded["files"][i] for i in order]
    assert built["source"] == [str(p) for p in files]
    saw_a_gap = False
    for row, path in enumerate(files):
        messages = _messages(path)
        setpoints = [m for _, m in messages[ROBOT_SETPOINT]]
        m = len(setpoints)
        grid = np.array([t for t, _ in messages[MODEL_ETA]])
        n = int(built["n_valid"][row])
        assert n == min(grid.size, 1500)
        np.testing.assert_array_equal(built["acc"][row, :m],
                                      np.float32([s["a"] for s in setpoints]))
        np.testing.assert_array_equal(built["s_cmd"][row, :m],
                                      np.float32([s["s"] for s in setpoints]))
        np.testing.assert_array_equal(built["v_cmd"][row, :m],
                                      np.float32([s["v"] for s in setpoints]))
        assert not built["acc"][row, m:].any() and not built["mask"][row, n:].any()
        analytic = np.array([v["analytic"] for _, v in messages[MODEL_ETA]])
        np.testing.assert_allclose(built["eta_model"][row, :n], analytic[:n], atol=1e-8)
        # η: between the two frames around each sample, only when both are valid and
        # consecutive; recomputed here sample by sample.
        frames = sorted(messages[SLOSH_ETA], key=lambda tm: tm[0])
        for k in range(n):
            after = next((i for i, (t, _) in enumerate(frames) if t > grid[k]), None)
            if after is None or after == 0:
                assert not built["mask"][row, k]
                continue
            (t0, f0), (t1, f1) = frames[after - 1], frames[after]
            valid = f0["ok"] and f1["ok"] and f1["frame_id"] - f0["frame_id"] == 1
            assert built["mask"][row, k] == valid, (path.name, k)
            if valid:
                w = (grid[k] - t0) / (t1 - t0)
                expected = (1 - w) * f0["eta_m"] + w * f1["eta_m"]
                assert built["eta"][row, k] == pytest.approx(expected, abs=1e-7)
            else:
                assert built["eta"][row, k] == 0.0
                saw_a_gap |= f1["frame_id"] - f0["frame_id"] > 1
    assert saw_a_gap, "no trial had dropped frames; the test lost its point"


def test_eta_follows_the_twins_truth_within_the_vision_error(recorded, built) -> None:
    """The exact truth is not in the file. The daemon compares every frame with it (the
    trial's `vision_error_rms_m`), and the dataset's η is those frames read linearly between
    neighbours (checked sample for sample above), so the dataset's error is the vision's plus
    the interpolation's, bounded by the frames' curvature, |η''|·Δt²/8 for Δt = 1/180 s: in
    RMS that is below the vision's own error."""
    order = np.argsort([str(p) for p in recorded["files"]])
    for row, index in enumerate(order):
        assert recorded["results"][index]["details"]["vision_error_rms_m"] < 2e-5
        frames = sorted((t, m["frame_id"], m["eta_m"])
                        for t, m in _messages(recorded["files"][index])[SLOSH_ETA] if m["ok"])
        t = np.array([f[0] for f in frames]) / 1e9
        ids = np.array([f[1] for f in frames])
        eta = np.array([f[2] for f in frames])
        run = (ids[2:] - ids[:-2]) == 2  # three consecutive frames
        curvature = np.abs(np.diff(eta, 2))[run] / ((t[2:] - t[:-2])[run] / 2) ** 2  # m/s²
        interpolation = curvature * (1 / 180) ** 2 / 8  # linear interpolation's error bound (m)
        assert interpolation.size > 0
        assert np.sqrt(np.mean(interpolation**2)) < 2e-5  # as small as the vision's error
        assert np.count_nonzero(built["mask"][row]) > 0


def test_synth_on_the_same_recipes_gives_the_same_acc(recorded, built, tmp_path: Path) -> None:
    folder = tmp_path / "camp"
    (folder / "r").mkdir(parents=True)
    lines = ['name = "rt"']
    order = np.argsort([str(p) for p in recorded["files"]])
    recipes = {r.name: r for r in _recipes()}
    names = [built["name"][row] for row in range(len(order))]
    for name in names:
        recipes[name].save(folder / "r" / f"{name}.json")
        lines += ["[[trial]]", f'recipe = "r/{name}.json"']
    (folder / "c.toml").write_text("\n".join(lines) + "\n")
    out = tmp_path / "synth.h5"
    assert main(["dataset", "synth", "--campaign", str(folder / "c.toml"), "-o", str(out)]) == 0
    synth = _read(out)
    np.testing.assert_array_equal(synth["acc"], built["acc"])
    np.testing.assert_array_equal(synth["s_cmd"], built["s_cmd"])
    assert synth["recipe_hash"] == built["recipe_hash"]
    assert synth["recipe_hash"] == [recipe_hash(recipes[n]) for n in names]
    kinds = {"rt-cyc": "cycloidal", "rt-trap": "trapezoid", "rt-harm": "harmonic"}
    assert synth["kind"] == built["kind"] == [kinds[n] for n in names]


def test_results_equal_the_figures_recomputed_from_the_files(recorded, capsys) -> None:
    assert main(["results", "rt", "--state-dir", str(recorded["state"]), "--format",
                 "json"]) == 0
    listed = {line["file"]: line for line in json.loads(capsys.readouterr().out)["trials"]}
    for path in recorded["files"]:
        messages = _messages(path)
        line = listed[str(path)]
        times = np.array([t for t, _ in messages[MODEL_ETA]])
        predicted = np.array([v["analytic"] for _, v in messages[MODEL_ETA]])
        frames = [(t, m["eta_m"]) for t, m in messages[SLOSH_ETA] if m["ok"]]
        t_frames = np.array([t for t, _ in frames])
        measured = np.array([e for _, e in frames])
        inside = (t_frames >= times[0]) & (t_frames <= times[-1])
        at = np.interp((t_frames[inside] - times[0]) / 1e9, (times - times[0]) / 1e9, predicted)
        figures = compare(measured[inside], at)
        assert line["mae_m"] == pytest.approx(figures["mae"], rel=1e-6)
        assert line["rmse_m"] == pytest.approx(figures["rmse"], rel=1e-6)
        assert line["max_error_m"] == pytest.approx(figures["max_error"], rel=1e-6)
        assert line["p2p_percent"] == pytest.approx(figures["p2p_ratio"], rel=1e-6, abs=1e-9)
        assert line["peak_eta_measured_m"] == pytest.approx(np.max(np.abs(measured)), rel=1e-9)
        assert line["peak_eta_predicted_m"] == pytest.approx(np.max(np.abs(predicted)),
                                                             rel=1e-9)
    with Journal.in_state_dir(recorded["state"], read_only=True) as journal:
        assert len(trial_lines(journal, campaigns=["rt"])) == 3


def test_pool_and_dask_cluster_give_the_identical_file(recorded, built, tmp_path: Path) -> None:
    from distributed import LocalCluster

    pool = tmp_path / "pool.h5"
    assert main(["dataset", "build", str(recorded["data"]), "-o", str(pool), "--workers", "2",
                 *LENIENT]) == 0
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        dask = tmp_path / "dask.h5"
        assert main(["dataset", "build", str(recorded["data"]), "-o", str(dask),
                     "--scheduler", cluster.scheduler_address, *LENIENT]) == 0
    for other in (_read(pool), _read(dask)):
        for name in (*SERIES, *TRIAL_TEXT, *TRIAL_COUNTS):
            np.testing.assert_array_equal(np.asarray(other[name]), np.asarray(built[name]))


def test_recovered_file_says_what_was_missing(recorded, tmp_path: Path, capsys) -> None:
    source = recorded["files"][0]
    part = tmp_path / "crash" / (source.name + ".part")
    part.parent.mkdir()
    data = source.read_bytes()
    part.write_bytes(data[: len(data) // 2])  # the daemon died mid-trial
    recovered = recover_part(part)
    shutil.copy(recorded["files"][1], tmp_path / "crash" / recorded["files"][1].name)
    out = tmp_path / "r.h5"
    assert main(["dataset", "build", str(tmp_path / "crash"), "-o", str(out), *LENIENT]) == 0
    text = capsys.readouterr().out
    assert f"{recovered}: recovered from {part.name}" in text and "missing: labd.trial" in text
    assert "skipped (recovered, incomplete)" in text and "recovered, incomplete 1" in text
    assert _read(out)["name"] == ["rt-trap"]


def _copy(source: Path, target: Path, *, edit: dict[str, Any] | None = None,
          model_shift_ns: int = 0) -> None:
    """The trial file rewritten: `edit` maps a metadata record's name to a function of its
    values, and the `/model/eta` messages move by `model_shift_ns`."""
    with source.open("rb") as f, target.open("wb") as out:
        reader = make_reader(f)
        writer = Writer(out)
        writer.start()
        channels: dict[int, int] = {}
        schemas: dict[int, int] = {0: 0}
        summary = reader.get_summary()
        assert summary is not None
        for schema in summary.schemas.values():
            schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
        for channel in summary.channels.values():
            channels[channel.id] = writer.register_channel(
                channel.topic, channel.message_encoding, schemas[channel.schema_id])
        for _, channel, message in reader.iter_messages():
            shift = model_shift_ns if channel.topic == MODEL_ETA else 0
            writer.add_message(channels[channel.id], message.log_time + shift, message.data,
                               message.publish_time + shift, message.sequence)
        for record in reader.iter_metadata():
            values = dict(record.metadata)
            if edit and record.name in edit:
                values = edit[record.name](values)
            writer.add_metadata(record.name, values)
        writer.finish()


def _copy_with_tank(source: Path, target: Path, length: float) -> None:
    """The trial file rewritten with another tank length in its config record."""
    def tank(values: dict[str, str]) -> dict[str, str]:
        return {**values, "tank": json.dumps({**json.loads(values["tank"]), "length": length})}

    _copy(source, target, edit={metadata.CONFIG: tank})


def _copy_as_older_recording(source: Path, target: Path) -> float:
    """The trial file as labd wrote it before it measured the actuation delay: the prediction
    stamped at the first setpoint and no `details.actuation`; returns the delay (s) removed."""
    delay = 0.0

    def trial(values: dict[str, str]) -> dict[str, str]:
        nonlocal delay
        details = json.loads(values["details"])
        delay = details.pop("actuation")["delay_s"]
        return {**values, "details": json.dumps(details)}

    with source.open("rb") as f:
        row = next(r for r in make_reader(f).iter_metadata() if r.name == metadata.TRIAL)
    trial(dict(row.metadata))
    _copy(source, target, edit={metadata.TRIAL: trial}, model_shift_ns=-round(delay * 1e9))
    return delay


def test_an_older_recording_is_aligned_by_the_delay_measured_from_its_feedback(
        recorded, built, tmp_path: Path, capsys) -> None:
    """A file recorded before the fix builds into the same rows as the fixed one: its grid
    moves by the delay measured from its own setpoints and feedback, the same the daemon
    measured from the same cycles."""
    order = np.argsort([str(p) for p in recorded["files"]])
    row = int(np.argmax(built["mask"].sum(axis=1)))  # the trial with the most frames
    assert built["mask"][row].sum() > 50, "the VM dropped nearly every frame of every trial"
    source = recorded["files"][order[row]]
    older = tmp_path / source.name
    delay = _copy_as_older_recording(source, older)
    assert 0.03 < delay < 0.1
    out = tmp_path / "older.h5"
    assert main(["dataset", "build", str(older), "-o", str(out), *LENIENT]) == 0
    assert "recorded before labd measured the actuation delay: aligned by" in \
        capsys.readouterr().out
    again = {name: values[0] for name, values in _read(out).items() if name in SERIES}
    n = int(built["n_valid"][row])
    assert int(_read(out)["n_valid"][0]) == n
    np.testing.assert_array_equal(again["acc"], built["acc"][row])
    np.testing.assert_allclose(again["s_fb"][:n], built["s_fb"][row, :n], atol=1e-6)
    both = again["mask"] & built["mask"][row]
    assert both.sum() > 0.9 * built["mask"][row].sum()
    np.testing.assert_allclose(again["eta"][both], built["eta"][row][both], atol=1e-6)


def test_bad_input_is_refused_and_nothing_existing_is_damaged(recorded, tmp_path: Path,
                                                              capsys) -> None:
    existing = tmp_path / "keep.h5"
    existing.write_bytes(b"an older dataset")
    good = recorded["files"][0]

    def refused(inputs: list[Path], message: str) -> None:
        argv = ["dataset", "build", *map(str, inputs), "-o", str(existing), "--force", *LENIENT]
        assert main(argv) == 2
        assert message in capsys.readouterr().err
        assert existing.read_bytes() == b"an older dataset"
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []

    junk = tmp_path / "junk.mcap"
    junk.write_text("not an mcap at all")
    refused([good, junk], "junk.mcap: not an MCAP file")
    truncated = tmp_path / "cut.mcap"
    truncated.write_bytes(good.read_bytes()[:200_000])
    refused([good, truncated], "cut.mcap: truncated or damaged MCAP")
    other_tank = tmp_path / "other-tank.mcap"
    _copy_with_tank(good, other_tank, 0.08)
    refused([good, other_tank], "one dataset file holds one tank")
    # without --force an existing output is refused before anything is read
    assert main(["dataset", "build", str(good), "-o", str(existing), *LENIENT]) == 2
    assert "already exists; pass --force" in capsys.readouterr().err
    assert existing.read_bytes() == b"an older dataset"
    # and --skip-bad counts unreadable files instead of stopping
    assert main(["dataset", "build", str(good), str(junk), "-o", str(tmp_path / "s.h5"),
                 "--skip-bad", *LENIENT]) == 0
    assert "unreadable file 1" in capsys.readouterr().out


def test_reextract_runs_the_current_vision_on_the_recorded_frames(recorded, built,
                                                                   tmp_path: Path) -> None:
    """The extractor the daemon ran, run again on the recorded frames, measures the same η."""
    out = tmp_path / "again.h5"
    assert main(["dataset", "build", str(recorded["data"]), "-o", str(out), "--reextract",
                 *LENIENT]) == 0
    again = _read(out)
    both = again["mask"] & built["mask"]
    assert both.sum() > 100
    np.testing.assert_allclose(again["eta"][both], built["eta"][both], atol=5e-5)
    np.testing.assert_array_equal(again["acc"], built["acc"])


def test_eta_is_the_twins_liquid_driven_by_the_commanded_motion_with_no_lag(
        recorded, built) -> None:
    """An independent check of the physics: the twin's truth run here on the file's `acc`
    matches the file's η with no shift left, where the RTC FIFO and the servo's lag (55 ms in
    simulation) were before: the grid is the prediction's, which the daemon stamped with the
    trial's measured actuation delay. What is left is the feedback's staleness on a loaded host
    (tests/test_prediction_alignment.py), so the median trial is held to a frame and a half."""
    settings = Settings()
    truth = LiquidTruth(settings.msd_model(), settings.twin)
    lags = np.arange(-0.03, 0.03 + 1e-9, 0.001)  # 1 ms: a fifth of the frame it is held to
    best_lags = []
    for row in range(len(built["name"])):
        n = int(built["n_valid"][row])
        mask = built["mask"][row, :n]
        if mask.sum() < 50:
            continue  # the VM dropped nearly every frame of this trial
        measured = built["eta"][row, :n][mask]
        t = np.arange(n) * 0.004
        acc = built["acc"][row, :n].astype(float)
        fits = []
        for lag in lags:
            shifted = np.interp(t - lag, t, acc, left=0.0)
            error = measured - truth.simulate(shifted, 0.004)[mask]
            fits.append(float(np.sqrt(np.mean(error**2))))
        best = int(np.argmin(fits))
        peak = float(np.max(np.abs(measured)))
        assert fits[best] < 0.15 * peak, (fits[best], peak, lags[best])
        best_lags.append(float(lags[best]))
    assert best_lags, "the VM dropped nearly every frame of every trial"
    assert abs(float(np.median(best_lags))) < 1.5 / 180, best_lags
