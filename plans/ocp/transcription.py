"""The rest-to-rest motion as a sparse convex program on the sample grid.

Variables, in this order: accelerations a_0…a_N (m/s²), velocities v_0…v_N (m/s), positions
s_0…s_N (m), then (with a model) the scaled modal states ξ_0…ξ_N (`prediction`), (for a hybrid
problem) the inner motion's accelerations before the shaper (`plans.ocp.hybrid`), and (for the
min-peak problem) one peak bound t = max|η|/η_ref. Keeping v, s and ξ as variables tied by the
exact one-step relations keeps every constraint row short, so the KKT system stays sparse and an
interior-point solve costs about O(N) instead of O(N³) for a dense η = M·a.

Every inequality is tightened by LIMIT_MARGIN so that the solver's tolerance (about 1e-8) can
never push a sample over a limit that the recipe check or the η check applies exactly.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
import scipy.sparse as sp

from plans.ocp import hybrid
from plans.ocp.errors import InfeasibleError
from plans.ocp.prediction import ModalPrediction
from plans.ocp.problem import OCPProblem
from plans.ocp.program import ConvexProgram

LIMIT_MARGIN = 1e-6
"""Relative tightening of every inequality (a_max, j_max, v_max, workspace, eta_max)."""


class EtaBound(Enum):
    """How |η| enters the program."""

    NONE = "none"
    """No bound (kinematic problem, or eta_max unset)."""
    LIMIT = "limit"
    """|η| ≤ eta_max over the motion and the settle window."""
    PEAK = "peak"
    """|η| ≤ t·η_ref with t a variable (the min-peak problem)."""


@dataclass(frozen=True)
class Layout:
    """Where each variable block sits in x."""

    n_intervals: int
    n_state: int
    with_peak: bool
    n_inner: int = 0
    """Samples of the inner (unshaped) motion of a hybrid problem; 0 without one."""

    @property
    def n_samples(self) -> int:
        return self.n_intervals + 1

    @property
    def a(self) -> slice:
        return slice(0, self.n_samples)

    @property
    def v(self) -> slice:
        return slice(self.n_samples, 2 * self.n_samples)

    @property
    def s(self) -> slice:
        return slice(2 * self.n_samples, 3 * self.n_samples)

    @property
    def xi(self) -> slice:
        start = 3 * self.n_samples
        return slice(start, start + self.n_samples * self.n_state)

    @property
    def xi_last(self) -> slice:
        """The terminal modal state ξ_N."""
        stop = self.xi.stop
        return slice(stop - self.n_state, stop)

    @property
    def inner(self) -> slice:
        """The inner motion's accelerations (hybrid problems)."""
        return slice(self.xi.stop, self.xi.stop + self.n_inner)

    @property
    def peak(self) -> int:
        if not self.with_peak:
            raise ValueError("this layout has no peak variable")
        return self.inner.stop

    @property
    def n_vars(self) -> int:
        return self.inner.stop + int(self.with_peak)


def place(block: sp.spmatrix, columns: slice | int, n_vars: int) -> sp.csr_matrix:
    """`block` with its columns moved to `columns` of an n_vars-wide matrix."""
    block = sp.coo_matrix(block)
    start = columns if isinstance(columns, int) else columns.start
    return sp.csr_matrix((block.data, (block.row, block.col + start)),
                         shape=(block.shape[0], n_vars))


def unit_row(index: int, n_vars: int) -> sp.csr_matrix:
    """The row selecting variable `index`."""
    return sp.csr_matrix(([1.0], ([0], [index])), shape=(1, n_vars))


def difference(n: int) -> sp.csr_matrix:
    """(n−1)×n forward difference: row k is x_{k+1} − x_k."""
    return sp.diags([-np.ones(n - 1), np.ones(n - 1)], [0, 1], shape=(n - 1, n), format="csr")


def average(n: int) -> sp.csr_matrix:
    """(n−1)×n mean of neighbours: row k is (x_k + x_{k+1})/2."""
    return sp.diags([np.full(n - 1, 0.5), np.full(n - 1, 0.5)], [0, 1], shape=(n - 1, n),
                    format="csr")


def state_rows(layout: Layout, row: np.ndarray) -> sp.csr_matrix:
    """Rows reading row·ξ_k at every sample k."""
    block = sp.kron(sp.identity(layout.n_samples), row[None, :])
    return place(block, layout.xi, layout.n_vars)


def settle_rows(layout: Layout, free: np.ndarray) -> sp.csr_matrix:
    """Rows reading the free response after the motion from ξ_N (`free` is S×n_state)."""
    return place(sp.csr_matrix(free), layout.xi_last, layout.n_vars)


