"""The report as one self-contained HTML file: inline CSS, figures as PNG data URIs, no script
and nothing fetched, so it opens offline on any machine and can be mailed as it is."""

from __future__ import annotations

import base64
import html
import os
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path

from labd.journal.results import TrialLine
from labd.report import figures
from labd.report.campaign import CampaignReport, Incident, Trial
from labd.report.trial_file import FileState
from plans.validation import SEED_TABLE1, UNITS

STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 0 auto; max-width: 1100px; padding: 1em;
       color: #222; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 2px solid #345; margin-top: 2em; }
h3 { margin: 1.2em 0 0.4em; } h4 { margin: 0.8em 0 0.3em; }
table { border-collapse: collapse; font-size: 12px; margin: 0.4em 0; }
th, td { border: 1px solid #ccc; padding: 2px 6px; text-align: right; }
th { background: #eef2f6; } td.text { text-align: left; }
figure { margin: 0.5em 0; } figcaption { font-size: 12px; color: #555; }
img.plot { max-width: 100%; height: auto; display: block; }
section.trial { border: 1px solid #dde; border-radius: 6px; padding: 0.2em 1em 1em;
                margin: 1em 0; }
.state { font-weight: bold; padding: 0 0.4em; border-radius: 3px; }
.state.done { background: #d8f0d8; } .state.failed, .state.interrupted { background: #f6d6d6; }
.state.aborted { background: #f6ead0; }
.file.missing, .file.unreadable { color: #b00; font-weight: bold; }
.file.recovered { color: #a60; font-weight: bold; }
.grid { display: grid; grid-template-columns: 1fr 1fr; gap: 1em; }
ul.incidents li { margin: 0.2em 0; }
"""


def _e(value: object) -> str:
    return html.escape(str(value), quote=True)


def _mm(value: float | None, digits: int = 2) -> str:
    return "–" if value is None else f"{value * 1e3:.{digits}f}"


def _num(value: float | int | None, fmt: str) -> str:
    return "–" if value is None else format(value, fmt)


def _when(unix_s: float | None) -> str:
    if unix_s is None:
        return "–"
    return datetime.fromtimestamp(unix_s, UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def _img(data: bytes, alt: str, caption: str, kind: str) -> str:
    encoded = base64.b64encode(data).decode("ascii")
    return (f'<figure><img class="plot" data-figure="{_e(kind)}" alt="{_e(alt)}" '
            f'src="data:image/png;base64,{encoded}"><figcaption>{_e(caption)}</figcaption>'
            f"</figure>")


def _file_link(trial: Trial, report_dir: Path | None) -> str:
    state = trial.file.state
    if trial.file.path is None:
        return f'<span class="file none">{_e(state.value)}</span>'
    path = trial.file.path
    target = Path(os.path.relpath(path.resolve(), report_dir)) if report_dir else path
    link = (f'<a href="{_e(target.as_posix())}">{_e(path.name)}</a>'
            if state != FileState.MISSING else _e(path.name))
    badge = "" if state == FileState.RECORDED else f" ({_e(state.value)})"
    return f'<span class="file {_e(state.value.replace(" ", "-"))}">{link}{badge}</span>'


class Page:
    """Builds the HTML text of a report. `report_dir` is where the file goes: links to the MCAP
    files are made relative to it, so a data folder copied with its report keeps working."""

    def __init__(self, campaigns: Sequence[CampaignReport], *, report_dir: Path | None,
                 title: str = "labd campaign report",
                 render: Callable[[Trial], dict[str, bytes]] | None = None) -> None:
        self.campaigns = campaigns
        self.report_dir = report_dir
        self.title = title
        self._render = render or self._draw_here
        self._plotter: figures.TrialPlotter | None = None

    def _draw_here(self, trial: Trial) -> dict[str, bytes]:
        if self._plotter is None:
            self._plotter = figures.TrialPlotter()
        return trial_figures(trial, self._plotter)

    def html(self) -> str:
        trials = sum(len(c.trials) for c in self.campaigns)
        parts = ["<!doctype html>", '<html lang="en"><head><meta charset="utf-8">',
                 f"<title>{_e(self.title)}</title><style>{STYLE}</style></head><body>",
                 f"<header><h1>{_e(self.title)}</h1><p>{trials} trial runs in "
                 f"{len(self.campaigns)} campaign(s); written "
                 f"{_e(datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC'))}.</p></header>"]
        if not self.campaigns:
            parts.append("<p>No trials were recorded for this selection.</p>")
        for campaign in self.campaigns:
            parts.append(self._campaign(campaign))
        parts.append("</body></html>")
        return "\n".join(parts)

    # ----- the campaign page ---------------------------------------------------------------

    def _campaign(self, campaign: CampaignReport) -> str:
        states = {}
        for trial in campaign.trials:
            states[trial.line.state] = states.get(trial.line.state, 0) + 1
        counts = ", ".join(f"{n} {s}" for s, n in sorted(states.items()))
        out = [f'<section class="campaign" data-campaign="{_e(campaign.name)}">',
               f"<h2>Campaign {_e(campaign.name)}</h2>",
               f"<p>{len(campaign.trials)} trial runs: {_e(counts)}.</p>",
               "<h3>Results</h3>", self._results_table(campaign.trials),
               "<h3>Seed Table 1</h3>", self._table1(campaign),
               "<h3>Distributions</h3>", self._distributions(campaign),
               "<h3>The night</h3>", self._night(campaign),
               "<h3>Failures and pauses</h3>", self._incidents(campaign.incidents)]
        comparisons = self._comparisons(campaign.trials)
        if comparisons:
            out += ["<h3>Comparisons</h3>", comparisons]
        out.append("<h3>Trials</h3>")
        out += [self._trial(trial) for trial in campaign.trials]
        out.append("</section>")
        return "\n".join(out)

    def _results_table(self, trials: Sequence[Trial]) -> str:
        head = ("<tr><th>#</th><th>recipe</th><th>kind</th><th>state</th><th>dur s</th>"
                "<th>η meas mm</th><th>η pred mm</th><th>MAE mm</th><th>RMSE mm</th>"
                "<th>max mm</th><th>P2P %</th><th>frames</th><th>drops</th><th>p99 ms</th>"
                "<th>file</th></tr>")
        rows = []
        for trial in trials:
            line = trial.line
            p99 = None if line.stream_p99_s is None else line.stream_p99_s * 1e3
            rows.append(
                f'<tr><td><a href="#{self._anchor(trial)}">{line.result_id}</a></td>'
                f'<td class="text">{_e(line.recipe)}</td><td class="text">{_e(line.kind)}</td>'
                f'<td class="text"><span class="state {_e(line.state)}">{_e(line.state)}</span>'
                f"</td><td>{line.duration_s:.2f}</td><td>{_mm(line.peak_eta_measured_m)}</td>"
                f"<td>{_mm(line.peak_eta_predicted_m)}</td><td>{_mm(line.mae_m)}</td>"
                f"<td>{_mm(line.rmse_m)}</td><td>{_mm(line.max_error_m)}</td>"
                f"<td>{_num(line.p2p_percent, '.1f')}</td><td>{_num(line.frames, 'd')}</td>"
                f"<td>{_num(line.frame_drops, 'd')}</td><td>{_num(p99, '.3f')}</td>"
                f'<td class="text">{_file_link(trial, self.report_dir)}</td></tr>')
        return f"<table>{head}{''.join(rows)}</table>"

    def _table1(self, campaign: CampaignReport) -> str:
        summary = campaign.summary
        if summary is None or not summary.models:
            return "<p>No finished trial has metrics yet.</p>"
        models = list(summary.models)
        head = "<tr><th>metric</th>" + "".join(
            f"<th>{_e(name)} (labd, n)</th>" for name in models) + "<th>seed Table 1</th></tr>"
        rows = []
        for key, (seed_mean, seed_std) in SEED_TABLE1.items():
            cells = []
            for name in models:
                figure = summary.models[name].get(key)
                cells.append("<td>–</td>" if figure is None else
                             f"<td>{figure['mean']:.2f} ± {figure['std']:.2f} "
                             f"({figure['n']})</td>")
            rows.append(f'<tr><td class="text">{_e(key)} ({UNITS[key]})</td>{"".join(cells)}'
                        f"<td>{seed_mean:.1f} ± {seed_std:.1f}</td></tr>")
        return f"<table>{head}{''.join(rows)}</table>"

    def _distributions(self, campaign: CampaignReport) -> str:
        done = [t.line for t in campaign.trials if t.line.state == "done"]
        names = list(dict.fromkeys(name for line in done for name in line.models))
        per_model = {name: {key: [line.models.get(name, {}).get(key) for line in done]
                            for key in ("rmse", "p2p_ratio")} for name in names}
        return _img(figures.distributions_figure(per_model, dict(SEED_TABLE1)),
                    "RMSE and P2P distributions", "RMSE and P2P ratio over the done trials, per "
                    "model; grey band: the seed's mean ± std (Table 1, cf. Fig. 4).",
                    "distributions")

    def _night(self, campaign: CampaignReport) -> str:
        points = [figures.NightPoint(t.line.started_at, t.line.frame_drops, t.line.stream_p99_s,
                                     t.line.state)
                  for t in campaign.trials if t.line.started_at is not None]
        return _img(figures.night_figure(points), "frame drops and stream jitter",
                    "Camera frame drops and the stream's p99 period error per trial, over the "
                    "night; red: trials that did not finish.", "night")

    def _incidents(self, incidents: Sequence[Incident]) -> str:
        if not incidents:
            return "<p>None: every trial finished and the campaign never paused.</p>"
        items = "".join(f"<li><b>{_e(i.event)}</b> {_e(_when(i.at))}: {_e(i.message)}</li>"
                        for i in incidents)
        return f'<ul class="incidents">{items}</ul>'

    def _comparisons(self, trials: Sequence[Trial]) -> str:
        """Unshaped vs ZV vs time-scaled ZV (§4.3), the OCP goals (Fig. 5), hybrid (Fig. 6):
        the first done trial of each variant, drawn when the campaign has two or more; and the
        planner's iterations of every recipe planned on a learned model."""
        first: dict[str, Trial] = {}
        for trial in trials:
            if trial.line.state == "done" and trial.file.readable and len(trial.file.eta):
                first.setdefault(trial.variant, trial)
        groups = {
            "Input shaping (seed §4.3): unshaped, ZV and time-scaled ZV":
                [v for v in first if v.startswith("unshaped") or v.startswith("ZV")],
            "Optimal-control goals (seed Fig. 5)": [v for v in first if v.startswith("OCP")],
            "Hybrid OCP + ZV against its parts (seed Fig. 6)":
                [v for v in first if v.startswith("hybrid")
                 or (v.startswith(("ZV", "OCP")) and any(x.startswith("hybrid") for x in first))],
        }
        out = []
        for title, variants in groups.items():
            if len(variants) < 2:
                continue
            traces = [(v, first[v].file.eta, first[v].line.peak_eta_predicted_m)
                      for v in variants]
            out.append(f"<h4>{_e(title)}</h4>" + _img(
                figures.comparison_figure(traces), title,
                "Measured η of the first done trial of each variant, and the peaks measured "
                "and predicted.", "comparison"))
        out += [self._learning(trial) for trial in trials if _learned_iterations(trial)]
        return "\n".join(out)

    @staticmethod
    def _learning(trial: Trial) -> str:
        meta = trial.file.recipe.get("meta") or {}
        model = (meta.get("learned_model") or {}).get("name", "a learned model")
        title = f"Learning iterations: {trial.line.recipe} planned on {model}"
        peaks = {str(k): float(v) for k, v in (meta.get("predicted_peaks_m") or {}).items()
                 if isinstance(v, int | float)}
        return f"<h4>{_e(title)}</h4>" + _img(
            figures.learning_figure(_learned_iterations(trial),
                                    measured_peak_m=trial.line.peak_eta_measured_m,
                                    predicted_peaks_m=peaks),
            title, f"{meta.get('learned_method', 'the planner')}: the learned model's peak at "
                   "each iteration, against the final profile's predictions and the measured "
                   "peak.", "learning")

    # ----- one trial ---------------------------------------------------------------------

    @staticmethod
    def _anchor(trial: Trial) -> str:
        return f"trial-{trial.line.campaign_id}-{trial.line.result_id}"

    def _trial(self, trial: Trial) -> str:
        line, file = trial.line, trial.file
        out = [f'<section class="trial" id="{self._anchor(trial)}" '
               f'data-result="{line.result_id}" data-file-state="{_e(file.state.value)}">',
               f"<h4>#{line.result_id} {_e(line.recipe)} "
               f'<span class="state {_e(line.state)}">{_e(line.state)}</span></h4>',
               f"<p>{_e(trial.variant)}, {line.duration_s:.2f} s, attempt {line.attempt}, "
               f"started {_e(_when(line.started_at))}. File: "
               f"{_file_link(trial, self.report_dir)}"
               + (f" — {_e(file.note)}" if file.note else "") + "</p>",
               self._metrics(trial)]
        if file.readable:
            for kind, data in self._render(trial).items():
                out.append(_img(data, f"{kind} of {line.recipe}", _CAPTIONS[kind], kind))
        elif file.state != FileState.NOT_RECORDED:
            out.append(f"<p class=\"file {_e(file.state.value)}\">The trial's file is "
                       f"{_e(file.state.value)}: {_e(file.note)}. Its journal figures are above."
                       "</p>")
        out.append("</section>")
        return "\n".join(out)

    @staticmethod
    def _metrics(trial: Trial) -> str:
        line = trial.line
        head = "<tr><th>model</th><th>MAE mm</th><th>RMSE mm</th><th>max mm</th><th>P2P %</th></tr>"
        rows = "".join(
            f'<tr><td class="text">{_e(name)}</td><td>{_mm(m.get("mae"))}</td>'
            f'<td>{_mm(m.get("rmse"))}</td><td>{_mm(m.get("max_error"))}</td>'
            f'<td>{_num(m.get("p2p_ratio"), ".1f")}</td></tr>'
            for name, m in line.models.items())
        p99 = None if line.stream_p99_s is None else line.stream_p99_s * 1e3
        facts = (f"<p>peak η measured {_mm(line.peak_eta_measured_m)} mm, predicted "
                 f"{_mm(line.peak_eta_predicted_m)} mm; frames {_num(line.frames, 'd')}, "
                 f"drops {_num(line.frame_drops, 'd')}; stream p99 {_num(p99, '.3f')} ms; "
                 f"settle wait before it {_num(line.settle_wait_s, '.2f')} s.{_delay(line)}</p>")
        error = trial.file.trial_row.get("error")
        reason = f"<p><b>Reason:</b> {_e(error)}</p>" if error else ""
        table = f"<table>{head}{rows}</table>" if rows else ""
        return facts + reason + table


def _delay(line: TrialLine) -> str:
    """Where the prediction was put: the arm's actuation delay after the first setpoint."""
    if line.actuation_delay_s is None:
        return ""
    how = "measured on the trial" if line.actuation_measured else "configured"
    return (f" Predictions start {line.actuation_delay_s * 1e3:.1f} ms after the first setpoint"
            f" ({how} actuation delay).")


_CAPTIONS = {
    "eta": "Measured η (dots) against every model's prediction; dashed: the recipe's η limit; "
           "shaded: the settle window after the motion.",
    "motion": "Commanded and fed-back position, velocity and acceleration along the flask axis "
              "(fed back: the actual pose on the axis, on the 4 ms grid, derivatives smoothed "
              "over 20 ms).",
    "camera": "The camera frame at the peak of |η|, with the fitted surface line.",
}


def _learned_iterations(trial: Trial) -> list[dict[str, object]]:
    """The planner's iterations when the recipe was planned on a learned model (`plans.ocp.
    learned` writes them into the recipe's meta), else []."""
    meta = trial.file.recipe.get("meta") if trial.file.recipe else None
    iterations = meta.get("learned_iterations") if isinstance(meta, dict) else None
    if not isinstance(iterations, list):
        return []
    return [it for it in iterations if isinstance(it, dict)]


def eta_limit_of(trial: Trial) -> float | None:
    """The η bound the recipe was planned to (optimal control's `eta_max`), if any (m)."""
    meta = trial.file.recipe.get("meta") if trial.file.recipe else None
    problem = meta.get("problem") if isinstance(meta, dict) else None
    limit = problem.get("eta_max") if isinstance(problem, dict) else None
    return float(limit) if isinstance(limit, int | float) else None


def trial_figures(trial: Trial, plotter: figures.TrialPlotter) -> dict[str, bytes]:
    """The per-trial figures of a readable file, by kind (eta, motion, camera)."""
    out = {"eta": plotter.eta(trial.file, eta_limit_m=eta_limit_of(trial)),
           "motion": plotter.motion(trial.file)}
    if trial.file.peak is not None:
        out["camera"] = plotter.camera(trial.file.peak)
    return out
