"""The report's figures, drawn off-screen with matplotlib's Agg canvas and returned as PNG bytes.

No pyplot: each figure is its own `Figure` on its own canvas, so nothing global is touched and
the daemon can draw a report in a worker thread. Values arrive in SI and are drawn in mm, ms and
% (the units a lab engineer reads).
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from labd.report.trial_file import PeakFrame, Series, TrialFile

DPI = 80
MEASURED = "#111111"
MODEL_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b")
COMMANDED, FED_BACK = "#1f77b4", "#ff7f0e"


def png(figure: Figure) -> bytes:
    """The figure as PNG bytes (white background, tight layout)."""
    FigureCanvasAgg(figure)
    buffer = io.BytesIO()
    # zlib level 1: a third of the encoding time of the default 6, for files ~20 % larger
    figure.savefig(buffer, format="png", dpi=DPI, facecolor="white",
                   pil_kwargs={"compress_level": 1})
    return buffer.getvalue()


def _figure(width_in: float, height_in: float, **margins: float) -> Figure:
    """A figure with fixed margins (fractions of the figure): matplotlib's automatic layouts
    double the drawing time, and a 50-trial report draws 150 figures."""
    figure = Figure(figsize=(width_in, height_in))
    figure.subplots_adjust(**{"left": 0.09, "right": 0.98, "top": 0.95, "bottom": 0.16,
                              **margins})
    return figure


def _few_ticks(axes, y_bins: int = 4) -> None:  # type: ignore[no-untyped-def]
    """Fewer tick labels: drawing text is most of what a figure costs."""
    axes.xaxis.set_major_locator(MaxNLocator(nbins=8))
    axes.yaxis.set_major_locator(MaxNLocator(nbins=y_bins))


def _no_data(axes, text: str) -> None:  # type: ignore[no-untyped-def]
    axes.text(0.5, 0.5, text, ha="center", va="center", transform=axes.transAxes, color="#888")
    axes.set_xticks([])
    axes.set_yticks([])


# ----- per trial -----------------------------------------------------------------------------

def _clear(axes) -> None:  # type: ignore[no-untyped-def]
    """Remove what the last trial drew, keeping the axes, their ticks and labels."""
    for artist in [*axes.lines, *axes.collections, *axes.patches, *axes.images, *axes.texts]:
        artist.remove()
    if (legend := axes.get_legend()) is not None:
        legend.remove()


def _rescale(axes) -> None:  # type: ignore[no-untyped-def]
    axes.relim()
    axes.autoscale_view()


class TrialPlotter:
    """Draws the per-trial figures, reusing one figure of each kind from trial to trial.

    Creating axes and their ticks is half of matplotlib's cost per figure; a report of a
    night's campaign draws three figures per trial, so the axes are made once and only the data
    changes. One plotter per thread."""

    def __init__(self) -> None:
        self._eta = _figure(7.5, 2.8)
        self._eta_axes = self._eta.add_subplot()
        self._eta_axes.set_xlabel("time from the first setpoint (s)")
        self._eta_axes.set_ylabel("η at the wall (mm)")
        self._eta_axes.grid(alpha=0.3)
        _few_ticks(self._eta_axes, y_bins=5)
        self._motion = _figure(7.5, 3.6, bottom=0.12, hspace=0.12)
        self._motion_rows = self._motion.subplots(3, 1, sharex=True)
        for axes, (_, label, _) in zip(self._motion_rows, _MOTION_ROWS, strict=True):
            axes.set_ylabel(label, fontsize=8)
            axes.grid(alpha=0.3)
            _few_ticks(axes, y_bins=3)
        self._motion_rows[-1].set_xlabel("time from the first setpoint (s)")
        self._cameras: dict[tuple[int, int], tuple[Figure, object]] = {}

    def eta(self, trial: TrialFile, *, eta_limit_m: float | None) -> bytes:
        """Measured η against every model's prediction, the ±limit, and the settle window
        shaded (from `motion_done` to the end of the recording)."""
        axes = self._eta_axes
        _clear(axes)
        for colour, (name, series) in zip(MODEL_COLOURS, trial.models.items(), strict=False):
            axes.plot(series.t, series.y * 1e3, color=colour, lw=1.2, label=f"predicted: {name}")
        if len(trial.eta):
            axes.plot(trial.eta.t, trial.eta.y * 1e3, ".", color=MEASURED, ms=2,
                      label="measured")
        if not len(trial.eta) and not trial.models:
            axes.text(0.5, 0.5, "no η in the file", ha="center", transform=axes.transAxes)
        motion_done = next((e.t for e in trial.events if e.kind == "motion_done"), None)
        end = max((s.t[-1] for s in (trial.eta, *trial.models.values()) if len(s)),
                  default=None)
        _rescale(axes)
        if motion_done is not None and end is not None and end > motion_done:
            axes.axvspan(motion_done, end, color="#e8f0e8", label="settle window", zorder=0)
        if eta_limit_m is not None:
            for sign in (1, -1):
                axes.axhline(sign * eta_limit_m * 1e3, color="#c00", ls="--", lw=0.9,
                             label="η limit" if sign > 0 else None)
            low, high = axes.get_ylim()
            axes.set_ylim(min(low, -1.1 * eta_limit_m * 1e3), max(high, 1.1 * eta_limit_m * 1e3))
        axes.legend(fontsize=7, loc="upper right", ncols=2)
        return png(self._eta)

    def motion(self, trial: TrialFile) -> bytes:
        """Commanded and fed-back position (mm), velocity (m/s) and acceleration (m/s²)."""
        for axes, (key, _, scale) in zip(self._motion_rows, _MOTION_ROWS, strict=True):
            _clear(axes)
            commanded, fed_back = trial.setpoint.get(key), trial.feedback.get(key)
            if commanded is None:
                axes.text(0.5, 0.5, "no setpoints in the file", ha="center",
                          transform=axes.transAxes)
                continue
            axes.plot(commanded.t, commanded.y * scale, color=COMMANDED, lw=1.2,
                      label="commanded")
            if fed_back is not None:
                axes.plot(fed_back.t, fed_back.y * scale, color=FED_BACK, lw=0.9, alpha=0.9,
                          label="fed back")
            _rescale(axes)
        self._motion_rows[0].legend(fontsize=7, loc="upper left")
        return png(self._motion)

    def camera(self, peak: PeakFrame) -> bytes:
        """The camera frame at the peak of |η|, with the fitted surface line drawn over it."""
        height, width = peak.image.shape
        if (height, width) not in self._cameras:
            figure = _figure(7.5, max(1.2, 7.5 * height / width + 0.4), left=0.01, right=0.99,
                             bottom=0.01, top=0.9)
            axes = figure.add_subplot()
            axes.set_axis_off()
            self._cameras[(height, width)] = (figure, axes)
        figure, axes = self._cameras[(height, width)]
        _clear(axes)  # type: ignore[arg-type]
        axes.imshow(peak.image, cmap="gray", vmin=0, vmax=255,  # type: ignore[attr-defined]
                    interpolation="nearest")
        if peak.image_slope is not None and peak.intercept_px is not None:
            columns = np.array([0.0, width - 1.0])
            axes.plot(columns, peak.intercept_px + peak.image_slope * columns,  # type: ignore[attr-defined]
                      color="#ff2020", lw=1.5, label="fitted surface")
            axes.legend(fontsize=7, loc="upper right")  # type: ignore[attr-defined]
        axes.set_title(f"frame {peak.frame_id} at t = {peak.t:.3f} s, "  # type: ignore[attr-defined]
                       f"η = {peak.eta_m * 1e3:.2f} mm", fontsize=9)
        axes.set_xlim(0, width - 1)  # type: ignore[attr-defined]
        axes.set_ylim(height - 1, 0)  # type: ignore[attr-defined]
        return png(figure)


_MOTION_ROWS = (("s", "position (mm)", 1e3), ("v", "velocity (m/s)", 1.0),
                ("a", "acceleration (m/s²)", 1.0))


# ----- campaign ------------------------------------------------------------------------------

@dataclass(frozen=True)
class NightPoint:
    """One trial on the night's time line: start (Unix s), drops, stream p99 (s), state."""

    started_at: float
    frame_drops: int | None
    stream_p99_s: float | None
    state: str


