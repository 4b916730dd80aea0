"""Closed-loop figures (issue 17) on two twins: the default one, and one that sloshes more
(gain_scale 1.2, frequency_scale 0.95).

The plant is the twin's liquid truth (`drivers.twin.liquid.LiquidTruth`) run offline on each
recipe's accelerations, not the simulated daemon; the planners never see it. Per twin:

1. the 0.6 m time-optimal move, η ≤ 5 mm, 1 s settle window: planned on the analytic model, on
   learned models trained here on a small twin dataset (reduced: a few dozen trajectories, a few
   epochs), and after learning across trials; measured peak, duration, trials, and the shortest
   duration that keeps the twin's true peak under 5 mm, found by bisection on the truth;
2. slosh minimisation at a fixed 1.5 s: the measured peak and residual, analytic against learned;
3. active settling over a campaign of random recipes: the settle wait per trial with and without
   it, trials per hour, and |η| when the next trial starts;
4. the planning time per iteration against the plain convex plan.

Then (`--daemon yes|only`) the same cases through the simulated daemon, `labd run` on the twin:
the learned models' plans as single trials, and the campaign option `learn = {…}` for the time
goal (with each correction: the tightened limit, then the fitted model) and for slosh at 1.5 s
(its first trial is the analytic plan; at η ≤ 5 mm and at a limit that does not bind), each
`--repeat` times, only the `--cases` named, with the liquid still to
0.1 mm at each start. There the liquid follows the emulated servo's actual pose, so the bound the
loop is held to is the servo-aware one: bisection on the twin's whole plant, the emulator's servo
then the truth (`drivers.twin.plant`), printed beside the offline bound; and the demo campaign
and an acquisition campaign of `--trials` random recipes with active settling off and on (settle
wait per trial including the damping decision and move, trials per hour, |η| at each start).
Each time-loop trial also gets its camera's figures: frames lost and the longest hole, read back
from its MCAP, and its frame path from `details.camera` (losses by cause, the vision's time per
frame, the exposure-to-η latency).

    PYTHONPATH=. python benchmarks/bench_closed_loop.py [--trials 50] [--epochs 6]
        [--no-train | --models DIR] [--daemon yes|no|only] [--twin both|default|sloshier]
        [--cases learned,time-limit,time-model,slosh,slosh-loose] [--repeat N]
        [--no-settling] [--only-settling] [--campaigns both|demo|acquisition] [--per-trial]
        [--host-stall MS,EVERY_S]

Each settling trial's wait is split into the hook and the camera's hold, and the hook's rounds
(decision, lead, frame age at planning start, planning time, lateness, move) are printed for the
demo campaign (`--per-trial`: for every campaign).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from drivers.kawasaki.emulator.config import EmulatorConfig
from drivers.twin.liquid import LiquidTruth, LiquidTruthConfig
from drivers.twin.plant import plant_eta
from plans.ilc import LearningLoop, LearnSpec
from plans.models import EXAMPLE_TANK, MSDModel
from plans.models.scaled import ScaledMSDModel
from plans.ocp import OCPProblem, plan
from plans.ocp.feasibility import min_peak, prediction_for
from plans.ocp.prediction import hit_endpoints
from plans.profiles.randomized import random_recipes
from plans.recipe import Recipe, integrate
from plans.settling.decide import decide

MODEL = MSDModel(tank=EXAMPLE_TANK)
DT = 0.004
CAMERA_DT = 1 / 180
ETA_MAX = 0.005
TWINS = {"default": LiquidTruthConfig(),
         "sloshier": LiquidTruthConfig(gain_scale=1.2, frequency_scale=0.95)}
THRESHOLD_M, HOLD_S = 0.0005, 0.5  # the campaign's default settle rule
CAMPAIGNS = ("demo", "acquisition")  # the settling cases
CAMERA_NOISE_M = 1e-4


def measure(truth: LiquidTruth, acc: np.ndarray, settle_s: float = 1.0) -> np.ndarray:
    """The offline plant: the truth fed the commanded acceleration, over motion and settle."""
    return truth.simulate(np.concatenate([acc, np.zeros(round(settle_s / DT))]), DT)


def through_the_servo(truth: LiquidTruth, acc: np.ndarray, settle_s: float = 1.0) -> np.ndarray:
    """The daemon's plant: the emulated servo follows the setpoints, the truth the servo."""
    s, _ = integrate(acc, DT)
    return plant_eta(truth, np.concatenate([s, np.full(round(settle_s / DT), s[-1])]),
                     EmulatorConfig())


def shortest_calm(plant: Callable[[np.ndarray], np.ndarray], model: MSDModel = MODEL) -> float:
    """Shortest duration (s) whose min-peak motion on `model` keeps `plant`'s peak ≤ 5 mm, by
    bisection on the duration (the plant is the twin's; the planners never see it)."""
    problem = OCPProblem(goal="time", distance=0.6, eta_max=ETA_MAX, model=model)
    prediction = prediction_for(problem)

    def peak(n: int) -> float:
        acc = hit_endpoints(min_peak(problem, n, prediction).acc, DT, 0.6)
        return float(np.max(np.abs(plant(acc))))

    low, high = 250, 600
    while high - low > 1:
        mid = (low + high) // 2
        low, high = (low, mid) if peak(mid) <= ETA_MAX else (mid, high)
    return high * DT


def true_bound(truth: LiquidTruth) -> float:
    """The offline cases' bound: the truth fed the commanded acceleration."""
    return shortest_calm(lambda acc: measure(truth, acc))


def servo_aware_bound(truth: LiquidTruth) -> float:
    """The daemon cases' bound: the twin's whole plant, the emulated servo then the truth."""
    return shortest_calm(lambda acc: through_the_servo(truth, acc))


