"""Multiple shooting with CasADi + IPOPT on the sample grid, for any `ShootingDynamics`.

Every sample's state is a decision variable and each interval's dynamics an equality
constraint, so the constraint Jacobian is block-banded and IPOPT's sparse linear algebra scales
with N (the seed's single shooting makes it dense). The settle window after the motion is shot
the same way, with a = 0. Constraints match the convex transcription (`plans.ocp.transcription`):
the same variables a, v, s, the same exact kinematic recursions, the same tightened bounds.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from plans.ocp.dynamics import ShootingDynamics
from plans.ocp.errors import SolverError
from plans.ocp.fixed_time import solve_slosh
from plans.ocp.problem import OCPProblem
from plans.ocp.result import SolveReport
from plans.ocp.transcription import LIMIT_MARGIN
from plans.recipe import integrate

FloatArray = NDArray[np.float64]

IPOPT_SUCCESS = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}


class MultipleShooting:
    """The NLP of a rest-to-rest move in `n_intervals` samples under `dynamics`.

    Attributes `acc`, `eta`, `rate` and `jerk` are CasADi expressions of the decision vector for
    building objectives: accelerations (m/s², N+1), η/η_ref and η̇/(ω₁η_ref) over the motion and
    then the settle window, and jerk/j_max (N).
    """

    def __init__(self, problem: OCPProblem, n_intervals: int,
                 dynamics: ShootingDynamics) -> None:
        self.problem, self.dynamics = problem, dynamics
        self.n_intervals = n = n_intervals
        ns = dynamics.n_state
        settle, dt, lim = problem.settle_samples, problem.dt, problem.limits
        keep = 1.0 - LIMIT_MARGIN
        self.acc, self.vel, self.pos = (ca.MX.sym(name, n + 1) for name in "avs")
        states = ca.MX.sym("z", ns, n + 1)
        tail = ca.MX.sym("zs", ns, settle)
        self.x = ca.vertcat(self.acc, self.vel, self.pos, ca.vec(states), ca.vec(tail))
        self._sizes = (n + 1, n + 1, n + 1, ns * (n + 1), ns * settle)

        a_row = self.acc.T
        shots = [ca.vec(states[:, 1:] - dynamics.step.map(n)(states[:, :-1], a_row[:, :-1],
                                                             a_row[:, 1:]))]
        if settle:
            rest = ca.horzcat(states[:, -1:], tail)
            shots.append(ca.vec(rest[:, 1:] - dynamics.step.map(settle)(rest[:, :-1], 0, 0)))
        kinematics = [
            self.vel[1:] - self.vel[:-1] - dt / 2 * (self.acc[1:] + self.acc[:-1]),
            self.pos[1:] - self.pos[:-1] - dt / 2 * (self.vel[1:] + self.vel[:-1])
            + dt**2 / 12 * (self.acc[1:] - self.acc[:-1]),
        ]
        everything = ca.horzcat(states, tail)
        self.eta = dynamics.eta.map(n + 1 + settle)(everything).T
        self.rate = dynamics.rate.map(n + 1 + settle)(everything).T
        step = self.acc[1:] - self.acc[:-1]
        self.jerk = step / (dt * lim.j_max)

        equalities = ca.vertcat(*shots, *kinematics)
        groups: list[tuple[ca.MX, float]] = [(equalities, 0.0), (step, lim.j_max * dt * keep)]
        if problem.eta_max is not None:
            groups.append((self.eta, problem.eta_max / problem.eta_reference * keep))
        self.g = ca.vertcat(*(expr for expr, _ in groups))
        self.ubg = np.concatenate([np.full(expr.shape[0], bound) for expr, bound in groups])
        self.lbg = -self.ubg

        bounds = [np.full(n + 1, lim.a_max * keep), np.full(n + 1, lim.v_max * keep),
                  np.full(n + 1, lim.workspace_length * keep), np.full(ns * (n + 1), np.inf),
                  np.full(ns * settle, np.inf)]
        self.ubx = np.concatenate(bounds)
        self.lbx = -self.ubx
        v0, p0, z0 = n + 1, 2 * (n + 1), 3 * (n + 1)
        for index, value in ((0, 0.0), (n, 0.0), (v0, 0.0), (v0 + n, 0.0), (p0, 0.0),
                             (p0 + n, problem.distance)):
            self.lbx[index] = self.ubx[index] = value
        self.lbx[z0:z0 + ns] = self.ubx[z0:z0 + ns] = 0.0

    def initial_guess(self, acc: FloatArray) -> FloatArray:
        """The decision vector of the motion `acc` (m/s²): its kinematics and simulated states."""
        s, v = integrate(acc, self.problem.dt)
        states = self.dynamics.rollout(acc)
        tail = self.dynamics.rollout(np.zeros(self.problem.settle_samples + 1), states[-1])[1:]
        return np.concatenate([acc, v, s, states.ravel(), tail.ravel()])

    def solve(self, objective: ca.MX, warm_acc: FloatArray, *, solver_name: str,
              max_iter: int = 500, max_wall_time: float = 120.0,
              expand: bool = True) -> tuple[FloatArray, SolveReport]:
        """Minimise `objective` from the warm start `warm_acc` (m/s²); returns a and a report.

        `expand` turns the MX graph into SX for speed; pass False for black-box dynamics.
        Raises SolverError unless IPOPT reports success.
        """
        options = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                   "ipopt.tol": 1e-9, "ipopt.constr_viol_tol": 1e-9,
                   # Many η bounds switch between active and inactive; the adaptive barrier
                   # update copes with that in about a third of the monotone rule's iterations.
                   "ipopt.mu_strategy": "adaptive",
                   "ipopt.max_iter": max_iter, "ipopt.max_wall_time": max_wall_time,
                   "expand": expand}
        start = time.perf_counter()
        solver = ca.nlpsol("ms", "ipopt", {"x": self.x, "f": objective, "g": self.g}, options)
        solution = solver(x0=self.initial_guess(warm_acc), lbx=self.lbx, ubx=self.ubx,
                          lbg=self.lbg, ubg=self.ubg)
        elapsed = time.perf_counter() - start
        stats = solver.stats()
        status = str(stats["return_status"])
        if status not in IPOPT_SUCCESS:
            raise SolverError(f"IPOPT ({solver_name}) stopped with status {status} after "
                              f"{stats['iter_count']} iterations; no recipe emitted")
        x = np.asarray(solution["x"]).ravel()
        return x[: self.n_intervals + 1], SolveReport(
            solver_name, status, int(stats["iter_count"]), elapsed, float(solution["f"]),
            {"n_intervals": self.n_intervals, "problem_size": int(self.x.shape[0])})


def slosh_objective(nlp: MultipleShooting) -> ca.MX:
    """The multi-objective J (s) of `CostWeights`, on the shooting variables."""
    w, dt = nlp.problem.weights, nlp.problem.dt
    return dt * (w.eta * ca.sumsqr(nlp.eta) + w.eta_rate * ca.sumsqr(nlp.rate)
                 + w.jerk * ca.sumsqr(nlp.jerk))


def solve_slosh_shooting(problem: OCPProblem, dynamics: ShootingDynamics,
                         warm_acc: FloatArray | None = None, *, expand: bool = True,
                         objective: Callable[[MultipleShooting], ca.MX] = slosh_objective,
                         ) -> tuple[FloatArray, SolveReport]:
    """Fixed-time slosh minimisation (or another `objective`) for any dynamics.

    The warm start `warm_acc` (m/s²) defaults to the convex QP's optimum on the linear MSD model,
    the seed's two passes: a feasible first answer, then refinement on the model at hand.
    """
    if warm_acc is None:
        warm_acc, _ = solve_slosh(problem, problem.n_intervals)
    nlp = MultipleShooting(problem, problem.n_intervals, dynamics)
    return nlp.solve(objective(nlp), warm_acc, solver_name="ipopt (multiple shooting)",
                     expand=expand)