def distributions_figure(per_model: dict[str, dict[str, list[float]]],
                         seed: dict[str, tuple[float, float]]) -> bytes:
    """RMSE (mm) and P2P ratio (%) over the trials, one histogram per model, the seed's mean
    ± std as a band (the style of the seed's Fig. 4). `per_model[name]["rmse"]` in m."""
    figure = _figure(7.5, 2.8, left=0.07, wspace=0.25)
    panels = figure.subplots(1, 2)
    for axes, (key, label, scale) in zip(panels, (("rmse", "RMSE (mm)", 1e3),
                                                  ("p2p_ratio", "P2P ratio (%)", 1.0)),
                                         strict=True):
        values = {name: np.array([v for v in figures.get(key, []) if v is not None]) * scale
                  for name, figures in per_model.items()}
        values = {name: v[np.isfinite(v)] for name, v in values.items()}
        everything = np.concatenate([v for v in values.values() if v.size] or [np.zeros(0)])
        if not everything.size:
            _no_data(axes, f"no {label} yet")
            continue
        low, high = float(everything.min()), float(everything.max())
        if high - low < 1e-9:
            low, high = low - 0.5, high + 0.5
        bins = np.linspace(low, high, 16)
        for colour, (name, v) in zip(MODEL_COLOURS, values.items(), strict=False):
            if v.size:
                axes.hist(v, bins=bins, histtype="stepfilled", alpha=0.35, color=colour,
                          edgecolor=colour, label=f"{name} (n={v.size})")
                axes.axvline(float(v.mean()), color=colour, lw=1.2)
        if key in seed:
            mean, std = seed[key]
            axes.axvspan(mean - std, mean + std, color="#bbb", alpha=0.25, label="seed mean ± std")
            axes.axvline(mean, color="#666", ls="--", lw=1)
        axes.set_xlabel(label)
        axes.set_ylabel("trials")
        axes.grid(alpha=0.3)
        axes.legend(fontsize=7)
    return png(figure)


