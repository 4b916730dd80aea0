"""Benchmark: the MCAP recorder under a trial's full stream, paced in real time.

The stream: 180 fps ROI frames (1920×400 Mono8, rendered by the twin: backlit flask, noise,
fall-off, meniscus, droplets), 180 Hz measured η, 250 Hz setpoints, feedback and model η.
Frames are pre-rendered (a distinct set, cycled) so the benchmark measures the recorder, not
the renderer.

1. Real time, lz4 (the contract): drops, the writer thread's and the process's CPU share, the
   event-loop cost of a call and its wake-up lateness (baseline: the same loop feeding nothing),
   MB/s, lz4's compression ratio, flush latency, queue high water.
2. As fast as possible, the writer's own path (serialise, compress, write, flush every 100 ms of
   data) with lz4 and with zstd, the baseline docs/architecture.md rejects: real-time factor each.
3. Real time, zstd: what that baseline does to the queue when it is used for a whole trial.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType

from drivers.twin.render import Droplets, LightProfile, Meniscus, RenderSpec, render_frame
from labd.recorder import Recorder, RecordingStats, TrialRecording
from labd.recorder.mcap_file import OpeningRecords, TrialFile
from labd.recorder.topics import Feedback, ModelEta, Setpoint, SurfaceEta
from labd.recorder.trial import DEFAULT_QUEUE_BYTES

FPS = 180.0
TICK_HZ = 250.0
REALTIME_S = 20.0
ZSTD_REALTIME_S = 10.0
BASELINE_S = 5.0
THROUGHPUT_FRAMES = 720  # 4 s of frames, with their share of JSON messages
DISTINCT_FRAMES = 24  # more than one chunk's worth, so no chunk holds two identical frames
FRAMES_PER_CHUNK = 18  # 100 ms at 180 fps: the flush cadence
POSE = {"x_mm": 400.0, "y_mm": 0.0, "z_mm": 300.0, "o_deg": 0.0, "a_deg": 180.0, "t_deg": 0.0}


def render_frames() -> list[np.ndarray]:
    spec = RenderSpec(light=LightProfile(falloff=0.3, centre=(0.45, 0.4)),
                      meniscus=Meniscus(), droplets=Droplets())
    rng = np.random.default_rng(2026)
    etas = 0.004 * np.sin(np.linspace(0, 2 * np.pi, DISTINCT_FRAMES, endpoint=False))
    return [render_frame(spec, float(eta), rng)[0] for eta in etas]


def setpoint(k: int) -> dict[str, object]:
    return {"seq": k, "s": 1e-4 * k, "v": 0.05, "a": 0.4, "pose": {**POSE, "x_mm": 400 + 0.1 * k}}


def feedback(k: int) -> dict[str, object]:
    return {"pose": POSE, "buffer_length": 5, "rtc_switch": True, "error_code": 0, "seq": k}


def surface(frame_id: int) -> dict[str, object]:
    return {"frame_id": frame_id, "ok": True, "eta_m": 0.0012, "theta_rad": 0.04, "slope": 0.04,
            "residual_px": 0.21, "points_used": 1890, "coverage": 0.98}


@dataclass
class PacedRun:
    stats: RecordingStats
    wall_s: float
    process_cpu_s: float
    loop_cpu_s: float
    frame_call_us: list[float]
    lateness_ms: list[float]
    frames_in_file: int
    finish_s: float


class Unrecorded:
    """The baseline for the loop's timing: the same calls, recording nothing."""

    def image(self, t_ns: int, frame_id: int, image: np.ndarray) -> bool:
        return True

    def eta(self, t_ns: int, surface: dict[str, object]) -> bool:
        return True

    def setpoint(self, t_ns: int, setpoint: dict[str, object]) -> bool:
        return True

    def feedback(self, t_ns: int, feedback: dict[str, object]) -> bool:
        return True

    def model_eta(self, t_ns: int, predictions: dict[str, object]) -> bool:
        return True


async def pace(sink: TrialRecording | Unrecorded, frames: list[np.ndarray],
               duration_s: float) -> tuple[list[float], list[float]]:
    """Feed every topic at its rate against the monotonic clock, as the scheduler will;
    returns the image() call times (µs) and how late each wake-up was (ms)."""
    n_frames, n_ticks = int(duration_s * FPS), int(duration_s * TICK_HZ)
    frame_period, tick_period = 1e9 / FPS, 1e9 / TICK_HZ
    frame_k = tick_k = 0
    frame_call_us: list[float] = []
    lateness_ms: list[float] = []
    start = time.monotonic_ns()
    while frame_k < n_frames or tick_k < n_ticks:
        next_frame = start + int(frame_k * frame_period) if frame_k < n_frames else None
        next_tick = start + int(tick_k * tick_period) if tick_k < n_ticks else None
        due = min(t for t in (next_frame, next_tick) if t is not None)
        delay = due - time.monotonic_ns()
        if delay > 0:
            await asyncio.sleep(delay / 1e9)
        now = time.monotonic_ns()
        lateness_ms.append((now - due) / 1e6)
        while frame_k < n_frames and start + int(frame_k * frame_period) <= now:
            t = start + int(frame_k * frame_period)
            before = time.perf_counter_ns()
            sink.image(t, frame_k, frames[frame_k % len(frames)])
            frame_call_us.append((time.perf_counter_ns() - before) / 1e3)
            sink.eta(t, surface(frame_k))
            frame_k += 1
        while tick_k < n_ticks and start + int(tick_k * tick_period) <= now:
            t = start + int(tick_k * tick_period)
            sink.setpoint(t, setpoint(tick_k))
            sink.feedback(t, feedback(tick_k))
            sink.model_eta(t, {"analytic": -1e-5 * tick_k, "enhanced": -1.1e-5 * tick_k})
            tick_k += 1
    return frame_call_us, lateness_ms


