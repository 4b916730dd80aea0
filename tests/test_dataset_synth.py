"""The dataset file contract (`labd.dataset/1`), `labd dataset synth` and `labd dataset info`."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.twin.liquid import LiquidTruth
from labd.cli import main
from labd.datasets.format import SCHEMA, SERIES, TRIAL_COUNTS, TRIAL_TEXT
from labd.datasets.info import describe
from labd.datasets.splits import recipe_hash, split_for
from labd.datasets.synth import VisionNoise, synthesise
from labd.datasets.trial import TrialInfo, TrialSeries, to_row
from labd.datasets.writer import DatasetWriter, SetupMismatchError
from plans import profiles
from plans.acquisition import SEED_MIX, Mix, draw_plan, make_recipe
from plans.campaign import Campaign
from plans.kinds import kind_of
from plans.models import EXAMPLE_TANK, Fluid, MSDModel, Tank
from plans.validation import masked_metrics

MODEL = MSDModel(tank=EXAMPLE_TANK)
DT = 0.004


def _recipes() -> list:
    return [profiles.trapezoid(0.3, 1.2, name="trap", settle_s=2.0),
            profiles.cycloidal(-0.2, 0.8, name="cyc", settle_s=1.0),
            profiles.harmonic(0.4, 1.6, name="harm", settle_s=6.0)]  # 7.6 s: truncated


def _write(path: Path, recipes: list, noise: VisionNoise | None = None) -> None:
    with DatasetWriter(path, model=MODEL, dt=DT, length_s=6.0, source="synth",
                       command="test") as writer:
        synthesise(recipes, LiquidTruth(MODEL), writer, campaign="unit", noise=noise)


def test_synth_writes_the_contract(tmp_path: Path) -> None:
    recipes = _recipes()
    path = tmp_path / "data.h5"
    _write(path, recipes)
    with h5py.File(path, "r") as f:
        assert f.attrs["schema"] == SCHEMA
        assert f.attrs["dt"] == DT and f.attrs["length_s"] == 6.0
        assert f.attrs["source"] == "synth" and f.attrs["command"] == "test"
        assert MSDModel.model_validate_json(f.attrs["model"]) == MODEL
        assert Tank.model_validate_json(f.attrs["tank"]) == EXAMPLE_TANK
        assert Fluid.model_validate_json(f.attrs["fluid"]) == MODEL.fluid
        for key in ("labd_version", "created_utc"):
            assert f.attrs[key]
        for name, dtype in SERIES.items():
            data = f[name]
            assert data.shape == (3, 1500) and data.dtype == dtype
            assert data.compression == "gzip" and data.shuffle and data.chunks[1] == 1500
        for key in TRIAL_TEXT:
            assert h5py.check_string_dtype(f["trials"][key].dtype).encoding == "utf-8"
        for key in TRIAL_COUNTS:
            assert f["trials"][key].dtype == np.int32
        names = f["trials/name"].asstr()[...].tolist()
        n_valid = f["trials/n_valid"][...]
        acc, eta, mask = f["acc"][...], f["eta"][...], f["mask"][...]
        s_cmd, v_cmd, s_fb = f["s_cmd"][...], f["v_cmd"][...], f["s_fb"][...]
        eta_model = f["eta_model"][...]
        hashes = f["trials/recipe_hash"].asstr()[...].tolist()
        kinds = f["trials/kind"].asstr()[...].tolist()
    assert names == ["trap", "cyc", "harm"]
    assert kinds == ["trapezoid", "cycloidal", "harmonic"]
    assert hashes == [recipe_hash(r) for r in recipes]
    # trap: 301 motion + 500 settle samples; cyc: 201 + 250; harm: 401 + 1500, truncated to 1500.
    assert n_valid.tolist() == [801, 451, 1500]
    for i, recipe in enumerate(recipes):
        n, m = int(n_valid[i]), recipe.n_samples
        s, v, a = recipe.arrays
        np.testing.assert_array_equal(acc[i, :m], a.astype(np.float32))
        np.testing.assert_array_equal(s_cmd[i, :m], s.astype(np.float32))
        np.testing.assert_array_equal(v_cmd[i, :m], v.astype(np.float32))
        np.testing.assert_array_equal(s_fb[i], s_cmd[i])  # synth: feedback is the command
        # padding: acc = v = 0, s held, mask false, η = 0 where masked
        assert not acc[i, m:].any() and not v_cmd[i, m:].any()
        np.testing.assert_array_equal(s_cmd[i, m:], np.float32(recipe.distance))
        assert mask[i, :n].all() and not mask[i, n:].any()
        assert not eta[i, n:].any()
        # η is the twin's truth, and eta_model the analytic model of the row's acceleration
        row = np.zeros(1500)
        row[:m] = a
        truth = LiquidTruth(MODEL).simulate(row, DT)
        np.testing.assert_allclose(eta[i, :n], truth[:n], atol=1e-7)
        np.testing.assert_allclose(eta_model[i], MODEL.simulate(row, DT), atol=1e-7)


def test_eta_model_holds_the_static_tilt_identity(tmp_path: Path) -> None:
    """Under a held acceleration the analytic η settles at −a·L/(2g) (99.97 % with 4 modes)."""
    a = np.concatenate([np.linspace(0, 1.0, 11), np.ones(1489)])
    s = np.cumsum(np.cumsum(a)) * DT**2
    info = TrialInfo(name="hold", recipe_hash="0" * 64, kind="custom", family="industrial",
                     campaign="unit")
    trial = TrialSeries(acc=a, s_cmd=s, v_cmd=np.cumsum(a) * DT, s_fb=s, eta=np.zeros(1500),
                        info=info)
    path = tmp_path / "tilt.h5"
    model = MSDModel(tank=EXAMPLE_TANK, c1=20.0)  # heavy damping: settled well inside 6 s
    with DatasetWriter(path, model=model, dt=DT, length_s=6.0, source="synth",
                       command="test") as writer:
        writer.add([trial])
    with h5py.File(path, "r") as f:
        final = float(f["eta_model"][0, -1])
    static = -1.0 * EXAMPLE_TANK.length / (2 * model.g)
    assert final == pytest.approx(static * 0.9997, rel=2e-4)


def test_noise_model_masks_dropped_frames_and_adds_noise(tmp_path: Path) -> None:
    path = tmp_path / "noisy.h5"
    recipes = _recipes()
    _write(path, recipes, VisionNoise(sigma_m=1e-4, drop_rate=0.05))
    clean_path = tmp_path / "clean.h5"
    _write(clean_path, recipes)
    with h5py.File(path, "r") as f, h5py.File(clean_path, "r") as g:
        n_valid = f["trials/n_valid"][...]
        drops = f["trials/frame_drops"][...]
        for i, n in enumerate(n_valid):
            inside = f["mask"][i, :n]
            # holes, not filled: each lost frame masks the one or two samples around it
            assert 0 < drops[i] <= np.count_nonzero(~inside) <= 3 * drops[i]
            assert not f["eta"][i, :n][~inside].any()
            error = (f["eta"][i, :n] - g["eta"][i, :n])[inside]
            assert 0.5e-4 < float(np.std(error)) < 1.5e-4  # about sigma, less between frames


def test_refuses_an_existing_output_and_leaves_it_intact(tmp_path: Path, capsys) -> None:
    path = tmp_path / "data.h5"
    path.write_bytes(b"precious")
    campaign_dir = tmp_path / "c"
    campaign_dir.mkdir()
    recipe = _recipes()[0]
    recipe.save(campaign_dir / "trap.json")
    (campaign_dir / "c.toml").write_text('name = "c"\n[[trial]]\nrecipe = "trap.json"\n')
    argv = ["dataset", "synth", "--campaign", str(campaign_dir / "c.toml"), "-o", str(path)]
    assert main(argv) == 2
    assert "already exists; pass --force" in capsys.readouterr().err
    assert path.read_bytes() == b"precious"
    assert main([*argv, "--force"]) == 0
    with h5py.File(path, "r") as f:
        assert f["acc"].shape == (1, 1500)
        assert "--force" in f.attrs["command"]
    assert [p.name for p in tmp_path.iterdir() if p.suffix == ".part"] == []


def test_a_failed_write_leaves_nothing_behind(tmp_path: Path) -> None:
    path = tmp_path / "data.h5"
    with pytest.raises(RuntimeError), DatasetWriter(path, model=MODEL, dt=DT, length_s=6.0,
                                                    source="synth", command="t"):
        raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []


def test_refuses_another_tank_or_dt(tmp_path: Path) -> None:
    with DatasetWriter(tmp_path / "d.h5", model=MODEL, dt=DT, length_s=6.0, source="build",
                       command="t") as writer:
        writer.require_same_setup(EXAMPLE_TANK, Fluid(), DT, "ok.mcap")
        other = Tank(length=0.08, width=0.1, fill_height=0.02)
        with pytest.raises(SetupMismatchError, match=r"other\.mcap: tank .* one dataset file"):
            writer.require_same_setup(other, Fluid(), DT, "other.mcap")
        with pytest.raises(SetupMismatchError, match=r"dt = 0\.002 s"):
            writer.require_same_setup(EXAMPLE_TANK, Fluid(), 0.002, "fast.mcap")
        writer.add(_trials_from(_recipes()[:1]))


def _trials_from(recipes: list) -> list[TrialSeries]:
    out = []
    for r in recipes:
        s, v, a = r.arrays
        info = TrialInfo(name=r.name, recipe_hash=recipe_hash(r), kind=kind_of(r),
                         family="industrial", campaign="unit")
        out.append(TrialSeries(acc=a, s_cmd=s, v_cmd=v, s_fb=s, eta=np.zeros_like(a), info=info))
    return out


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 40), length=st.integers(2, 40), holes=st.lists(st.integers(0, 39)))
def test_rows_are_truncated_or_padded_by_the_rules(n: int, length: int, holes: list[int]) -> None:
    rng = np.random.default_rng(n * 100 + length)
    eta = rng.normal(size=n)
    eta[[h for h in holes if h < n]] = np.nan
    s = rng.normal(size=n)
    info = TrialInfo(name="x", recipe_hash="0" * 64, kind="k", family="industrial", campaign="c")
    trial = TrialSeries(acc=rng.normal(size=n), s_cmd=s, v_cmd=rng.normal(size=n),
                        s_fb=s + 1, eta=eta, info=info)
    row = to_row(trial, length)
    k = min(n, length)
    assert row.n_valid == k and row.acc.shape == (length,)
    np.testing.assert_array_equal(row.acc[:k], trial.acc[:k])
    assert not row.acc[k:].any() and not row.v_cmd[k:].any() and not row.mask[k:].any()
    assert (row.s_cmd[k:] == s[k - 1]).all() and (row.s_fb[k:] == s[k - 1] + 1).all()
    np.testing.assert_array_equal(row.mask[:k], np.isfinite(eta[:k]))
    assert not row.eta[~row.mask].any() and np.isfinite(row.eta).all()


def test_splits_are_deterministic_and_keep_validation_optimised() -> None:
    rng = np.random.default_rng(1)
    hashes = ["".join(rng.choice(list("0123456789abcdef"), 64)) for _ in range(4000)]
    optimised = [split_for(h, "optimised") for h in hashes]
    assert optimised == [split_for(h, "optimised") for h in hashes]
    assert 0.23 < optimised.count("validation") / len(hashes) < 0.29
    assert {split_for(h, "industrial") for h in hashes} == {"train"}


def test_seed_mix_plan_is_reproducible_and_follows_the_fractions() -> None:
    plan = draw_plan(9822, seed=5)
    assert plan == draw_plan(9822, seed=5)
    assert [s.kind for s in plan] != [s.kind for s in draw_plan(9822, seed=6)]
    counts = SEED_MIX.counts(9822)
    assert sum(counts.values()) == 9822
    for kind, n in counts.items():
        assert sum(s.kind == kind for s in plan) == n
    optimised = sum(n for kind, n in counts.items() if kind.startswith("ocp."))
    assert 0.26 * optimised == pytest.approx(1000, rel=0.05)  # ≈ 1,000 for validation
    only_splines = Mix.model_validate({**dict.fromkeys(SEED_MIX.shares(), 0.0), "spline": 1.0})
    assert {s.kind for s in draw_plan(50, 1, only_splines)} == {"spline"}


@pytest.mark.parametrize("kind", ["trapezoid", "cycloidal", "harmonic", "spline", "zv",
                                  "ocp.min_slosh"])
def test_every_kind_makes_a_valid_recipe_of_its_kind(kind: str) -> None:
    spec = next(s for s in draw_plan(200, seed=2) if s.kind == kind)
    recipe = make_recipe(spec, MODEL)
    assert recipe == make_recipe(spec, MODEL)
    assert kind_of(recipe) == kind
    assert recipe.n_samples + round(recipe.settle_s / DT) >= 1500 or recipe.settle_s == 1.0


def test_info_figures_are_recomputed_from_the_arrays(tmp_path: Path, capsys) -> None:
    path = tmp_path / "data.h5"
    recipes = _recipes()
    _write(path, recipes)
    info = describe(path)
    with h5py.File(path, "r") as f:
        eta, mask, model_eta = f["eta"][...], f["mask"][...], f["eta_model"][...]
    train = info["splits"]["train"]
    assert train["trials"] == 3 and info["splits"]["validation"]["trials"] == 0
    expected = float(np.abs(eta[mask]).astype(np.float64).mean()) * 1e3
    assert train["eta_mean_abs_mm"] == pytest.approx(expected, rel=1e-9)
    figures = masked_metrics(eta, model_eta, mask)
    assert train["table1"]["rmse"]["mean"] == pytest.approx(figures["rmse"].mean() * 1e3)
    assert train["table1"]["p2p_ratio"]["std"] == pytest.approx(figures["p2p_ratio"].std(ddof=1))
    assert main(["dataset", "info", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["trials"] == 3
    assert main(["dataset", "info", str(path)]) == 0
    assert "analytic model vs η" in capsys.readouterr().out


def test_info_refuses_a_file_that_is_not_a_dataset(tmp_path: Path, capsys) -> None:
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    assert main(["dataset", "info", str(junk)]) == 2
    assert "not an HDF5 dataset file" in capsys.readouterr().err
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["schema"] = "something/else"
    assert main(["dataset", "info", str(other)]) == 2
    assert "expected a labd.dataset/1 file" in capsys.readouterr().err


def test_campaign_trials_keep_their_order(tmp_path: Path) -> None:
    recipes = _recipes()
    campaign = Campaign(name="c", recipes=recipes)
    path = tmp_path / "d.h5"
    _write(path, campaign.trials())
    with h5py.File(path, "r") as f:
        assert f["trials/name"].asstr()[...].tolist() == [r.name for r in recipes]
        assert set(f["trials/split"].asstr()[...]) == {"train"}