def night_figure(points: Sequence[NightPoint]) -> bytes:
    """Frame drops and stream jitter (p99 period error, ms) per trial over the night; failed
    trials marked in red."""
    figure = _figure(7.5, 3.0, bottom=0.14, hspace=0.12)
    drops_axes, jitter_axes = figure.subplots(2, 1, sharex=True)
    timed = [p for p in points if p.started_at is not None]
    if not timed:
        _no_data(drops_axes, "no trial started")
        _no_data(jitter_axes, "")
        return png(figure)
    start = min(p.started_at for p in timed)
    hours = np.array([(p.started_at - start) / 3600 for p in timed])
    drops = np.array([p.frame_drops or 0 for p in timed], dtype=float)
    jitter = np.array([np.nan if p.stream_p99_s is None else p.stream_p99_s * 1e3
                       for p in timed])
    failed = np.array([p.state != "done" for p in timed])
    width = max(float(np.ptp(hours)) / max(len(timed), 1) * 0.8, 1e-4)
    drops_axes.bar(hours, drops, width=width, color=np.where(failed, "#d62728", "#1f77b4"))
    drops_axes.set_ylabel("frame drops", fontsize=8)
    jitter_axes.plot(hours, jitter, ".-", color="#1f77b4", ms=4, lw=0.8)
    if failed.any():
        jitter_axes.plot(hours[failed], np.nan_to_num(jitter[failed]), "x", color="#d62728",
                         label="not done")
        jitter_axes.legend(fontsize=7)
    jitter_axes.set_ylabel("stream p99 (ms)", fontsize=8)
    jitter_axes.set_xlabel("hours since the first trial")
    for axes in (drops_axes, jitter_axes):
        axes.grid(alpha=0.3)
    return png(figure)


