"""Optimal control of sloshing: the convex planners against the seed's single-shooting method.

Example tank, D = 0.6 m, η_lim = 5 mm over the motion and a 1 s settle window, a_max = 3 m/s²,
j_max = 100 m/s³, 4 ms grid. Each figure is printed with its ratio against the baseline measured
in the same run: the seed's method (single shooting, RK4, IPOPT with L-BFGS, exact gradients),
capped at BASELINE_CAP_S of wall time per problem so that the run ends in about two minutes. A
capped baseline is reported as capped, with the objective it had reached.

    .venv/bin/python benchmarks/bench_ocp.py
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np

from plans.ocp import Goal, OCPProblem, plan
from plans.ocp.baseline import SEED_INITIAL_DURATION, BaselineResult, seed_baseline
from plans.ocp.feasibility import jerk_limited_time
from plans.ocp.result import mixing_rate, slosh_cost
from plans.recipe import Recipe

BASELINE_CAP_S = 40.0
BASELINE_MAX_ITER = 3000
SEED_TIME_OPTIMAL_S = 1.33
"""Seed §4.3: time-optimal planning cut the move "from 2 s to 1.33 s"."""
FIXED_DURATION_S = 1.332
"""The seed's 1.33 s on the 4 ms grid, for the fixed-time comparison."""
REPEATS = 3


def timed(run: Callable[[], Recipe]) -> tuple[Recipe, float]:
    """The recipe and the median wall time (s) of REPEATS runs."""
    times, recipe = [], None
    for _ in range(REPEATS):
        start = time.perf_counter()
        recipe = run()
        times.append(time.perf_counter() - start)
    assert recipe is not None
    return recipe, statistics.median(times)


def baseline_peak(problem: OCPProblem, result: BaselineResult) -> float:
    """The exact model's peak |η| (m) at the samples the baseline constrains: its own grid of
    step h during the motion, then the 4 ms grid over the settle window."""
    motion, state = problem.model.simulate(result.acc, result.h, return_state=True)
    settle = problem.model.simulate(np.zeros(problem.settle_samples + 1), problem.dt,
                                    initial_state=state)
    return float(max(np.max(np.abs(motion)), np.max(np.abs(settle))))


def describe(result: BaselineResult) -> str:
    ending = "converged" if result.converged else f"NOT converged, stopped: {result.status}"
    return f"{result.iterations} iterations, {ending}"