def tailored_bound(truth: LiquidTruth) -> float:
    """The whole plant's bound over motions shaped for the twin: min-peak on the MSD model with
    the truth's own frequency, damping and gain factors (its hardening and delay left out). The
    bounds above use the analytic model's motions, which are not the shortest on this flask."""
    c = truth.config
    shaped = ScaledMSDModel(tank=MODEL.tank, fluid=MODEL.fluid,
                            frequency_scale=c.frequency_scale, damping_scale=c.damping_scale,
                            gain_scale=c.gain_scale)
    return shortest_calm(lambda acc: through_the_servo(truth, acc), shaped)


def peaks(truth: LiquidTruth, recipe: Recipe) -> tuple[float, float]:
    eta = measure(truth, np.asarray(recipe.a))
    return float(np.max(np.abs(eta))), float(np.max(np.abs(eta[recipe.n_samples:])))


def train_models(config: LiquidTruthConfig, folder: Path, epochs: int, count: int) -> dict:
    """Tuning and residual models trained on `count` twin trajectories (reduced run)."""
    from labd.cli import main as labd
    from plans.learning.dataset import load_dataset
    from plans.learning.networks import Hyperparameters
    from plans.learning.pipeline import fit
    from plans.learning.train import TrainSettings
    from plans.models.learned import LearnedModel

    twin = folder / "twin.toml"
    twin.write_text(f"[twin]\ngain_scale = {config.gain_scale}\n"
                    f"frequency_scale = {config.frequency_scale}\n")
    dataset = folder / "twin.h5"
    if labd(["--config", str(twin), "dataset", "synth", "--mix", "seed", "--count", str(count),
             "--seed", "5", "--length", "6", "--validation-fraction", "0.25",
             "-o", str(dataset)]) != 0:
        raise RuntimeError("labd dataset synth failed")
    data = load_dataset(dataset)
    models = {}
    for arch in ("tuning", "residual"):
        start = time.perf_counter()
        settings = TrainSettings(arch, Hyperparameters(hidden=16), max_epochs=epochs,
                                 patience=epochs, progress=False)
        fitted = fit(settings, data, folder / arch, name=arch)
        models[arch] = LearnedModel.load(fitted.path)
        print(f"    trained {arch}: {time.perf_counter() - start:.0f} s, {epochs} epochs")
    return models


def trained_models(folder: Path) -> dict:
    """The learned models found under `folder` (ARCH/model.onnx), by architecture."""
    from plans.models.learned import LearnedModel

    found = {arch: folder / arch / "model.onnx" for arch in ("tuning", "residual", "blackbox")}
    models = {arch: LearnedModel.load(path) for arch, path in found.items() if path.exists()}
    if not models:
        raise SystemExit(f"no tuning/, residual/ or blackbox/ model.onnx under {folder}")
    print(f"    learned models from {folder}: {', '.join(models)}")
    return models


def time_optimal(name: str, truth: LiquidTruth, models: dict) -> None:
    problem = OCPProblem(goal="time", distance=0.6, eta_max=ETA_MAX)
    start = time.perf_counter()
    analytic = plan(problem)
    plain_s = time.perf_counter() - start
    bound = true_bound(truth)
    peak, _ = peaks(truth, analytic)
    print(f"  time-optimal 0.6 m, η ≤ 5 mm; offline bound (bisection on the truth fed the "
          f"commanded acceleration) {bound:.3f} s")
    print(f"    analytic:       {analytic.duration:.3f} s, measured peak {peak * 1e3:.2f} mm, "
          f"planning {plain_s:.2f} s")
    for arch, model in models.items():
        from plans.ocp.learned import plan_on_learned

        result = plan_on_learned(problem, model)
        peak, _ = peaks(truth, result.recipe)
        per_iter = result.planning_time_s / max(1, len(result.iterations))
        print(f"    on {arch:9s}:   {result.recipe.duration:.3f} s, measured peak "
              f"{peak * 1e3:.2f} mm, predicted {result.peaks_m[model.name] * 1e3:.2f} mm, "
              f"{len(result.iterations)} iterations, {per_iter:.2f} s/iteration "
              f"({per_iter / plain_s:.1f}× the plain plan), converged {result.converged}")
    loop = LearningLoop(LearnSpec(target="time", eta_max=ETA_MAX, trials=5), MODEL)
    start = time.perf_counter()
    learn_offline(loop, truth)
    plan_s = (time.perf_counter() - start) / len(loop.records)
    trail = ", ".join(f"{r.duration_s:.3f} s/{r.measured_peak_m * 1e3:.2f} mm"
                      for r in loop.records)
    final = loop.records[-1]
    print(f"    learning (ILC): {len(loop.records)} trials [{trail}]; final "
          f"{final.duration_s:.3f} s = {final.duration_s / bound:.3f}× the bound, "
          f"{'in band' if final.in_band else 'NOT in band'}; {plan_s:.2f} s per plan")


def learn_offline(loop: LearningLoop, truth: LiquidTruth) -> None:
    """Run `loop` to its end with the twin's truth as the plant, offline."""
    recipe = loop.first_plan()
    while not (step := loop.observe(measure(truth, np.asarray(recipe.a)))).done:
        recipe = step.next_recipe


def slosh(name: str, truth: LiquidTruth) -> None:
    problem = OCPProblem(goal="slosh", distance=0.6, duration=1.5, eta_max=ETA_MAX)
    peak, residual = peaks(truth, plan(problem))
    loop = LearningLoop(LearnSpec(target="slosh", duration=1.5, trials=4), MODEL)
    learn_offline(loop, truth)
    trail = ", ".join(f"{r.measured_peak_m * 1e3:.2f}/{r.measured_residual_m * 1e3:.2f}/"
                      f"{r.measured_cost:.3f}" for r in loop.records)
    print(f"  slosh at 1.5 s: analytic measured peak {peak * 1e3:.2f} mm, residual "
          f"{residual * 1e3:.2f} mm; learning, per trial peak/residual (mm)/J (s): {trail}")


# ---- active settling offline, on the daemon's timeline ----------------------------------------
# Times below are those of the simulated daemon, measured against the emulator on this machine
# (loaded): what happens between a trial's last setpoint and its settle hook, and what a damping
# move costs besides its own length.