def comparison_figure(traces: Sequence[tuple[str, Series, float | None]]) -> bytes:
    """Measured η of one trial per variant overlaid, and the peak |η| (mm) of each: the
    seed's comparisons (§4.3 shaping, Fig. 5 goals, Fig. 6 hybrid, learning iterations).
    `traces` are (label, measured η, predicted peak m or None)."""
    figure = _figure(7.5, 2.8, left=0.08, wspace=0.45)
    lines_axes, bars_axes = figure.subplots(1, 2, width_ratios=(2, 1))
    labels, peaks, predicted = [], [], []
    for colour, (label, series, predicted_peak) in zip(MODEL_COLOURS * 4, traces, strict=False):
        if len(series):
            lines_axes.plot(series.t, series.y * 1e3, lw=1, color=colour, label=label)
        labels.append(label)
        peaks.append(float(np.max(np.abs(series.y))) * 1e3 if len(series) else np.nan)
        predicted.append(np.nan if predicted_peak is None else predicted_peak * 1e3)
    lines_axes.set_xlabel("time from the first setpoint (s)")
    lines_axes.set_ylabel("measured η (mm)")
    lines_axes.grid(alpha=0.3)
    lines_axes.legend(fontsize=7)
    where = np.arange(len(labels))
    bars_axes.barh(where + 0.2, peaks, height=0.4, color="#111", label="measured")
    bars_axes.barh(where - 0.2, predicted, height=0.4, color=MODEL_COLOURS[0], label="predicted")
    bars_axes.set_yticks(where, labels, fontsize=7)
    bars_axes.invert_yaxis()
    bars_axes.set_xlabel("peak |η| (mm)")
    bars_axes.legend(fontsize=7)
    bars_axes.grid(alpha=0.3, axis="x")
    return png(figure)


def learning_figure(iterations: Sequence[dict[str, object]], *, measured_peak_m: float | None,
                    predicted_peaks_m: dict[str, float]) -> bytes:
    """A recipe planned on a learned model: the learned model's predicted peak |η| (mm) at each
    iteration of the planner (filled: kept, hollow: rejected), against the peak the trial
    measured and each model's prediction for the final profile."""
    figure = _figure(7.5, 2.6, left=0.08, right=0.78, bottom=0.2)
    axes = figure.add_subplot()
    axes.xaxis.set_major_locator(MaxNLocator(integer=True))
    index = np.array([float(it.get("index", i)) for i, it in enumerate(iterations)])  # type: ignore[arg-type]
    peaks = np.array([float(it.get("learned_peak_m", np.nan)) for it in iterations]) * 1e3  # type: ignore[arg-type]
    kept = np.array([bool(it.get("accepted")) for it in iterations])
    axes.plot(index, peaks, "-", color="#888", lw=0.8)
    axes.plot(index[kept], peaks[kept], "o", color=MODEL_COLOURS[1], label="kept")
    axes.plot(index[~kept], peaks[~kept], "o", mfc="none", color=MODEL_COLOURS[1],
              label="rejected")
    for colour, (name, peak) in zip(MODEL_COLOURS, predicted_peaks_m.items(), strict=False):
        axes.axhline(peak * 1e3, color=colour, ls=":", lw=1, label=f"final, {name}")
    if measured_peak_m is not None:
        axes.axhline(measured_peak_m * 1e3, color=MEASURED, lw=1.5, label="measured")
    axes.set_xlabel("planner iteration")
    axes.set_ylabel("peak |η| (mm)")
    axes.grid(alpha=0.3)
    axes.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return png(figure)