def main() -> None:
    eta_max = 0.005
    timing = OCPProblem(goal="time", distance=0.6, eta_max=eta_max)
    print("Time-optimal, D = 0.6 m, η_lim = 5 mm, settle 1 s")
    ours, ours_s = timed(lambda: plan(timing))
    free = plan(OCPProblem(goal="time", distance=0.6, eta_max=None))
    seed = seed_baseline(timing, max_iter=BASELINE_MAX_ITER, max_wall_time=BASELINE_CAP_S)
    seed_peak = baseline_peak(timing, seed)
    print(f"  convex bisection (Clarabel): T = {ours.duration:.3f} s, solve {ours_s * 1e3:.0f} ms,"
          f" {ours.meta['convex_solves']} convex solves, peak η "
          f"{ours.meta['predicted_eta_peak'] * 1e3:.4f} mm, one sample shorter: min peak "
          f"{ours.meta['min_peak_one_sample_shorter_m'] * 1e3:.4f} mm > 5 mm")
    print(f"  seed baseline (single shooting RK4 + IPOPT, from T = {SEED_INITIAL_DURATION} s): "
          f"T = {seed.duration:.4f} s on a {seed.h * 1e3:.3f} ms grid, {seed.solve_time:.1f} s, "
          f"{describe(seed)}, exact-model peak η {seed_peak * 1e3:.4f} mm "
          f"({'violates' if seed_peak > eta_max else 'meets'} η_lim)")
    print(f"  speed-up: {seed.solve_time / ours_s:.0f}× (baseline "
          f"{'capped at ' + str(BASELINE_CAP_S) + ' s' if not seed.converged else 'converged'})")
    print(f"  T: ours {ours.duration:.3f} s | seed thesis {SEED_TIME_OPTIMAL_S} s "
          f"(ratio {ours.duration / SEED_TIME_OPTIMAL_S:.3f}) | jerk-limited bound without η: "
          f"{free.duration:.3f} s on the grid, {jerk_limited_time(timing):.4f} s continuous")

    fixed = OCPProblem(goal="slosh", distance=0.6, duration=FIXED_DURATION_S, eta_max=eta_max)
    print(f"\nFixed-time slosh minimisation, T = {FIXED_DURATION_S} s, "
          "J = ∫(η/η_ref)² + 0.1·(η̇/ω₁η_ref)² + 1e-3·(j/j_max)² dt")
    qp, qp_s = timed(lambda: plan(fixed))
    base = seed_baseline(fixed, max_iter=BASELINE_MAX_ITER, max_wall_time=BASELINE_CAP_S)
    base_cost, base_peak = slosh_cost(fixed, base.acc), baseline_peak(fixed, base)
    print(f"  sparse QP (Clarabel): J = {qp.meta['objective']:.6f} s, solve {qp_s * 1e3:.0f} ms, "
          f"{qp.meta['iterations']} iterations, peak η {qp.meta['predicted_eta_peak'] * 1e3:.4f}"
          f" mm, residual {qp.meta['predicted_eta_residual'] * 1e3:.3f} mm")
    print(f"  seed baseline: J = {base_cost:.6f} s (exact model), {base.solve_time:.1f} s, "
          f"{describe(base)}, peak η {base_peak * 1e3:.4f} mm")
    print(f"  speed-up: {base.solve_time / qp_s:.0f}×; objective ratio baseline/ours "
          f"{base_cost / qp.meta['objective']:.7f}")

    hybrid, hybrid_s = timed(lambda: plan(fixed.model_copy(update={"hybrid": "zv"})))
    delay = hybrid.duration - hybrid.meta["base_duration"]
    print(f"\nHybrid (QP through ZV at T − delay {delay:.3f} s, then ZV), "
          f"T = {hybrid.duration:.3f} s: peak η "
          f"{hybrid.meta['predicted_eta_peak'] * 1e3:.4f} mm, residual "
          f"{hybrid.meta['predicted_eta_residual'] * 1e3:.3f} mm (plain QP: "
          f"{qp.meta['predicted_eta_residual'] * 1e3:.3f} mm, ratio "
          f"{hybrid.meta['predicted_eta_residual'] / qp.meta['predicted_eta_residual']:.2f}), "
          f"J {hybrid.meta['slosh_cost']:.4f} s, solve {hybrid_s * 1e3:.0f} ms")
    fastest, fastest_s = timed(lambda: plan(timing.model_copy(update={"hybrid": "zv"})))
    print(f"  time-optimal hybrid: T = {fastest.duration:.3f} s (plain {ours.duration:.3f} s), "
          f"residual {fastest.meta['predicted_eta_residual'] * 1e3:.3f} mm (plain "
          f"{ours.meta['predicted_eta_residual'] * 1e3:.3f} mm), solve {fastest_s:.2f} s")

    mixing = OCPProblem(goal="mixing", distance=0.6, duration=2.0, eta_max=eta_max)
    start = time.perf_counter()
    mixed = plan(mixing)
    mixing_s = time.perf_counter() - start
    calm = plan(mixing.model_copy(update={"goal": Goal.SLOSH}))
    calm_rate = mixing_rate(mixing, np.asarray(calm.arrays[2]))
    print(f"\nMixing, T = 2.0 s: mean (η̇/ω₁η_ref)² = {mixed.meta['objective']:.3f} "
          f"(convex warm start {mixed.meta['warm_start_rate']:.3f}, slosh-minimising motion "
          f"{calm_rate:.4f}: ratio {mixed.meta['objective'] / calm_rate:.0f}×), {mixing_s:.1f} s, "
          f"{mixed.meta['iterations']} iterations, peak η "
          f"{mixed.meta['predicted_eta_peak'] * 1e3:.4f} mm")


if __name__ == "__main__":
    main()