def motion_program(problem: OCPProblem, n_intervals: int, *,
                   prediction: ModalPrediction | None, eta: EtaBound,
                   fixed_distance: bool = True, distance: float | None = None,
                   initial_state: np.ndarray | None = None) -> tuple[ConvexProgram, Layout]:
    """The constraints of a rest-to-rest move in `n_intervals` samples, no objective yet.

    With `fixed_distance=False` the terminal position is free (used to ask how far the limits
    can reach). `distance` (m) overrides the problem's, and may be 0 (a move that returns to its
    pose). The modal states are present only with a `prediction`; they start from
    `initial_state` (scaled, as `prediction` lays them out), at rest by default.
    """
    n_state = prediction.n_state if prediction is not None else 0
    n_inner = n_intervals + 1 - hybrid.delay_samples(problem) if problem.hybrid else 0
    if problem.hybrid and n_inner < 3:
        raise InfeasibleError(
            f"duration: {n_intervals * problem.dt:g} s is shorter than the ZV delay "
            f"{hybrid.delay_samples(problem) * problem.dt:g} s plus two samples",
            constraint="duration")
    layout = Layout(n_intervals, n_state, eta is EtaBound.PEAK, n_inner)
    n, nv, dt = layout.n_samples, layout.n_vars, problem.dt
    lim, keep = problem.limits, 1.0 - LIMIT_MARGIN
    program = ConvexProgram(nv)
    if n_inner:
        program.equal(place(sp.identity(n), layout.a, nv)
                      - place(hybrid.shaping_matrix(problem, n_inner), layout.inner, nv), 0.0)

    for index in (layout.a.start, layout.a.stop - 1, layout.v.start, layout.s.start,
                  layout.v.stop - 1):
        program.equal(unit_row(index, nv), 0.0)
    if fixed_distance:
        program.equal(unit_row(layout.s.stop - 1, nv),
                      problem.distance if distance is None else distance)
    d, m = difference(n), average(n)
    program.equal(place(d, layout.v, nv) - place(dt * m, layout.a, nv), 0.0)
    program.equal(place(d, layout.s, nv) - place(dt * m, layout.v, nv)
                  + place(dt**2 / 12 * d, layout.a, nv), 0.0)

    program.within(place(sp.identity(n), layout.a, nv), lim.a_max * keep)
    program.within(place(d, layout.a, nv), lim.j_max * dt * keep)
    program.within(place(sp.identity(n), layout.v, nv), lim.v_max * keep)
    program.within(place(sp.identity(n), layout.s, nv), lim.workspace_length * keep)

    if prediction is None:
        return program, layout
    _add_dynamics(program, layout, prediction, initial_state)
    if eta is EtaBound.NONE:
        return program, layout
    eta_rows = sp.vstack([
        state_rows(layout, prediction.eta_row),
        settle_rows(layout, prediction.free_response(prediction.eta_row,
                                                     problem.settle_samples)),
    ])
    if eta is EtaBound.LIMIT:
        if problem.eta_max is None:
            raise ValueError("EtaBound.LIMIT needs a problem with eta_max")
        program.within(eta_rows, problem.eta_max / prediction.eta_ref * keep)
    else:
        peak = place(np.ones((eta_rows.shape[0], 1)), layout.peak, nv)
        program.at_most(eta_rows - peak, 0.0)
        program.at_most(-eta_rows - peak, 0.0)
    return program, layout


def motion_of(problem: OCPProblem, layout: Layout, x: np.ndarray) -> np.ndarray:
    """The accelerations (m/s²) the robot runs, from a solution `x`.

    For a hybrid problem they are made by applying the shaper to the inner motion, which is
    the same motion (S·a_inner) up to the solver's tolerance.
    """
    if layout.n_inner:
        return hybrid.shaped(problem, x[layout.inner])
    return x[layout.a]


def _add_dynamics(program: ConvexProgram, layout: Layout, prediction: ModalPrediction,
                  initial_state: np.ndarray | None = None) -> None:
    """ξ_0 = initial_state (0 by default) and ξ_{k+1} = Φ ξ_k + G0 a_k + G1 a_{k+1}."""
    n, ns, nv = layout.n_samples, layout.n_state, layout.n_vars
    program.equal(place(sp.identity(ns), slice(layout.xi.start, None), nv),
                  0.0 if initial_state is None else initial_state)
    later = sp.eye(n - 1, n, k=1)
    earlier = sp.eye(n - 1, n, k=0)
    states = sp.kron(later, sp.identity(ns)) - sp.kron(earlier, prediction.phi)
    inputs = sp.kron(earlier, prediction.g0[:, None]) + sp.kron(later, prediction.g1[:, None])
    program.equal(place(states, layout.xi, nv) - place(inputs, layout.a, nv), 0.0)


def add_slosh_cost(program: ConvexProgram, layout: Layout, problem: OCPProblem,
                   prediction: ModalPrediction) -> None:
    """Add the seed's multi-objective J (see `CostWeights`) to the objective.

    ½xᵀPx equals J, so the solver's objective value is J itself (s).
    """
    w, dt, nv = problem.weights, problem.dt, layout.n_vars
    settle = problem.settle_samples
    hessian = sp.csr_matrix((nv, nv))
    for weight, row in ((w.eta, prediction.eta_row), (w.eta_rate, prediction.rate_row)):
        if weight == 0:
            continue
        rows = sp.vstack([state_rows(layout, row),
                          settle_rows(layout, prediction.free_response(row, settle))])
        hessian = hessian + 2 * weight * dt * (rows.T @ rows)
    if w.jerk:
        jerk = place(difference(layout.n_samples) / (dt * problem.limits.j_max), layout.a, nv)
        hessian = hessian + 2 * w.jerk * dt * (jerk.T @ jerk)
    program.minimise_quadratic(hessian)