ACTUATION_DELAY_S = 0.026
"""The arm follows a setpoint this late (s): the daemon's default, one RTC sample + servo lag."""

STREAM_END_S = 0.2
"""s from a stream's last setpoint until `run()` returns (the RTC stop, the end pose)."""

HOOK_GAP_S = 0.1
"""s from the recording tail's end to the settle hook (scoring, closing the file, placing)."""

STARTUP_S, STARTUP_SPREAD_S = 0.01, 0.007
"""s from `run()` to a damping move's first setpoint with its IK already made, and the spread."""

IK_INSIDE_S = 0.025
"""What the IK added to the start-up when it ran inside `run()` (before this fix)."""


def quiet_from(eta: np.ndarray, start: int) -> int:
    """The first sample ≥ `start` by which |η| has stayed below the threshold for HOLD_S (the
    camera's rule, which counts the frames before `start` too)."""
    hold = round(HOLD_S / DT)
    loud = np.flatnonzero(np.abs(eta) > THRESHOLD_M)
    k = start
    for last in loud[np.searchsorted(loud, start - hold):]:
        if last + hold > k:
            k = last + hold
    return k


@dataclass
class SettleRun:
    """One way of settling over a campaign: `mode` "passive", "nominal" (the last session's
    active settling before the flask fit: nominal model, IK inside the move's start, one
    decision) or "fitted" (this one)."""

    mode: str
    lead: object = None
    flask: object = None
    waits: list[float] = field(default_factory=list)
    starts: list[float] = field(default_factory=list)
    reasons: dict[str, int] = field(default_factory=dict)
    parts: dict[str, list[float]] = field(default_factory=dict)
    trials: list[str] = field(default_factory=list)
    """Per trial: its wait and the hook's rounds, as text."""

    def __post_init__(self) -> None:
        from labd.scheduler.active_settle import FlaskTracker, LeadBudget

        self.lead, self.flask = LeadBudget(), FlaskTracker()

    def part(self, name: str, seconds: float) -> None:
        self.parts.setdefault(name, []).append(seconds)


def settle_trial(truth: LiquidTruth, recipe: Recipe, run: SettleRun,
                 rng: np.random.Generator) -> None:
    """One trial on the daemon's timeline: the motion (its first setpoint at t = 0), the stream's
    end, the recording tail, then the settle hook and, for the active modes, its rounds of
    decisions and moves as `labd.scheduler.active_settle` takes them; the wait is counted from
    the hook, as the daemon's `phases_s` count it."""
    from labd.scheduler.active_settle import (
        MAX_MOVES,
        OBSERVE_S,
        OBSERVE_WINDOW_S,
        RESIDUAL_SHARE,
        RETRY_BUDGET_S,
        RETRY_S,
        MoveCheck,
    )
    from labd.scheduler.settle import SettleMonitor
    from plans.settling.identify import fit_flask

    acc = np.asarray(recipe.a)
    lag = round(ACTUATION_DELAY_S / DT)
    motion_end = acc.size * DT + STREAM_END_S  # the daemon's last_motion_end
    hook = motion_end + recipe.settle_s + HOOK_GAP_S
    drive = np.concatenate([np.zeros(lag), acc, np.zeros(round((hook + 40.0) / DT))])
    eta = truth.simulate(drive, DT)
    noise = rng.normal(0.0, CAMERA_NOISE_M, round((hook + 40.0) / CAMERA_DT))
    at_hook = round(hook / DT)

    def camera(until: float) -> tuple[np.ndarray, np.ndarray]:
        t = np.arange(0.0, until, CAMERA_DT)
        return t, np.interp(t, np.arange(eta.size) * DT, eta) + noise[:t.size]

    rounds: list[str] = []

    def finish(wait_end: int, reason: str) -> None:
        run.trials.append(f"{recipe.name[:28]:28s} wait {wait_end * DT - hook:.2f} s, |η| at "
                          f"start {abs(eta[wait_end]) * 1e3:.3f} mm: {'; '.join(rounds)}")
        run.waits.append(wait_end * DT - hook)
        run.starts.append(abs(eta[wait_end]))
        run.reasons[reason] = run.reasons.get(reason, 0) + 1

    passive_end = quiet_from(eta, at_hook)
    if run.mode == "passive" or passive_end == at_hook:
        finish(passive_end, "waited" if run.mode == "passive" else "already settled")
        return
    flask = run.flask
    fitted = run.mode == "fitted"
    if fitted:
        frame_t, frames = camera(hook)
        fit = fit_flask(MODEL, acc, DT, frame_t, frames, acc.size * DT)
        if fit is not None:
            flask.fits.add(fit)
    now, since, moves, reason = hook, motion_end, 0, ""
    while moves < (MAX_MOVES if fitted else 1):
        frame_t, frames = camera(now)
        observed = frame_t >= max(since, now - (OBSERVE_WINDOW_S if fitted else 1e9))
        startup = flask.startup_s if fitted else 0.0
        delay = flask.delay_s(ACTUATION_DELAY_S) if fitted else ACTUATION_DELAY_S
        lead = run.lead.lead_s
        started = time.perf_counter()
        decision = decide(flask.model(MODEL) if fitted else MODEL, frames[observed], CAMERA_DT,
                          threshold_m=THRESHOLD_M, lead_s=lead + startup + delay,
                          measurement_std_m=CAMERA_NOISE_M)
        planning = time.perf_counter() - started
        run.lead.add(planning)
        rounds.append(f"{now - hook:.2f} s {decision.reason[:decision.reason.find(' move')]}"
                      f" (|η| {np.max(np.abs(frames[observed][-20:])) * 1e3:.1f} mm)")
        now += planning
        if decision.move is None:
            reason = decision.reason.split("(")[0].strip()
            if (fitted and reason.startswith("wait: poor estimate")
                    and now + RETRY_S < hook + RETRY_BUDGET_S):
                now += RETRY_S
                continue
            break
        if planning > lead:
            reason = "planning overran"
            if fitted and now < hook + RETRY_BUDGET_S:  # at once, the lead grown by it
                continue
            break
        actual = STARTUP_S + abs(rng.normal(0.0, STARTUP_SPREAD_S))
        if fitted:
            flask.startups.append(actual)
        else:
            actual += IK_INSIDE_S
        first = frame_t[observed][-1] + lead + actual  # the move's first setpoint (s)
        move = np.asarray(decision.move.recipe.a)
        k0 = round(first / DT) + lag
        drive[k0: k0 + move.size] += move
        eta = truth.simulate(drive, DT)
        stream_end = first + move.size * DT + STREAM_END_S
        run.part("lead", lead)
        run.part("start-up", actual)
        run.part("move", move.size * DT)
        moves, reason = moves + 1, "damped"
        if fitted:  # the hook looks again OBSERVE_S after the liquid stopped feeling the move
            since = first + move.size * DT + delay
            now = max(stream_end, since + OBSERVE_S)
        else:
            since, now = stream_end, stream_end + OBSERVE_S
        seen_t, seen = camera(now)
        if fitted:  # the move's response, measured as the hook measures it
            feel = frame_t[observed][-1] + lead + startup + delay
            monitor = SettleMonitor(horizon_s=1e4)
            for t_s, eta_m in zip(seen_t[seen_t >= feel], seen[seen_t >= feel], strict=True):
                monitor.add(round(t_s * 1e9), float(eta_m))
            move_model = decision.move.model
            response = flask.measure(MoveCheck(decision.move, round(feel * 1e9),
                                               actual - startup,
                                               getattr(move_model, "gain_scale", 1.0), delay,
                                               round(since * 1e9)), monitor)
            if response is not None:
                rounds[-1] += (f" [response × {response.gain_ratio:.3f}, "
                               f"{response.shift_s * 1e3:+.0f} ms]")
        if np.max(np.abs(seen[seen_t >= since])) <= RESIDUAL_SHARE * THRESHOLD_M:
            break
    end = quiet_from(eta, round(now / DT))
    if moves:
        run.part("moves", moves)
        run.part("after the last move", end * DT - since)
    finish(end, reason)


