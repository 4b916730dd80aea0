"""The CLI's answers to what a person types or writes (issue 12): one bind rule for `config check`
and `run`, partial tables merged with the defaults, errors that name the file and the line, and a
demo that does not wipe a folder it did not make."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from labd.cli import main
from labd.cli.demo import DEMO_MARKER, prepare_folder
from labd.config import load_settings
from labd.recorder.naming import safe_name
from plans.campaign import Campaign, load_campaign
from plans.errors import InputFileError
from plans.recipe import Recipe

EXAMPLES = Path(__file__).resolve().parents[1] / "recipes" / "examples"
BASE = Recipe.load(EXAMPLES / "cycloidal-1200ms.json")


@pytest.fixture(autouse=True)
def no_labd_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    for key in list(os.environ):
        if key.startswith("LABD_"):
            monkeypatch.delenv(key)


def run(*argv: str) -> int:
    return main(list(argv))


@pytest.mark.parametrize("endpoint", [
    "tcp://0.0.0.0:5555", "tcp://*:5555", "tcp://[::]:5555", "tcp://eth0:5555",
    "tcp://192.168.1.20:5555", "tcp://labpc.example:5555"])
@pytest.mark.parametrize("key", ["endpoint", "events_endpoint"])
def test_config_check_refuses_what_run_refuses(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                               endpoint: str, key: str) -> None:
    config = tmp_path / "labd.toml"
    config.write_text(f'[api]\n{key} = "{endpoint}"\n')
    assert run("config", "check", str(config)) == 2
    err = capsys.readouterr().err
    assert "labd run would refuse it" in err and endpoint in err and "api.curve" in err


def test_config_check_passes_a_loopback_config(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "labd.toml"
    config.write_text('[api]\nendpoint = "tcp://127.0.0.1:6000"\n'
                      'events_endpoint = "tcp://[::1]:6001"\n')
    assert run("config", "check", str(config)) == 0
    assert "valid" in capsys.readouterr().out


SHIPPED_CLIENT_CONFIG = Path(__file__).resolve().parents[1] / "systemd" / "labd-client.toml"


def test_config_check_client_passes_the_shipped_client_config_once_its_keys_exist(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run("keys", "generate", "server", "--dir", str(tmp_path)) == 0
    assert run("keys", "generate", "alice", "--dir", str(tmp_path)) == 0
    config = tmp_path / "client.toml"
    config.write_text(SHIPPED_CLIENT_CONFIG.read_text()
                      .replace("~/.config/labd/server.key", str(tmp_path / "server.key"))
                      .replace("~/.config/labd/alice.key_secret",
                               str(tmp_path / "alice.key_secret")))
    capsys.readouterr()
    assert run("config", "check", "--client", str(config)) == 0
    assert "valid" in capsys.readouterr().out
    # as a daemon's config it is still refused: it binds a host name without api.curve
    assert run("config", "check", str(config)) == 2


def test_config_check_client_names_a_missing_key_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "client.toml"
    config.write_text(SHIPPED_CLIENT_CONFIG.read_text().replace(
        "~/.config/labd/server.key", str(tmp_path / "nowhere.key")))
    assert run("config", "check", "--client", str(config)) == 2
    err = capsys.readouterr().err
    assert "a client could not connect with it" in err and str(tmp_path / "nowhere.key") in err


def test_config_check_client_needs_curve_keys_for_a_remote_daemon(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "client.toml"
    config.write_text('[api]\nendpoint = "tcp://labpc.example:5555"\n')
    assert run("config", "check", "--client", str(config)) == 2
    err = capsys.readouterr().err
    assert "tcp://labpc.example:5555" in err and "api.curve_client" in err


def test_one_key_of_a_table_keeps_the_others_from_the_environment(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("LABD_TANK__LENGTH", "0.07")  # the README's own example
    assert run("config", "show") == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["tank"] == {"length": 0.07, "width": 0.1, "fill_height": 0.0166}


def test_one_key_of_a_table_keeps_the_others_from_a_file(tmp_path: Path) -> None:
    config = tmp_path / "labd.toml"
    config.write_text("[tank]\nlength = 0.07\n[limits]\na_max = 2.0\n"
                      "[scheduler.workspace]\nupper = 0.2\n")
    settings = load_settings(config)
    assert (settings.tank.length, settings.tank.width) == (0.07, 0.1)
    assert settings.limits.a_max == 2.0 and settings.limits.j_max == 100.0
    assert settings.robot.motion.limits == settings.limits  # one set of limits
    assert (settings.scheduler.workspace.lower, settings.scheduler.workspace.upper) == (-0.31, 0.2)
    assert settings.scheduler.reposition.v_max == 0.15


def test_a_malformed_toml_names_the_file_and_the_line(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "labd.toml"
    config.write_text("[tank]\nlength = 0.07\nwidth = = 3\n")
    assert run("config", "check", str(config)) == 2
    err = capsys.readouterr().err
    assert str(config) in err and "line 3" in err


def test_a_bad_value_names_the_file_and_the_key_without_pydantic_noise(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    config = tmp_path / "labd.toml"
    config.write_text("[tank]\nwidth = -1\n")
    assert run("config", "check", str(config)) == 2
    err = capsys.readouterr().err
    assert str(config) in err and "tank.width" in err
    assert "pydantic" not in err and "errors.pydantic.dev" not in err and "Settings" not in err


def test_the_actuation_delay_defaults_to_the_fifo_plus_the_servo_lag(tmp_path: Path,
                                                                    capsys) -> None:
    from labd.config import DEFAULT_SERVO_LAG_S

    simulated = load_settings()
    assert simulated.actuation_delay() == pytest.approx(8 * 0.004 + DEFAULT_SERVO_LAG_S)
    config = tmp_path / "labd.toml"
    config.write_text("[robot.motion]\nbuffer_depth = 2\n")
    assert load_settings(config).actuation_delay() == pytest.approx(0.008 + DEFAULT_SERVO_LAG_S)
    config.write_text("[robot]\nactuation_delay_s = 0.041\n")
    assert load_settings(config).actuation_delay() == 0.041
    config.write_text("[robot]\nactuation_delay_s = 0.3\n")
    assert run("config", "check", str(config)) == 2
    err = capsys.readouterr().err
    assert "robot.actuation_delay_s" in err and "0.25" in err


def test_a_recipe_file_that_is_not_json_names_the_file_and_the_line(tmp_path: Path) -> None:
    path = tmp_path / "broken.json"
    path.write_text('{"schema": "labd.recipe/1",\n "name": "x",\n oops}\n')
    with pytest.raises(InputFileError) as info:
        Recipe.load(path)
    assert str(path) in str(info.value) and "line 3" in str(info.value)


def test_campaign_errors_name_the_file_not_internal_classes(tmp_path: Path) -> None:
    toml = tmp_path / "c.toml"
    toml.write_text('name = "night"\n[[trial]]\nrecipe = "nowhere.json"\nextra = 1\n')
    with pytest.raises(InputFileError) as info:
        load_campaign(toml)
    message = str(info.value)
    assert str(toml) in message and "trial[0].extra" in message
    assert "_CampaignFile" not in message and "_TrialEntry" not in message
    assert "pydantic" not in message

    toml.write_text('name = "night"\n[[trial]\n')
    with pytest.raises(InputFileError) as info:
        load_campaign(toml)
    assert str(toml) in str(info.value) and "line 2" in str(info.value)

    toml.write_text('name = ".."\n[[trial]]\nrecipe = "x.json"\n')
    with pytest.raises(InputFileError, match="at least one letter or digit"):
        load_campaign(toml)

    recipe = tmp_path / "bad.json"
    recipe.write_text((EXAMPLES / "cycloidal-1200ms.json").read_text().replace(
        '"schema":"labd.recipe/1",', ""))
    toml.write_text('name = "night"\n[[trial]]\nrecipe = "bad.json"\n')
    with pytest.raises(InputFileError) as info:
        load_campaign(toml)
    assert str(recipe) in str(info.value) and "labd.recipe/1" in str(info.value)


def test_demo_refuses_a_folder_it_did_not_make(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "thesis"
    folder.mkdir()
    (folder / "chapter1.tex").write_text("years of work")
    assert run("demo", "--dir", str(folder)) == 2
    assert "--force" in capsys.readouterr().err
    assert (folder / "chapter1.tex").read_text() == "years of work"

    prepare_folder(folder, force=True)
    assert [p.name for p in folder.iterdir()] == [DEMO_MARKER]


def test_demo_empties_its_own_folder_again(tmp_path: Path) -> None:
    folder = tmp_path / "demo-run"
    prepare_folder(folder, force=False)  # new
    (folder / "state").mkdir()
    (folder / "daemon.log").write_text("old run")
    prepare_folder(folder, force=False)  # made by the demo: emptied
    assert [p.name for p in folder.iterdir()] == [DEMO_MARKER]
    empty = tmp_path / "empty"
    empty.mkdir()
    prepare_folder(empty, force=False)  # empty: fine
    assert (empty / DEMO_MARKER).is_file()


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=st.sampled_from("ab9._-/ \\é\x00"), min_size=1, max_size=90))
def test_every_name_a_campaign_accepts_names_a_folder(name: str) -> None:
    # A property of the validator against the recorder's own rule: what queue.add lets through
    # becomes a folder name, so the trial can never fail (or take the daemon down) naming it.
    try:
        Campaign(name=name, recipes=[BASE])
    except ValidationError:
        return
    folder = safe_name(name, "campaign")  # raises if nothing usable is left
    assert folder not in (".", "..") and "/" not in folder


@settings(max_examples=300, deadline=None)
@given(st.text(min_size=1, max_size=120).filter(lambda n: not any(ord(c) < 32 or ord(c) == 127
                                                                   for c in n)))
def test_every_recipe_name_gives_a_usable_file_name(name: str) -> None:
    stem = BASE.model_copy(update={"name": name}).file_stem
    assert safe_name(stem, "recipe name") == stem[:80].rstrip("-.")
    assert stem not in (".", "..") and "/" not in stem and not stem.startswith("-")
