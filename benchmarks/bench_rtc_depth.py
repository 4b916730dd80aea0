"""RTC buffer depth: the latency a deeper controller FIFO adds against the jitter it absorbs.

For each depth (SetRtcInfo buf and the streamer's target) a recipe is streamed, one sample per
4 ms cycle, from the RT process (`ProcessKrnx`, the daemon's default) to the controller emulator
running in a process of its own, on this machine as it is (the other users' load included). Per
depth it reports:

  latency   from a sample's krnx_SendRtcCompData to the controller tick that applied it (ms):
            what the depth costs (nominally depth × 4 ms)
  underruns ticks that found the FIFO empty and held the last compensation: the jitter the depth
            did not absorb
  missed    streamer cycles lost to host stalls (skipped, never made up by bursting)
  overflow  whether the FIFO overflowed (controller error 6002, the stream aborted)
  one/cycle whether every streamer cycle sent at most one sample, and all were sent
  max len   the largest FIFO length the controller reported

The baseline is depth 1 (the seed's single-sample buffer), measured in the same run.

With `--stall-ms S`, the stream runs in a thread of this process instead, and the streamer is
held for S ms every `--stall-every` s (from its feedback callback): a host stall of known size on
the sending side, the only side that stalls on a real F60. That measures the jitter a depth
absorbs, apart from the stalls the VM adds on its own.

    python benchmarks/bench_rtc_depth.py [--seconds 60] [--depths 1,2,4,8]
                                         [--stall-ms 10 --stall-every 1.0]
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing as mp
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection

import numpy as np
from bench_rt import DT, back_and_forth

from drivers.kawasaki.emulator_client import EmulatorKrnx
from drivers.kawasaki.krnx import KrnxApi, RtcInfo
from drivers.kawasaki.pose import Pose
from drivers.kawasaki.rt_process import ProcessKrnx
from drivers.kawasaki.streamer import Feedback, StreamStatus
from drivers.kawasaki.streaming import streaming_for
from plans.recipe import Recipe


def serve_emulator(pipe: Connection) -> None:
    """Child process: the emulator, recording the tick at which each seq was first applied."""
    from drivers.kawasaki.emulator import Emulator, EmulatorConfig

    applied: dict[int, int] = {}
    with Emulator(EmulatorConfig(drift_ppm=30)) as emulator:
        last = [-1]

        def on_tick(t_ns: int, _pose: Pose) -> None:
            sample = emulator.latest_motion()
            if sample is not None and sample.last_seq != last[0]:
                last[0] = sample.last_seq
                applied.setdefault(sample.last_seq, t_ns)

        emulator.add_motion_listener(on_tick)
        pipe.send(emulator.rtc_address)
        while (request := pipe.recv()) != "stop":
            if request == "reset":
                applied.clear()
                last[0] = -1
                pipe.send(None)
            elif request == "report":
                pipe.send((dict(applied), emulator.model.underruns, emulator.model.error_code))


@dataclass
class DepthRun:
    depth: int
    samples: int
    sent: int
    one_per_cycle: bool
    latency_p50_ms: float
    latency_p99_ms: float
    latency_max_ms: float
    underruns: int
    missed: int
    overflow: bool
    max_length: int


def run_depth(krnx: KrnxApi, pipe: Connection, recipe: Recipe, depth: int,
              stall_ms: float = 0.0, stall_every: float = 1.0) -> DepthRun:
    pipe.send("reset")
    pipe.recv()
    krnx.set_rtc_info(RtcInfo(cycle_ms=4, buffer=depth, interpolation=1))
    krnx.set_rtc_comp_mask(0, 0b111111)
    krnx.old_comp_clear(0)
    motion = krnx.get_cur_motion_data_ex(0)
    streaming = streaming_for(krnx)
    plan = streaming.plan(recipe, Pose.from_krnx(motion.xyzoat), (0.0, 1.0, 0.0), motion.ang_ref)
    krnx.execute(0, "rb_rtc1")
    while not krnx.get_rtc_switch(0):
        time.sleep(0.002)
    sends: list[int] = []

    stall_cycles = max(1, round(stall_every / DT))

    def on_feedback(feedback: Feedback) -> None:
        if feedback.index is not None:
            sends.append(feedback.index)
            if stall_ms and feedback.index % stall_cycles == stall_cycles - 1:
                time.sleep(stall_ms / 1e3)  # in the streamer's thread: the sender stalls

    result = streaming.stream(plan, on_feedback=on_feedback, depth=depth)
    pipe.send("report")
    applied, underruns, error = pipe.recv()
    krnx.kill(0)
    krnx.ereset(0)
    latencies = np.array([applied[seq] - sent for seq, sent in
                          zip(result.seqs.tolist(), result.send_times_ns.tolist(), strict=True)
                          if seq in applied], dtype=float) / 1e6
    return DepthRun(
        depth=depth, samples=plan.n_samples, sent=result.samples_sent,
        one_per_cycle=sends == list(range(plan.n_samples)),
        latency_p50_ms=float(np.percentile(latencies, 50)) if latencies.size else float("nan"),
        latency_p99_ms=float(np.percentile(latencies, 99)) if latencies.size else float("nan"),
        latency_max_ms=float(latencies.max()) if latencies.size else float("nan"),
        underruns=int(underruns), missed=result.timing.missed_cycles,
        overflow=error == 6002 or result.status is not StreamStatus.COMPLETED,
        max_length=result.max_buffer_length)


def report(runs: list[DepthRun]) -> None:
    base = runs[0]
    print(f"{'depth':>5} {'latency p50':>11} {'p99':>7} {'max':>7} {'underruns':>9}"
          f" {'vs d=' + str(base.depth):>7} {'missed':>6} {'overflow':>8} {'one/cycle':>9}"
          f" {'max len':>7}")
    for r in runs:
        ratio = f"{r.underruns / base.underruns:.2f}×" if base.underruns else "-"
        print(f"{r.depth:>5} {r.latency_p50_ms:>8.2f} ms {r.latency_p99_ms:>7.2f}"
              f" {r.latency_max_ms:>7.2f} {r.underruns:>9} {ratio:>7} {r.missed:>6}"
              f" {'yes' if r.overflow else 'no':>8}"
              f" {'yes' if r.one_per_cycle and r.sent == r.samples else 'NO':>9}"
              f" {r.max_length:>7}", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="recipe length per depth (s)")
    parser.add_argument("--depths", default="1,2,4,8", help="comma-separated FIFO depths")
    parser.add_argument("--stall-ms", type=float, default=0.0,
                        help="hold the streamer this long (ms), in thread mode; 0: no stalls")
    parser.add_argument("--stall-every", type=float, default=1.0,
                        help="seconds of stream between injected stalls")
    args = parser.parse_args()
    depths = [int(d) for d in args.depths.split(",")]
    context = mp.get_context("spawn")
    parent, child = context.Pipe()
    emulator = context.Process(target=serve_emulator, args=(child,), daemon=True)
    emulator.start()
    krnx: KrnxApi | None = None
    try:
        host, port = parent.recv()
        if args.stall_ms:
            krnx = EmulatorKrnx(host, port)
            where = (f"thread, the streamer held {args.stall_ms:g} ms every"
                     f" {args.stall_every:g} s")
        else:
            krnx = ProcessKrnx(functools.partial(EmulatorKrnx, host, port))
            where = "RT process"
        krnx.open()
        recipe = back_and_forth(args.seconds, name="depth")
        print(f"{recipe.n_samples} samples ({recipe.duration:.0f} s) per depth, {where},"
              " emulator in its own process", flush=True)
        runs = [run_depth(krnx, parent, recipe, depth, args.stall_ms, args.stall_every)
                for depth in depths]
        report(runs)
    finally:
        if krnx is not None:
            krnx.close()
        parent.send("stop")
        emulator.join(timeout=5)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