def settling(name: str, truth: LiquidTruth, trials: int,
             campaigns: tuple[str, ...] = CAMPAIGNS) -> None:
    """The demo campaign's recipes and an acquisition campaign of `trials` random ones (those
    of `campaigns`), each settled passively, by the last session's active settling, and by
    this one's."""
    from plans.campaign import load_campaign

    demo = load_campaign(Path(__file__).resolve().parents[1] / "recipes" / "campaigns" /
                         "demo.toml").recipes
    cases = {"demo": demo, "acquisition": random_recipes(11, trials)}
    for campaign in campaigns:
        recipes = cases[campaign]
        for mode in ("passive", "nominal", "fitted"):
            rng = np.random.default_rng(0)
            run = SettleRun(mode)
            for recipe in recipes:
                settle_trial(truth, recipe, run, rng)
            busy = sum(r.duration + STREAM_END_S + r.settle_s + HOOK_GAP_S for r in recipes)
            per_hour = 3600 * len(recipes) / (busy + sum(run.waits))
            parts = "; ".join(f"{k} {np.mean(v):.2f}" for k, v in run.parts.items())
            print(f"  settling {mode:8s} {campaign} ({len(recipes)}): wait mean "
                  f"{np.mean(run.waits):.2f} s, max {np.max(run.waits):.2f} s; {per_hour:.0f} "
                  f"trials/h; |η| at the next start mean {np.mean(run.starts) * 1e3:.3f} mm, "
                  f"max {np.max(run.starts) * 1e3:.3f} mm; {run.reasons}"
                  + (f"\n      damped trials, mean s: {parts}" if parts else "")
                  + (f"\n      fitted flask: {run.flask.detail()['fit']}"
                     if mode == "fitted" else "")
                  + ("".join(f"\n        {trial}" for trial in run.trials)
                     if campaign == "demo" and mode != "passive" else ""))


# ---- the same cases through the simulated daemon ---------------------------------------------

STILL = {"mode": "camera", "threshold_m": 0.0001, "hold_s": 0.5, "timeout_s": 60.0}
"""The settle rule of the daemon runs: a learning campaign needs the liquid still to within half
its band (0.125 mm) at each start, and the single-trial runs use the same rule to compare."""

FINAL = {"done", "failed", "aborted", "interrupted", "removed"}


