"""RT stream timing: a 60 s recipe streamed to the controller emulator, unloaded and under load.

The emulator runs in its own process (as the F60 is its own machine). The load is a stand-in for
the daemon's heavy work: a thread that, at 180 fps, builds a Mono8 ROI frame, runs an OpenCV/NumPy
surface extraction on it (blur, vertical Sobel, edge fit) and writes it, with two JSON messages,
to an MCAP file with lz4 chunks. Runs, in this order:

  platform     a bare sleep-then-spin timer loop (SCHED_FIFO), no KRNX: this machine's own jitter
  unloaded     the streamer (thread mode), no load: the baseline of the loaded runs
  loaded       the streamer under load, in the RT process (`ProcessKrnx`) and in a thread

Targets: |period error| p99 < 0.5 ms, max < 2 ms, 0 missed cycles.

    python benchmarks/bench_rt.py [--seconds 60] [--thread-seconds 15] [--baseline-seconds 10]
"""

from __future__ import annotations

import argparse
import functools
import json
import multiprocessing as mp
import os
import tempfile
import threading
import time
from multiprocessing.connection import Connection
from pathlib import Path

import cv2
import numpy as np
from mcap.writer import CompressionType, Writer

from drivers.kawasaki.emulator_client import EmulatorKrnx
from drivers.kawasaki.krnx import KrnxApi, RtcInfo
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.rt_process import ProcessKrnx
from drivers.kawasaki.streaming import streaming_for
from drivers.kawasaki.timing import TimingStats
from plans.recipe import Recipe

DT = 0.004
ROI = (400, 640)  # rows, columns of the camera ROI (Mono8), the configured default
ROTATE_S = 10.0  # start a new MCAP file (and delete the old) this often, to bound disk use
FPS = 180


def serve_emulator(pipe: Connection) -> None:
    """Child process: run the emulator; answer 'underruns' until the parent says stop."""
    from drivers.kawasaki.emulator import Emulator, EmulatorConfig

    with Emulator(EmulatorConfig(drift_ppm=30)) as emulator:
        pipe.send(emulator.rtc_address)
        while pipe.recv() == "underruns":
            pipe.send(emulator.model.underruns)


