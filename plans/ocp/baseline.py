"""The seed's own method, kept as the baseline: single shooting, RK4, an interior-point NLP.

The seed (§3.2) used MATLAB fmincon (interior point) with single shooting and a fixed-step RK4
integrator, and for the time-optimal goal it made the duration T a decision variable. Here the
same scheme runs on CasADi + IPOPT with L-BFGS Hessians (fmincon's interior-point default is a
quasi-Newton BFGS Hessian) and exact AD gradients (fmincon would fall back to finite
differences, so this baseline is, if anything, faster than the seed's):

- decision variables: the accelerations at N grid points, a_0 = a_N = 0, linear in between, and
  for the time goal T, the grid step being h = T/N;
- states [ξ (scaled modes), v, s] rolled out from rest by one RK4 step per interval (RK4 is exact
  for v and s under linear a, and its error on the modes is about 1e-7 at 4 ms), then the
  settle window at rest on the 4 ms grid;
- the same constraints as `plans.ocp`: |a|, |jerk|, |v|, |η| over motion and settle window,
  v_N = 0, s_N = D, and the same objective (T, or J of `CostWeights`).

It finds a local optimum from its initial guess (the seed started from 2 s), and it is bounded
here by `max_iter` and `max_wall_time` so that a benchmark run ends; the result says whether it
converged.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from plans.ocp.dynamics import msd_rhs, rk4
from plans.ocp.feasibility import prediction_for
from plans.ocp.problem import Goal, OCPProblem
from plans.ocp.shooting import IPOPT_SUCCESS
from plans.ocp.transcription import LIMIT_MARGIN

FloatArray = NDArray[np.float64]

SEED_INITIAL_DURATION = 2.0
"""The seed's starting point for the time-optimal goal (s): "from 2 s to 1.33 s"."""


@dataclass(frozen=True)
class BaselineResult:
    """The baseline's answer: accelerations on its own grid of step `h` (s), and how it ended."""

    acc: FloatArray
    h: float
    duration: float
    status: str
    converged: bool
    iterations: int
    solve_time: float
    objective: float


def _augmented_rhs(problem: OCPProblem) -> ca.Function:
    """ż for z = [ξ, v, s]: the scaled modal ODE plus v̇ = a, ṡ = v."""
    modes = msd_rhs(problem.model, problem.eta_reference)
    n = modes.size1_in(0)
    z, a = ca.SX.sym("z", n + 2), ca.SX.sym("a")
    return ca.Function("seed_rhs", [z, a], [ca.vertcat(modes(z[:n], a), a, z[n])])


def _cycloid(distance: float, duration: float, n_intervals: int) -> FloatArray:
    """A rest-to-rest cycloidal acceleration (m/s²): the initial guess."""
    t = np.linspace(0.0, duration, n_intervals + 1)
    return 2 * np.pi * distance / duration**2 * np.sin(2 * np.pi * t / duration)


def seed_baseline(problem: OCPProblem, *, max_iter: int = 300, max_wall_time: float = 60.0,
                  initial_duration: float = SEED_INITIAL_DURATION) -> BaselineResult:
    """Solve `problem` (goal time or slosh) the seed's way.

    For the time goal the grid has N = initial_duration/dt intervals, so h starts at dt and
    shrinks with T. For the slosh goal N = duration/dt and h = dt, the same grid as the QP.
    """
    if problem.goal is Goal.MIXING:
        raise ValueError("the seed baseline covers goals 'time' and 'slosh'")
    lim, dt, keep = problem.limits, problem.dt, 1.0 - LIMIT_MARGIN
    free_time = problem.goal is Goal.TIME
    duration0 = initial_duration if free_time else problem.n_intervals * dt
    n = round(duration0 / dt)
    prediction = prediction_for(problem)
    rhs = _augmented_rhs(problem)
    n_state = rhs.size1_in(0)

    z, a0, a1, h = ca.SX.sym("z", n_state), ca.SX.sym("a0"), ca.SX.sym("a1"), ca.SX.sym("h")
    step = ca.Function("rk4", [z, a0, a1, h], [rk4(rhs, z, a0, (a0 + a1) / 2, a1, h)])

    interior = ca.MX.sym("a", n - 1)
    duration = ca.MX.sym("T") if free_time else ca.MX(duration0)
    acc = ca.vertcat(0, interior, 0)
    h_motion = duration / n
    trajectory = step.mapaccum(n)(ca.DM.zeros(n_state), acc[:-1].T, acc[1:].T,
                                  ca.repmat(h_motion, 1, n))
    settle = problem.settle_samples
    rest = step.mapaccum(settle)(trajectory[:, -1], 0, 0, dt) if settle else ca.MX(n_state, 0)
    modal = ca.horzcat(trajectory, rest)[: prediction.n_state, :]
    eta = ca.mtimes(ca.DM(prediction.eta_row).T, modal)
    rate = ca.mtimes(ca.DM(prediction.rate_row).T, modal)
    vel, pos = trajectory[n_state - 2, :], trajectory[n_state - 1, :]
    jump = acc[1:] - acc[:-1]

    constraints = [(jump - lim.j_max * keep * h_motion, -np.inf, 0.0),
                   (-jump - lim.j_max * keep * h_motion, -np.inf, 0.0),
                   (vel.T, -lim.v_max * keep, lim.v_max * keep),
                   (pos.T, -lim.workspace_length * keep, lim.workspace_length * keep),
                   (vel[-1], 0.0, 0.0), (pos[-1] - problem.distance, 0.0, 0.0)]
    if problem.eta_max is not None:
        bound = problem.eta_max / prediction.eta_ref * keep
        constraints.append((eta.T, -bound, bound))
    g = ca.vertcat(*(expr for expr, _, _ in constraints))
    lbg = np.concatenate([np.full(e.shape[0], lo) for e, lo, _ in constraints])
    ubg = np.concatenate([np.full(e.shape[0], hi) for e, _, hi in constraints])

    guess = _cycloid(problem.distance, duration0, n)[1:-1]
    bound_a = np.full(n - 1, lim.a_max * keep)
    if free_time:
        x = ca.vertcat(duration, interior)
        objective = duration
        x0 = np.concatenate([[duration0], guess])
        lbx = np.concatenate([[2 * dt], -bound_a])
        ubx = np.concatenate([[lim.max_duration], bound_a])
    else:
        x = interior
        w = problem.weights
        objective = dt * (w.eta * ca.sumsqr(eta) + w.eta_rate * ca.sumsqr(rate)
                          + w.jerk * ca.sumsqr(jump / (dt * lim.j_max)))
        x0, lbx, ubx = guess, -bound_a, bound_a

    options = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
               "ipopt.hessian_approximation": "limited-memory", "ipopt.tol": 1e-8,
               "ipopt.max_iter": max_iter, "ipopt.max_wall_time": max_wall_time,
               # The dense single-shooting Jacobian evaluates about twice as fast through the
               # MX graph as through an expanded SX one (measured), so keep MX.
               "expand": False}
    start = time.perf_counter()
    solver = ca.nlpsol("seed", "ipopt", {"x": x, "f": objective, "g": g}, options)
    solution = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
    elapsed = time.perf_counter() - start
    stats = solver.stats()
    values = np.asarray(solution["x"]).ravel()
    found_duration = float(values[0]) if free_time else duration0
    accelerations = np.concatenate([[0.0], values[1:] if free_time else values, [0.0]])
    status = str(stats["return_status"])
    return BaselineResult(accelerations, found_duration / n, found_duration, status,
                          status in IPOPT_SUCCESS, int(stats["iter_count"]), elapsed,
                          float(solution["f"]))