class SimulatedDaemon:
    """`labd run` in simulation, on the twin `config`, with its state in a temporary folder."""

    def __init__(self, config: LiquidTruthConfig, folder: Path,
                 host_stall: tuple[float, float] | None = None, **env: str) -> None:
        from labd.cli.demo import daemon_environment

        self.folder = folder
        self.env = {**daemon_environment(folder), **env,
                    "LABD_TWIN__GAIN_SCALE": str(config.gain_scale),
                    "LABD_TWIN__FREQUENCY_SCALE": str(config.frequency_scale)}
        self.command = [sys.executable, "-m", "labd", "run"]
        if host_stall is not None:  # benchmarks/stalled_daemon.py holds the emulator's ticks
            self.command = [sys.executable, str(Path(__file__).with_name("stalled_daemon.py"))]
            self.env.update(STALLED_DAEMON_MS=str(host_stall[0]),
                            STALLED_DAEMON_EVERY_S=str(host_stall[1]))

    def __enter__(self) -> SimulatedDaemon:
        import subprocess

        from labd.api.client import Client
        from labd.cli.demo import wait_for_daemon

        with (self.folder / "daemon.log").open("wb") as log:
            self.process = subprocess.Popen(self.command, env=self.env, stdout=log,
                                            stderr=subprocess.STDOUT)
        # A learning campaign's first plan is made inside queue.add: a long client timeout.
        self.client = Client(self.env["LABD_API__ENDPOINT"], timeout_s=120.0)
        wait_for_daemon(self.client, self.process, 60.0)
        return self

    def __exit__(self, *exc: object) -> None:
        import signal

        self.client.close()
        self.process.send_signal(signal.SIGTERM)
        self.process.wait(60)

    def run(self, params: dict, timeout_s: float = 900.0) -> list[dict]:
        """Queue `params` (queue.add), wait until every item is final; the campaign's runs."""
        added = self.client.call("queue.add", params)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            states = {self.client.call("queue.get", {"id": i})["item"]["state"]
                      for i in added["item_ids"]}
            if states <= FINAL:
                break
            run = self.client.call("status")["run"]
            if run["state"] == "paused":  # a fault on this loaded VM (RTC timeout): go on
                print(f"      (paused and resumed: {str(run['reason'])[:100]})")
                self.client.call("run.resume")
            time.sleep(0.5)
        else:
            raise TimeoutError(f"campaign {added['campaign_id']} did not finish")
        lines = self.client.call("results.list", {"campaigns": [added["campaign_id"]]})
        return lines["trials"]

    def plant_peak(self, truth: LiquidTruth, line: dict) -> float:
        """The peak |η| (m) the twin's whole plant gives the recipe a trial line ran, offline:
        beside the camera's measured peak, it shows what the measurement reads of the truth."""
        detail = self.client.call("queue.get", {"id": line["item_id"], "include_recipe": True})
        recipe = Recipe.model_validate(detail["recipe"])
        if recipe.name != line["recipe"]:
            raise RuntimeError(f"item {line['item_id']} holds {recipe.name}, not the "
                               f"{line['recipe']} it ran")
        acc = np.asarray(recipe.a)
        sign = -1.0 if line["mirrored"] else 1.0
        return float(np.max(np.abs(through_the_servo(truth, sign * acc))))

    def camera_figures(self, line: dict) -> dict | None:
        """The trial's `details["camera"]`: what its frames went through (None before they were
        recorded)."""
        results = self.client.call("queue.get", {"id": line["item_id"]})["results"]
        return results[-1]["details"].get("camera")

    def residuals(self, campaign: str) -> list[float]:
        """A learning campaign's measured residual |η| after the motion (m), per iteration."""
        return self._iterations(campaign, "measured_residual_m")

    def costs(self, campaign: str) -> list[float]:
        """A learning campaign's measured cost J (s), per iteration."""
        return self._iterations(campaign, "measured_cost")

    def _iterations(self, campaign: str, column: str) -> list[float]:
        import sqlite3

        path = self.folder / "state" / "labd.db"
        with sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True) as conn:
            rows = conn.execute(f"SELECT l.{column} FROM learn_iterations l JOIN campaigns c ON "
                                "c.id = l.campaign_id WHERE c.name = ? ORDER BY l.iteration",
                                (campaign,)).fetchall()
        return [row[0] for row in rows]


def _learn(name: str, **learn: object) -> dict:
    return {"campaign": {"name": name, "policy": {"learn": learn, "settle": STILL}}}


def _single(name: str, recipe: Recipe) -> dict:
    return {"recipes": [recipe.model_dump(mode="json", by_alias=True)], "name": name,
            "policy": {"settle": STILL}}


DAEMON_CASES = ("learned", "time-limit", "time-model", "slosh", "slosh-loose")
"""The cases `through_the_daemon` runs: the learned models' plans, the time loop with each
correction, the slosh loop at η ≤ 5 mm and at the looser `LOOSE_ETA_MAX`."""

LOOSE_ETA_MAX = 0.008
"""A slosh loop's limit (m) that no plan at 1.5 s reaches on either twin (the analytic plan
measures 7.4 mm on the sloshier one): there the loop's residual is the cost's alone to set. At
5 mm the limit binds on the sloshier twin, whose shortest calm duration is 1.46–1.48 s."""


def through_the_daemon(name: str, config: LiquidTruthConfig, truth: LiquidTruth,
                       models: dict, cases: tuple[str, ...] = DAEMON_CASES,
                       repeat: int = 1, host_stall: tuple[float, float] | None = None) -> None:
    """The must-show cases on the simulated daemon: the twin's liquid behind the emulated
    controller, the synthetic camera and the vision pipeline measuring η. Each learning case
    runs `repeat` times, as separate campaigns of one daemon (each its own loop)."""
    from plans.ocp.learned import plan_on_learned

    problem = OCPProblem(goal="time", distance=0.6, eta_max=ETA_MAX)
    offline, bound, tailored = true_bound(truth), servo_aware_bound(truth), tailored_bound(truth)
    from plans.ocp.errors import PlanningError

    learned: dict[str, Recipe | str] = {}
    for arch, model in (models.items() if "learned" in cases else ()):
        try:
            learned[arch] = plan_on_learned(problem, model).recipe
        except PlanningError as exc:  # reported, not hidden: the other cases still run
            learned[arch] = f"no plan: {str(exc)[:160]}"
    with tempfile.TemporaryDirectory() as folder, \
            SimulatedDaemon(config, Path(folder), host_stall) as daemon:
        if host_stall is not None:
            print(f"  the emulator's tick thread held {host_stall[0]:g} ms every "
                  f"{host_stall[1]:g} s (--host-stall)")
        print(f"  through the simulated daemon (settle: |η| < 0.1 mm for 0.5 s); servo-aware "
              f"bound (bisection on the twin's whole plant: emulated servo, then the truth) "
              f"{bound:.3f} s; offline bound (the truth alone) {offline:.3f} s; tailored bound "
              f"(the whole plant, motions shaped on the truth's own factors) {tailored:.3f} s")
        for arch, recipe in learned.items():
            if isinstance(recipe, str):
                print(f"    on {arch:9s}:   {recipe}")
                continue
            line = daemon.run(_single(f"on-{arch}", recipe))[-1]
            print(f"    on {arch:9s}:   {line['duration_s']:.3f} s, measured peak "
                  f"{line['peak_eta_measured_m'] * 1e3:.2f} mm ({line['state']})")
        losses: list[FrameLoss] = []
        for run in range(1, repeat + 1):
            for correction in ("limit", "model"):  # the tightened limit, then the fitted model
                if f"time-{correction}" in cases:
                    losses += _time_loop(daemon, truth, f"learn-time-{correction}-{run}",
                                         correction, bound, tailored)
            for case, eta_max in (("slosh", ETA_MAX), ("slosh-loose", LOOSE_ETA_MAX)):
                if case in cases:
                    _slosh_loop(daemon, f"learn-{case}-{run}", eta_max)
        if losses:
            print(f"    time loops' camera over {len(losses)} trials: {frame_loss_summary(losses)}")