def back_and_forth(seconds: float, stroke: float = 0.1, move: float = 1.5,
                   name: str = "bench") -> Recipe:
    """Cycloidal strokes (m) forward and back, rest to rest, filling `seconds` (at least one)."""
    n = round(move / DT)
    tau = np.arange(n + 1) / n
    w = 2 * np.pi
    s1 = stroke * (tau - np.sin(w * tau) / w)
    v1 = stroke / move * (1 - np.cos(w * tau))
    a1 = stroke / move**2 * w * np.sin(w * tau)
    s, v, a = [np.zeros(1)], [np.zeros(1)], [np.zeros(1)]
    for k in range(max(1, int(seconds // move))):
        sign = 1.0 if k % 2 == 0 else -1.0
        base = 0.0 if k % 2 == 0 else stroke
        s.append(base + sign * s1[1:])
        v.append(sign * v1[1:])
        a.append(sign * a1[1:])
    s_all, v_all, a_all = (np.concatenate(x) for x in (s, v, a))
    v_all[-1] = a_all[-1] = 0.0
    return Recipe.from_arrays(f"{name}-{seconds:.0f}s", s_all, v_all, a_all, dt=DT)


class VisionAndRecordingLoad:
    """Stand-in for 180 fps vision plus MCAP recording, in one thread."""

    def __init__(self, directory: Path) -> None:
        self.path = directory / "load.mcap"
        self.frames = 0
        self.bytes_written = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="load", daemon=True)
        rng = np.random.default_rng(0)
        rows = np.arange(ROI[0])[:, None]
        self._background = (100 + 80 * (rows > ROI[0] // 2)).astype(np.uint8) \
            + rng.integers(0, 8, size=ROI, dtype=np.uint8)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> int:
        self._stop.set()
        self._thread.join()
        return self.frames

    def _run(self) -> None:
        next_frame = time.monotonic()
        while not self._stop.is_set():
            next_frame = self._record_one_file(next_frame)

    def _record_one_file(self, next_frame: float) -> float:
        self.path.unlink(missing_ok=True)
        with self.path.open("wb") as f:
            writer = Writer(f, compression=CompressionType.LZ4)
            writer.start()
            image = writer.register_channel("/camera/image", "raw", 0)
            eta = writer.register_channel("/slosh/eta", "json", 0)
            feedback = writer.register_channel("/robot/feedback", "json", 0)
            period = 1.0 / FPS
            rotate_at = time.monotonic() + ROTATE_S
            while not self._stop.is_set() and time.monotonic() < rotate_at:
                frame = np.roll(self._background, self.frames % 7, axis=0)
                blurred = cv2.GaussianBlur(frame, (5, 5), 1.2)
                gradient = cv2.Sobel(blurred, cv2.CV_32F, 0, 1, ksize=3)
                edge = np.argmax(np.abs(gradient), axis=0).astype(np.float64)
                fit = np.polyfit(np.arange(edge.size), edge, 1)
                now = time.time_ns()
                writer.add_message(image, now, frame.tobytes(), now)
                writer.add_message(eta, now, json.dumps(
                    {"frame_id": self.frames, "eta_m": float(fit[1]) * 1e-5,
                     "slope": float(fit[0]), "ok": True}).encode(), now)
                writer.add_message(feedback, now, json.dumps(
                    {"pose": {"x": 333.2, "y": float(edge[0]), "z": 275.4}, "buffer_length": 1,
                     "rtc_switch": True, "error_code": 0}).encode(), now)
                self.frames += 1
                self.bytes_written += frame.nbytes
                next_frame += period
                delay = next_frame - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                else:
                    next_frame = time.monotonic()  # cannot keep up: run flat out
            writer.finish()
        return next_frame


def stream_once(krnx: KrnxApi, recipe: Recipe) -> TimingStats:
    """One RTC session: activate, plan through the emulator's IK, stream, kill the program."""
    krnx.set_rtc_info(RtcInfo(cycle_ms=4, buffer=1, interpolation=1))
    krnx.set_rtc_comp_mask(0, 0b111111)
    krnx.old_comp_clear(0)
    motion = krnx.get_cur_motion_data_ex(0)
    start, axis = Pose.from_krnx(motion.xyzoat), (0.0, 1.0, 0.0)
    streaming = streaming_for(krnx)
    plan = streaming.plan(recipe, start, axis, motion.ang_ref)
    krnx.execute(0, "rb_rtc1")
    while not krnx.get_rtc_switch(0):
        time.sleep(0.002)
    result = streaming.stream(plan)
    krnx.kill(0)
    if result.fault is not None:
        raise SystemExit(f"stream aborted: {result.fault}")
    return result.timing


def platform_jitter(seconds: float) -> TimingStats:
    """The streamer's wait (sleep, then spin to the deadline, skip lost slots) and nothing else."""
    period = round(DT * 1e9)
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    try:
        starts, deadlines, missed = [], [], 0
        deadline = time.monotonic_ns()
        for _ in range(round(seconds / DT)):
            remaining = deadline - time.monotonic_ns()
            if remaining > 300_000:
                time.sleep((remaining - 300_000) / 1e9)
            while time.monotonic_ns() < deadline:
                pass
            starts.append(time.monotonic_ns())
            deadlines.append(deadline)
            deadline += period
            behind = time.monotonic_ns() - deadline
            if behind > period:
                missed += behind // period
                deadline += (behind // period) * period
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return TimingStats.from_cycles(np.array(starts), np.array(deadlines), missed)


def report(name: str, stats: TimingStats, underruns: int | None,
           baseline: TimingStats | None, baseline_name: str = "") -> None:
    ms = 1e3

    def line(label: str, value: float, base: float | None, target: str = "") -> None:
        # a ratio of two figures below 1 µs says nothing
        ratio = f"  ({value / base:.2f}× {baseline_name})" if base and base >= 1e-6 else ""
        print(f"  {label} {value * ms:.3f} ms{target}{ratio}")

    b = baseline
    print(f"{name}: {stats.cycles} cycles")
    line("|period error| p50", stats.period_error_p50, b.period_error_p50 if b else None)
    line("|period error| p99", stats.period_error_p99, b.period_error_p99 if b else None,
         " (target < 0.5)")
    line("|period error| max", stats.period_error_max, b.period_error_max if b else None,
         " (target < 2)")
    line("lateness p99", stats.lateness_p99, b.lateness_p99 if b else None)
    extra = "" if underruns is None else f"; controller FIFO underruns {underruns}"
    print(f"  missed cycles {stats.missed_cycles} (target 0){extra}", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0,
                        help="loaded run in the RT process (s)")
    parser.add_argument("--thread-seconds", type=float, default=15.0,
                        help="loaded run in thread mode (s)")
    parser.add_argument("--baseline-seconds", type=float, default=10.0,
                        help="unloaded run (s)")
    args = parser.parse_args()
    context = mp.get_context("spawn")
    parent, child = context.Pipe()
    emulator = context.Process(target=serve_emulator, args=(child,), daemon=True)
    emulator.start()
    rt_process: ProcessKrnx | None = None

    def underruns() -> int:
        parent.send("underruns")
        return int(parent.recv())

    try:
        host, port = parent.recv()
        platform = platform_jitter(8.0)
        report("platform (bare timer loop)", platform, None, None)
        krnx = EmulatorKrnx(host, port)
        krnx.open()
        unloaded = stream_once(krnx, back_and_forth(args.baseline_seconds))
        report("unloaded, thread", unloaded, underruns(), platform, "platform")
        krnx.close()
        with tempfile.TemporaryDirectory() as tmp:
            load = VisionAndRecordingLoad(Path(tmp))
            load.start()
            time.sleep(0.5)
            started = time.monotonic()
            rt_process = ProcessKrnx(functools.partial(EmulatorKrnx, host, port))
            rt_process.open()
            loaded = stream_once(rt_process, back_and_forth(args.seconds))
            report("under load, RT process", loaded, underruns(), unloaded, "unloaded")
            rt_process.close()
            krnx.open()
            threaded = stream_once(krnx, back_and_forth(args.thread_seconds))
            report("under load, thread", threaded, underruns(), unloaded, "unloaded")
            krnx.close()
            frames = load.stop()
            elapsed = time.monotonic() - started
            size = load.bytes_written
        print(f"load: {frames / elapsed:.0f} frames/s of {ROI[1]}×{ROI[0]} Mono8 through"
              f" blur+Sobel+fit and MCAP/lz4 ({size / 1e6 / elapsed:.0f} MB/s of frames written)")
    finally:
        if rt_process is not None:
            rt_process.close()
        parent.send("stop")
        emulator.join(timeout=5)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
