"""`labd report`: a real campaign's journal and MCAP files in, one self-contained HTML file out.

The campaign is written by labd's own recorder and journal (tests/report_campaign.py), with a
missing file, a crashed-and-recovered one and a failed trial. The browser test opens the report
in Debian's headless Chromium, driven by Playwright against that system browser.
"""

from __future__ import annotations

import base64
import io
import json
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from PIL import Image

from labd.cli import main
from labd.journal import Journal
from labd.journal.results import summaries, trial_lines
from labd.recorder import topics
from labd.report.campaign import from_files, from_journal
from labd.report.trial_file import FileState, read_trial_file
from labd.report.writer import write_report
from tests.report_campaign import BRIGHT, DARK, Recorded, write_campaign

TRIALS = 7
MISSING, CRASHED, FAILED, LEARNED = 1, 2, 3, 5
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync"]
_IMG = re.compile(r'<img class="plot" data-figure="([a-z]+)"[^>]*src="data:image/png;base64,'
                  r'([A-Za-z0-9+/=]+)"')


@pytest.fixture(scope="module")
def night(tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    return write_campaign(tmp_path_factory.mktemp("night"), TRIALS, missing=(MISSING,),
                          crashed=(CRASHED,), failed=(FAILED,), learned=(LEARNED,))


@pytest.fixture(scope="module")
def report(night: Recorded) -> Path:
    with Journal.in_state_dir(night.state_dir, read_only=True) as journal:
        campaigns = from_journal(journal)
    return write_report(campaigns, night.root / "reports" / "night.html")


def _figures(html: str) -> list[tuple[str, Image.Image]]:
    return [(kind, Image.open(io.BytesIO(base64.b64decode(data))))
            for kind, data in _IMG.findall(html)]


def _sections(html: str) -> list[str]:
    return re.findall(r'<section class="trial".*?</section>', html, flags=re.S)


def test_every_trial_has_a_section_and_every_figure_decodes(report: Path) -> None:
    html = report.read_text()
    sections = _sections(html)
    assert len(sections) == TRIALS
    figures = _figures(html)
    kinds = [kind for kind, _ in figures]
    # eta, motion and camera for each readable trial; the missing one has none
    assert kinds.count("eta") == kinds.count("motion") == TRIALS - 1
    assert kinds.count("camera") == TRIALS - 1
    assert {"distributions", "night", "comparison"} <= set(kinds)
    assert kinds.count("learning") == 1  # the one recipe planned on a learned model
    for kind, image in figures:
        pixels = np.asarray(image.convert("L"), dtype=float)
        assert pixels.std() > 5, f"{kind} figure is blank"
    assert "http" not in html.replace("http://www.w3.org", "")  # nothing to fetch: offline


def test_missing_and_recovered_files_are_shown_as_such(report: Path, night: Recorded) -> None:
    sections = _sections(report.read_text())
    assert 'data-file-state="missing"' in sections[MISSING]
    assert night.missing[0].name in sections[MISSING] and "not on disk" in sections[MISSING]
    assert 'data-file-state="recovered"' in sections[CRASHED]
    assert "recovered after a crash" in sections[CRASHED] and "interrupted" in sections[CRASHED]
    assert "RTC switch dropped" in sections[FAILED]
    assert "OCP slosh on gru" in sections[LEARNED]
    assert "Learning iterations: ocp-slosh-1332ms planned on gru" in report.read_text()
    html = report.read_text()
    assert "trial.interrupted" in html and "trial.failed" in html  # failures and pauses


def test_links_are_relative_to_the_report(report: Path, night: Recorded) -> None:
    sections = _sections(report.read_text())
    link = re.search(r'<a href="([^"]+\.mcap)"', sections[0])
    assert link is not None and not link[1].startswith("/")
    assert (report.parent / link[1]).resolve() == night.files[0].resolve()


def test_table1_in_the_report_is_the_results_modules(report: Path, night: Recorded) -> None:
    with Journal.in_state_dir(night.state_dir, read_only=True) as journal:
        [table] = summaries(trial_lines(journal))
    assert list(table.models) == ["analytic", "gru"]
    for model in table.models.values():
        rmse = model["rmse"]
        assert f"{rmse['mean']:.2f} ± {rmse['std']:.2f} ({rmse['n']})" in report.read_text()
        assert rmse["n"] == TRIALS - 2  # the failed and the interrupted trial have no metrics
    assert "<th>gru (labd, n)</th>" in report.read_text()


def test_peak_frame_is_the_frame_of_the_largest_eta_and_the_line_fits_it(night: Recorded) -> None:
    trial = read_trial_file(night.files[0])
    assert trial.state == FileState.RECORDED and trial.peak is not None
    with night.files[0].open("rb") as f:
        etas = [(m.log_time, m.data) for _, _, m in
                make_reader(f).iter_messages(topics=[topics.SLOSH_ETA])]
    peak_time, peak = max(((t, json.loads(d)) for t, d in etas),
                          key=lambda row: abs(row[1]["eta_m"]))
    assert trial.peak.frame_id == peak["frame_id"] and trial.peak.eta_m == peak["eta_m"]
    assert trial.peak.t == pytest.approx((peak_time - trial.t0_ns) / 1e9)
    # the fitted line is the bright/dark edge of the frame at every column
    image = trial.peak.image
    checked = 0
    for column in range(image.shape[1]):
        row = trial.peak.intercept_px + trial.peak.image_slope * column
        above, below = int(np.floor(row)) - 1, int(np.ceil(row)) + 1
        if above >= 0 and below < image.shape[0]:
            assert image[above, column] == BRIGHT and image[below, column] == DARK
            checked += 1
    assert checked > 10


def test_fed_back_motion_follows_the_lagging_pose(night: Recorded) -> None:
    trial = read_trial_file(night.files[0])
    s_cmd, s_fb = trial.setpoint["s"], trial.feedback["s"]
    # the helper's robot is three 4 ms cycles behind the command, along the x axis
    np.testing.assert_allclose(s_fb.y[3:], s_cmd.y[:-3], atol=1e-9)
    v_cmd = trial.setpoint["v"]
    assert np.max(np.abs(trial.feedback["v"].y)) == pytest.approx(np.max(v_cmd.y), rel=0.02)


def test_a_report_from_mcap_files_alone(night: Recorded, tmp_path: Path) -> None:
    files = [p for p in night.files if p.exists()]
    out = write_report(from_files(files), tmp_path / "files.html")
    html = out.read_text()
    assert len(_sections(html)) == len(files)
    assert 'data-file-state="recovered"' in html
    assert len(_figures(html)) >= 3 * len(files)


def test_cli_writes_the_report_and_refuses_clearly(night: Recorded, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli.html"
    assert main(["report", "--state-dir", str(night.state_dir), "night", "-o", str(out)]) == 0
    assert str(out) in capsys.readouterr().out and len(_sections(out.read_text())) == TRIALS
    assert main(["report", "--state-dir", str(night.state_dir), "nope", "-o", str(out)]) == 2
    assert "no trials recorded for nope" in capsys.readouterr().err
    assert main(["report", "night", str(night.files[0]), "-o", str(out)]) == 2
    assert "not both" in capsys.readouterr().err
    assert main(["report", "--state-dir", str(tmp_path), "-o", str(out)]) == 2
    assert "no journal at" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian's chromium is not installed")
def test_the_report_in_headless_chromium(report: Path, tmp_path: Path) -> None:
    playwright = pytest.importorskip("playwright.sync_api")
    errors: list[str] = []
    profile = tempfile.mkdtemp(prefix="labd-chromium-")
    try:
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch_persistent_context(
                profile, executable_path=str(CHROMIUM), args=CHROMIUM_FLAGS, headless=True,
                viewport={"width": 1150, "height": 900})
            page = browser.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(report.as_uri())
            page.wait_for_load_state("load")
            images = page.evaluate("""() => Array.from(document.images).map(img => {
                const canvas = document.createElement('canvas');
                canvas.width = img.naturalWidth; canvas.height = img.naturalHeight;
                const g = canvas.getContext('2d');
                if (!img.complete || !img.naturalWidth) {
                    return {ok: false, kind: img.dataset.figure};
                }
                g.drawImage(img, 0, 0);
                const d = g.getImageData(0, 0, canvas.width, canvas.height).data;
                const seen = new Set();
                for (let i = 0; i < d.length; i += 4 * 97) {
                    seen.add(d[i] << 16 | d[i + 1] << 8 | d[i + 2]);
                }
                return {ok: true, kind: img.dataset.figure, colours: seen.size,
                        width: img.naturalWidth};
            })""")
            sections = page.locator("section.trial").count()
            page.screenshot(path=str(tmp_path / "report.png"))
            browser.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)
    assert errors == []
    assert sections == TRIALS
    assert len(images) >= 3 * (TRIALS - 1) + 3
    for image in images:
        assert image["ok"], f"{image['kind']} did not decode"
        assert image["colours"] > 3, f"{image['kind']} figure is blank"
    assert (tmp_path / "report.png").stat().st_size > 10_000