@dataclass(frozen=True)
class FrameLoss:
    """What a trial's camera lost, read back from its MCAP (`/slosh/eta`, one message per frame
    measured): frames `lost` (gaps in the frame ids), the `longest_hole_s` they left, and the
    longest gap between trusted frames (`longest_untrusted_s`, refused frames included), over
    `frames` frame ids spanned (all 0 for a trial that left no file)."""

    frames: int
    lost: int
    longest_hole_s: float
    longest_untrusted_s: float

    @staticmethod
    def of(line: dict, frame_rate: float = 1 / CAMERA_DT) -> FrameLoss:
        ids, trusted = [], []
        if not line.get("file") or not Path(line["file"]).is_file():
            return FrameLoss(frames=0, lost=0, longest_hole_s=0.0, longest_untrusted_s=0.0)
        with Path(line["file"]).open("rb") as stream:
            for _, _, message in make_reader(stream).iter_messages(topics=["/slosh/eta"]):
                body = json.loads(message.data)
                ids.append(body["frame_id"])
                if body.get("ok"):
                    trusted.append(body["frame_id"])
        seen = np.unique(ids)
        gaps = np.diff(seen) - 1
        trusted_gaps = np.diff(np.unique(trusted)) - 1
        return FrameLoss(frames=int(seen[-1] - seen[0] + 1) if seen.size else 0,
                         lost=int(gaps.sum()),
                         longest_hole_s=float(gaps.max(initial=0)) / frame_rate,
                         longest_untrusted_s=float(trusted_gaps.max(initial=0)) / frame_rate)


def frame_loss_summary(losses: list[FrameLoss]) -> str:
    """Frames lost per trial (mean / max, and the share of the frames), the longest hole."""
    lost = np.array([loss.lost for loss in losses], dtype=float)
    spanned = sum(loss.frames for loss in losses)
    return (f"frames lost per trial mean {lost.mean():.1f} / max {lost.max():.0f} "
            f"({lost.sum() / max(spanned, 1):.1%} of {spanned}), longest hole "
            f"{max(loss.longest_hole_s for loss in losses) * 1e3:.0f} ms (between trusted frames "
            f"{max(loss.longest_untrusted_s for loss in losses) * 1e3:.0f} ms)")


def _time_loop(daemon: SimulatedDaemon, truth: LiquidTruth, campaign: str, correction: str,
               bound: float, tailored: float) -> list[FrameLoss]:
    """One time-optimal learning campaign with `correction`, and its figures against the
    servo-aware and the tailored bounds."""
    lines = daemon.run(_learn(campaign, target="time", eta_max=ETA_MAX, trials=5,
                              correction=correction))
    runs = [line for line in lines if line["learn_iteration"] is not None]
    trail = ", ".join(f"{r['duration_s']:.3f} s/{r['peak_eta_measured_m'] * 1e3:.2f} "
                      f"mm (plant {daemon.plant_peak(truth, r) * 1e3:.2f})" for r in runs)
    final = runs[-1]
    later = [r["peak_eta_measured_m"] for r in runs[1:]]
    # The targets: the first trial may exceed; one of the next three measures in the
    # band (the loop stops there unless a hole in its window could hide a crest); no later
    # trial above 5.25 mm; that trial within 3 % of the shortest calm duration (the tailored
    # bound).
    landed = next((r for r in runs[:4] if 0.95 * ETA_MAX <= r["peak_eta_measured_m"] <= ETA_MAX),
                  None)
    met = (landed is not None and max(later, default=0.0) <= 1.05 * ETA_MAX
           and abs(landed["duration_s"] / tailored - 1.0) <= 0.03)
    print(f"    {campaign} (measured, and the plant's true peak offline): {len(runs)} trials "
          f"[{trail}] -> {final['learn_action']}; final {final['duration_s'] / bound:.3f}x the "
          f"servo-aware bound ({final['duration_s'] / tailored:.3f}x the tailored one); later "
          f"trials max {max(later, default=0) * 1e3:.2f} mm; targets "
          f"{'met' if met else 'MISSED'}")
    losses = [FrameLoss.of(r) for r in runs]
    print("      camera: " + "; ".join(f"{loss.lost} lost, hole {loss.longest_hole_s * 1e3:.0f} ms"
                                       for loss in losses)
          + f" -> {frame_loss_summary(losses)}")
    print("      frame path: " + "; ".join(_frame_path(daemon.camera_figures(r)) for r in runs))
    return losses


def _frame_path(camera: dict | None) -> str:
    """A trial's `details["camera"]`: losses by cause, the vision's time and the latency (ms)."""
    if camera is None:
        return "no figures"
    vision, cpu, latency = camera["vision_ms"], camera["vision_cpu_ms"], camera["latency_ms"]
    return (f"underruns {camera['underruns']}, overflows {camera['overflows']}, vision p50/p99 "
            f"{vision['p50']:.2f}/{vision['p99']:.2f} ms (CPU {cpu['p50']:.2f}/{cpu['p99']:.2f}), "
            f"exposure-to-eta p50/p99/max {latency['p50']:.1f}/{latency['p99']:.1f}/"
            f"{latency['max']:.0f} ms")