async def paced_run(recorder: Recorder, frames: list[np.ndarray], duration_s: float) -> PacedRun:
    """One trial recorded in real time, closed, and its frames counted in the file."""
    recording = recorder.open_trial("bench", 1, "realtime", recipe_json=json.dumps({"n": 1}),
                                    config={"bench": True}, calibration=None)
    cpu0, loop0 = time.process_time(), time.thread_time()
    start = time.monotonic_ns()
    frame_call_us, lateness_ms = await pace(recording, frames, duration_s)
    fed = time.monotonic_ns()
    path = await asyncio.wrap_future(recording.finish({"bench": True}, "completed"))
    done = time.monotonic_ns()
    run = PacedRun(stats=recording.stats(), wall_s=(done - start) / 1e9,
                   process_cpu_s=time.process_time() - cpu0, loop_cpu_s=time.thread_time() - loop0,
                   frame_call_us=frame_call_us, lateness_ms=lateness_ms,
                   frames_in_file=count_frames(path), finish_s=(done - fed) / 1e9)
    path.unlink()
    return run


def count_frames(path: Path) -> int:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    image_channel = next(c.id for c in summary.channels.values() if c.topic == "/camera/image")
    return summary.statistics.channel_message_counts.get(image_channel, 0)


@dataclass
class Throughput:
    realtime_factor: float  # data seconds written per wall second
    cpu_per_data_s: float  # CPU seconds the writing took per data second (cores needed)
    payload_mb: float
    file_mb: float

    @property
    def ratio(self) -> float:
        return self.payload_mb / self.file_mb