def _slosh_loop(daemon: SimulatedDaemon, campaign: str, eta_max: float) -> None:
    """One slosh-minimising learning campaign at 1.5 s for `eta_max` (m): its first trial is the
    analytic plan; per trial the measured peak, residual after the motion, and cost J."""
    lines = daemon.run(_learn(campaign, target="slosh", duration=1.5, eta_max=eta_max,
                              trials=5))
    runs = [line for line in lines if line["learn_iteration"] is not None]
    residuals = daemon.residuals(campaign)
    costs = daemon.costs(campaign)
    trail = " -> ".join(f"{r['peak_eta_measured_m'] * 1e3:.2f}/{res * 1e3:.2f} mm/{j:.3f}"
                        for r, res, j in zip(runs, residuals, costs, strict=True))
    print(f"    {campaign}, 1.5 s, η ≤ {eta_max * 1e3:.0f} mm, per trial peak/residual/J (s): "
          f"{trail} -> {runs[-1]['learn_action']}; residual analytic {residuals[0] * 1e3:.2f} "
          f"mm, after learning {residuals[-1] * 1e3:.2f} mm")
    for run in runs[:-1]:
        print(f"      after trial {run['learn_iteration']}: {run['learn_action'][:90]}")


def _settle_figures(lines: list[dict]) -> str:
    """Mean and max settle time per trial (the damping decision and move included: the
    runner's phases before the motion, beyond placing), trials per hour, |η| at each start."""
    waits, starts = [], []
    for line in lines:
        phases = line["details"]["phases_s"]
        waits.append(phases.get("active_settle", 0.0) + phases.get("settle", 0.0))
        starts.append(line["details"]["settle"].get("eta_at_start_m") or 0.0)
    span = lines[-1]["finished_at"] - lines[0]["started_at"]
    damped = sum(bool(line["details"].get("active_settling", {}).get("damped"))
                 for line in lines)
    reasons: dict[str, int] = {}
    for line in lines:
        reason = line["details"].get("active_settling", {}).get("reason")
        if reason is not None:
            key = " ".join(reason.split("(")[0].split()[:3])  # "wait: poor estimate", …
            reasons[key] = reasons.get(key, 0) + 1
    hooks = [line["details"]["active_settling"] for line in lines
             if "active_settling" in line["details"]]
    moved = [h for h in hooks if h["damped"]]
    errors = [h["startup_error_s"] for h in moved if h.get("startup_error_s") is not None]
    flask = (f"; moves mean {np.mean([h['move_s'] for h in moved]):.2f} s, rounds mean "
             f"{np.mean([len(h.get('rounds') or [1]) for h in moved]):.1f}, start-up error "
             f"mean {np.mean(errors) * 1e3:.0f} ms (|max| {np.max(np.abs(errors)) * 1e3:.0f})"
             f"; planning mean {np.mean([h['planning_s'] for h in hooks]):.2f} s; last fit "
             f"{hooks[-1].get('flask', {}).get('fit')}, moves measured "
             f"{hooks[-1].get('flask', {}).get('moves_measured')} (gain × "
             f"{hooks[-1].get('flask', {}).get('move_gain_scale')}, delay "
             f"{hooks[-1].get('flask', {}).get('move_delay_s')} s)" if moved and errors else "")
    return (f"wait mean {np.mean(waits):.2f} s, max {np.max(waits):.2f} s; "
            f"{3600 * len(lines) / span:.0f} trials/h; |η| at the start mean "
            f"{np.mean(starts) * 1e3:.3f} mm, max {np.max(starts) * 1e3:.3f} mm; damped {damped}"
            f" of {len(lines)}" + (f"; decisions {reasons}" if reasons else "") + flask)


def _round_text(round_: dict) -> str:
    """One round of the hook, short: its decision and where its time went (ms)."""
    late = round_.get("late_s")
    return (f"{' '.join(round_['reason'].split('(')[0].split()[:3])} [lead "
            f"{round_['lead_s'] * 1e3:.0f}, frame age {round_['frame_age_s'] * 1e3:.0f}, "
            f"planning {round_['planning_s'] * 1e3:.0f}"
            + ("" if late is None else f", late {late * 1e3:+.0f}")
            + (f", move {round_['move_s'] * 1e3:.0f}" if round_["move_s"] else "")
            + (f", response × {response['gain_ratio']:.2f} {response['shift_s'] * 1e3:+.0f} ms"
               if (response := round_.get("response")) else "") + "]")


def _per_trial(lines: list[dict]) -> str:
    """Each trial's wait (the hook, then the camera's hold) and the hook's rounds."""
    rows = []
    for line in lines:
        phases, detail = line["details"]["phases_s"], line["details"]
        hook = detail.get("active_settling", {})
        peak = (line.get("peak_eta_measured_m") or 0.0) * 1e3
        rows.append(f"      {line['recipe'][:28]:28s} peak {peak:4.1f} mm, fits "
                    f"{hook.get('flask', {}).get('fits')}, wait "
                    f"{phases.get('active_settle', 0.0):.2f}"
                    f" + {phases.get('settle', 0.0):.2f} s, |η| at start "
                    f"{(detail['settle'].get('eta_at_start_m') or 0.0) * 1e3:.3f} mm: "
                    + "; ".join(_round_text(r) for r in hook.get("rounds", [])))
    return "\n".join(rows)


def _overruns(lines: list[dict]) -> str:
    """How often a planned move was not ready in time, and the frame ages and planning times."""
    rounds = [r for line in lines
              for r in line["details"].get("active_settling", {}).get("rounds", [])]
    planned = [r for r in rounds if r.get("late_s") is not None]
    if not planned:
        return ""
    late = [r for r in planned if r["late_s"] > 0]
    return (f"; {len(late)} of {len(planned)} planned moves overran; frame age at planning "
            f"mean {np.mean([r['frame_age_s'] for r in planned]) * 1e3:.0f} ms (max "
            f"{np.max([r['frame_age_s'] for r in planned]) * 1e3:.0f}), planning mean "
            f"{np.mean([r['planning_s'] for r in planned]) * 1e3:.0f} ms (max "
            f"{np.max([r['planning_s'] for r in planned]) * 1e3:.0f}), lead mean "
            f"{np.mean([r['lead_s'] for r in planned]) * 1e3:.0f} ms")


def settling_through_the_daemon(config: LiquidTruthConfig, trials: int,
                                campaigns: tuple[str, ...] = CAMPAIGNS,
                                verbose: bool = False) -> None:
    """The demo campaign, then an acquisition campaign of `trials` random recipes (those of
    `campaigns`), through the simulated daemon, with active settling off and on (the
    campaign's settle rule otherwise); each trial's wait and rounds are printed for the demo,
    and with `verbose` for every campaign."""
    from plans.campaign import load_campaign

    demo = load_campaign(Path(__file__).resolve().parents[1] / "recipes" / "campaigns" /
                         "demo.toml")
    acquisition = random_recipes(11, trials)
    for active in (False, True):
        settle = demo.policy.settle.model_copy(update={"active": active})
        policy = demo.policy.model_copy(update={"settle": settle})
        with tempfile.TemporaryDirectory() as folder, \
                SimulatedDaemon(config, Path(folder)) as daemon:
            runs = {}
            for name in campaigns:
                recipes = {"demo": demo.recipes, "acquisition": acquisition}[name]
                daemon.run({"recipes": [r.model_dump(mode="json", by_alias=True)
                                        for r in recipes], "name": name,
                            "policy": policy.model_dump(mode="json")})
                runs[name] = [{**daemon.client.call("queue.get", {"id": line["item_id"]})
                               ["results"][-1], "recipe": line["recipe"]}
                              for line in daemon.client.call(
                                  "results.list", {"campaigns": [name]})["trials"]]
        for name, lines in runs.items():
            done = [line for line in lines if line["status"] == "done"]
            print(f"  daemon settling {'active ' if active else 'passive'} {name} "
                  f"({len(done)} of {len(lines)} done): {_settle_figures(done)}"
                  f"{_overruns(done)}")
            if name == "demo" or verbose:
                print(_per_trial(done))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=50, help="settling campaign length")
    parser.add_argument("--epochs", type=int, default=6, help="training epochs (reduced)")
    parser.add_argument("--count", type=int, default=48, help="training trajectories")
    parser.add_argument("--no-train", action="store_true", help="skip the learned models")
    parser.add_argument("--models", type=Path, metavar="DIR",
                        help="the default twin's learned models from DIR/ARCH/model.onnx (e.g. "
                             "`labd model train` on the seed's 9,822 set) instead of small ones "
                             "trained here")
    parser.add_argument("--daemon", choices=["yes", "no", "only"], default="yes",
                        help="also run the must-show cases through the simulated daemon")
    parser.add_argument("--twin", choices=["both", *TWINS], default="both")
    parser.add_argument("--cases", default=",".join(DAEMON_CASES),
                        help="the daemon's cases, comma-separated, from "
                             f"{','.join(DAEMON_CASES)} (default all)")
    parser.add_argument("--repeat", type=int, default=1,
                        help="run each daemon learning case this many times")
    parser.add_argument("--no-settling", action="store_true",
                        help="skip the settling campaigns through the daemon")
    parser.add_argument("--only-settling", action="store_true",
                        help="active settling alone (offline; with --daemon, then the daemon's)")
    parser.add_argument("--campaigns", choices=["both", *CAMPAIGNS], default="both",
                        help="the settling campaigns to run (both: the demo, then acquisition)")
    parser.add_argument("--per-trial", action="store_true",
                        help="print every daemon settling trial's wait and rounds")
    parser.add_argument("--host-stall", metavar="MS,EVERY_S",
                        help="hold the daemon's emulated controller MS ms every EVERY_S s (a "
                             "loaded host) in the learning cases (benchmarks/stalled_daemon.py)")
    args = parser.parse_args()
    cases = tuple(args.cases.split(","))
    if unknown := set(cases) - set(DAEMON_CASES):
        parser.error(f"--cases: unknown {sorted(unknown)}; choose from {DAEMON_CASES}")
    campaigns = CAMPAIGNS if args.campaigns == "both" else (args.campaigns,)
    host_stall = None
    if args.host_stall is not None:
        try:
            stall_ms, every_s = (float(v) for v in args.host_stall.split(","))
        except ValueError:
            parser.error(f"--host-stall: MS,EVERY_S (two numbers), got {args.host_stall!r}")
        if not (0 < stall_ms <= 5000 and 0 < every_s <= 60):
            parser.error(f"--host-stall: need 0 < MS <= 5000 and 0 < EVERY_S <= 60, got "
                         f"{args.host_stall!r}")
        host_stall = (stall_ms, every_s)
    print("bench_closed_loop: the plant is the twin's truth offline, then the simulated daemon "
          "(--daemon); the machine is shared and loaded, so times are indicative")
    for name, config in TWINS.items():
        if args.twin not in ("both", name):
            continue
        truth = LiquidTruth(MODEL, config)
        print(f"twin {name}: {config.model_dump(include={'gain_scale', 'frequency_scale'})}")
        if args.only_settling:
            if args.daemon != "only":
                settling(name, truth, args.trials, campaigns)
            if args.daemon != "no":
                settling_through_the_daemon(config, args.trials, campaigns, args.per_trial)
            continue
        with tempfile.TemporaryDirectory() as folder:
            if args.no_train:
                models = {}
            elif args.models is not None and name == "default":
                models = trained_models(args.models)
            else:
                models = train_models(config, Path(folder), args.epochs, args.count)
            if args.daemon != "only":
                time_optimal(name, truth, models)
            if args.daemon != "no":
                through_the_daemon(name, config, truth, models, cases, args.repeat, host_stall)
        if args.daemon != "only":
            slosh(name, truth)
            settling(name, truth, args.trials, campaigns)
        if args.daemon != "no" and not args.no_settling:
            settling_through_the_daemon(config, args.trials, campaigns, args.per_trial)
    return 0


if __name__ == "__main__":
    sys.exit(main())