def writer_throughput(directory: Path, frames: list[np.ndarray],
                      compression: CompressionType) -> Throughput:
    """The writer thread's work with nothing waiting on the clock: serialise, compress, write,
    and flush after every 100 ms of data, for THROUGHPUT_FRAMES frames and their JSON share."""
    opening = OpeningRecords(recipe_json="{}", recipe={}, config={}, calibration={},
                             versions={}, clock={}, attachment_time_ns=0)
    trial = TrialFile(directory / f"throughput-{compression.name}.mcap", opening,
                      compression=compression)
    trial.open()
    payload = 0
    ticks_per_frame = TICK_HZ / FPS
    tick = 0
    t0 = 1_800_000_000_000_000_000
    start, cpu_start = time.perf_counter(), time.thread_time()
    for k in range(THROUGHPUT_FRAMES):
        t = t0 + int(k * 1e9 / FPS)
        payload += trial.write_image(t, k, frames[k % len(frames)], "camera")
        payload += trial.write_json("/slosh/eta", t, k, SurfaceEta.model_validate(surface(k)))
        while tick < (k + 1) * ticks_per_frame:
            tt = t0 + int(tick * 1e9 / TICK_HZ)
            payload += trial.write_json("/robot/setpoint", tt, tick,
                                        Setpoint.model_validate(setpoint(tick)))
            payload += trial.write_json("/robot/feedback", tt, tick,
                                        Feedback.model_validate(feedback(tick)))
            payload += trial.write_json("/model/eta", tt, tick,
                                        ModelEta.model_validate({"analytic": 0.0}))
            tick += 1
        if k % FRAMES_PER_CHUNK == FRAMES_PER_CHUNK - 1:
            trial.flush()
    path = trial.finish({})
    elapsed, cpu = time.perf_counter() - start, time.thread_time() - cpu_start
    size = path.stat().st_size
    path.unlink()
    data_s = THROUGHPUT_FRAMES / FPS
    return Throughput(realtime_factor=data_s / elapsed, cpu_per_data_s=cpu / data_s,
                      payload_mb=payload / 1e6, file_mb=size / 1e6)


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def report_paced(name: str, run: PacedRun, duration_s: float,
                 baseline_lateness_ms: list[float]) -> None:
    s = run.stats
    frames_offered = int(duration_s * FPS)
    frame_period_us = 1e6 / FPS
    call_p99 = percentile(run.frame_call_us, 99)
    print(f"[{name}] {duration_s:.0f} s paced, {frames_offered} frames offered")
    print(f"  frames in file          {run.frames_in_file} of {frames_offered}; dropped "
          f"{s.dropped.get('/camera/image', 0)} (target 0), all topics dropped "
          f"{s.messages_dropped}, lost {s.lost}")
    data_s = s.written.get("/camera/image", 0) / FPS
    print(f"  writer thread CPU       {100 * s.writer_cpu_s / run.wall_s:5.1f} % of one core "
          f"over the run; {s.writer_cpu_s / data_s:.2f} core-s per s of data written "
          f"(budget 1 core: {s.writer_cpu_s / data_s:.2f}×)")
    print(f"  process CPU             {100 * run.process_cpu_s / run.wall_s:5.1f} % of one core;"
          f" event-loop thread {100 * run.loop_cpu_s / run.wall_s:4.1f} %")
    print(f"  loop cost of image()    median {statistics.median(run.frame_call_us):.1f} µs, "
          f"p99 {call_p99:.1f} µs = {call_p99 / frame_period_us:.4f}× the frame period")
    late_p99, base_p99 = percentile(run.lateness_ms, 99), percentile(baseline_lateness_ms, 99)
    print(f"  loop wake-up lateness   p99 {late_p99:.2f} ms, max {max(run.lateness_ms):.2f} ms; "
          f"without a recorder p99 {base_p99:.2f} ms ({late_p99 / base_p99:.2f}×)")
    print(f"  written                 {s.file_bytes / 1e6 / run.wall_s:6.1f} MB/s to disk, "
          f"{s.payload_bytes / 1e6 / run.wall_s:6.1f} MB/s of messages; compression ratio "
          f"{s.payload_bytes / s.file_bytes:.3f}")
    print(f"  flush latency max       {1e3 * s.max_flush_latency_s:6.1f} ms "
          f"(target 100 ms: {s.max_flush_latency_s / 0.1:.2f}×); {s.flushes} flushes")
    print(f"  queue high water        {s.queue_high_water_bytes / 1e6:6.1f} MB, "
          f"{s.queue_high_water_messages} messages (budget {DEFAULT_QUEUE_BYTES / 1e6:.0f} MB: "
          f"{s.queue_high_water_bytes / DEFAULT_QUEUE_BYTES:.3f}×)")
    print(f"  finish (close, fsync)   {1e3 * run.finish_s:6.1f} ms")


def main() -> int:
    load_at_start = os.getloadavg()[0]
    directory = Path(tempfile.mkdtemp(prefix="bench_recorder_"))
    try:
        t = time.perf_counter()
        frames = render_frames()
        print(f"pre-rendered {len(frames)} frames {frames[0].shape[1]}×{frames[0].shape[0]} "
              f"(mean {np.mean(frames[0]):.0f} DN) in {time.perf_counter() - t:.1f} s")

        _, baseline_lateness = asyncio.run(pace(Unrecorded(), frames, BASELINE_S))
        print(f"[loop alone, {BASELINE_S:.0f} s, no recorder] wake-up lateness p99 "
              f"{percentile(baseline_lateness, 99):.2f} ms (the baseline below)")
        lz4_run = asyncio.run(paced_run(Recorder(directory), frames, REALTIME_S))
        report_paced("lz4, real time", lz4_run, REALTIME_S, baseline_lateness)

        lz4 = writer_throughput(directory, frames, CompressionType.LZ4)
        zstd = writer_throughput(directory, frames, CompressionType.ZSTD)
        print("[writer throughput, as fast as possible, one thread]")
        for name, result in (("lz4 ", lz4), ("zstd", zstd)):
            print(f"  {name}  {result.realtime_factor:5.2f}× real time, "
                  f"{result.cpu_per_data_s:.2f} core-s per s of data, "
                  f"ratio {result.ratio:.3f}{'  (baseline)' if name == 'zstd' else ''}")
        print(f"  lz4 / zstd speed        {lz4.realtime_factor / zstd.realtime_factor:.2f}×; "
              f"zstd files are {lz4.file_mb / zstd.file_mb:.2f}× smaller")

        zstd_run = asyncio.run(paced_run(Recorder(directory, compression=CompressionType.ZSTD),
                                         frames, ZSTD_REALTIME_S))
        report_paced("zstd baseline, real time", zstd_run, ZSTD_REALTIME_S, baseline_lateness)
        def cpu_per_data_s(run: PacedRun) -> float:
            return run.stats.writer_cpu_s / (run.stats.written["/camera/image"] / FPS)

        print(f"  writer core-s per s of data, lz4 / zstd  "
              f"{cpu_per_data_s(lz4_run) / cpu_per_data_s(zstd_run):.2f}×")
        print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores at the end "
              f"(at the start {load_at_start:.1f}): figures are from a shared machine")
        return 0
    finally:
        shutil.rmtree(directory, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
