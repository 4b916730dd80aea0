"""A sparse convex program and its solution with Clarabel (interior point, QP/LP).

minimise ½xᵀPx + qᵀx subject to A_eq x = b_eq and A_in x ≤ b_in. Clarabel's conic form is
A x + s = b with s in a cone: the equalities take the zero cone and the inequalities the
non-negative orthant.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import StrEnum

import clarabel
import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class Outcome(StrEnum):
    """What the solve established."""

    OPTIMAL = "optimal"
    INFEASIBLE = "infeasible"
    FAILED = "failed"


_SOLVED = {"Solved", "AlmostSolved"}
_INFEASIBLE = {"PrimalInfeasible", "AlmostPrimalInfeasible"}


@dataclass(frozen=True)
class ProgramResult:
    """The solver's answer: `x` is meaningful only when `outcome` is OPTIMAL."""

    outcome: Outcome
    status: str
    x: FloatArray
    objective: float
    iterations: int
    solve_time: float
    """Wall time (s) of the solver call, set-up included."""


@dataclass
class ConvexProgram:
    """A QP (or LP when P is empty) over `n` variables, assembled from sparse blocks."""

    n: int
    quadratic: list[sp.spmatrix] = field(default_factory=list)
    linear: FloatArray | None = None
    _eq: list[tuple[sp.spmatrix, FloatArray]] = field(default_factory=list)
    _ineq: list[tuple[sp.spmatrix, FloatArray]] = field(default_factory=list)

    def minimise_quadratic(self, hessian: sp.spmatrix) -> None:
        """Add ½xᵀ·hessian·x to the objective (`hessian` symmetric, n×n)."""
        self.quadratic.append(sp.csc_matrix(hessian))

    def minimise_linear(self, gradient: FloatArray) -> None:
        """Add gradientᵀx to the objective."""
        self.linear = gradient if self.linear is None else self.linear + gradient

    def equal(self, rows: sp.spmatrix, rhs: FloatArray | float) -> None:
        """rows·x = rhs."""
        self._eq.append((sp.csr_matrix(rows), np.broadcast_to(rhs, rows.shape[0]).copy()))

    def at_most(self, rows: sp.spmatrix, rhs: FloatArray | float) -> None:
        """rows·x ≤ rhs."""
        self._ineq.append((sp.csr_matrix(rows), np.broadcast_to(rhs, rows.shape[0]).copy()))

    def within(self, rows: sp.spmatrix, bound: FloatArray | float) -> None:
        """|rows·x| ≤ bound, elementwise."""
        self.at_most(rows, bound)
        self.at_most(-rows, bound)

    def solve(self, *, max_iter: int = 200, time_limit: float = 30.0) -> ProgramResult:
        """Solve with Clarabel; the outcome says optimal, infeasible, or failed."""
        hessian = sum(self.quadratic, sp.csc_matrix((self.n, self.n)))
        gradient = np.zeros(self.n) if self.linear is None else self.linear
        blocks = self._eq + self._ineq
        constraints = sp.vstack([rows for rows, _ in blocks], format="csc")
        rhs = np.concatenate([b for _, b in blocks])
        cones = [clarabel.ZeroConeT(sum(r.shape[0] for r, _ in self._eq)),
                 clarabel.NonnegativeConeT(sum(r.shape[0] for r, _ in self._ineq))]
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.max_iter = max_iter
        settings.time_limit = time_limit
        # QDLDL, the single-threaded sparse LDLᵀ: the default's supernodal pick is up to five
        # times slower on the hybrid programs' long-range coupling, and no faster elsewhere.
        settings.direct_solve_method = "qdldl"
        start = time.perf_counter()
        solver = clarabel.DefaultSolver(sp.triu(hessian, format="csc"), gradient, constraints,
                                        rhs, cones, settings)
        solution = solver.solve()
        elapsed = time.perf_counter() - start
        status = str(solution.status)
        if status in _SOLVED:
            outcome = Outcome.OPTIMAL
        elif status in _INFEASIBLE:
            outcome = Outcome.INFEASIBLE
        else:
            outcome = Outcome.FAILED
        return ProgramResult(outcome, status, np.asarray(solution.x), float(solution.obj_val),
                             int(solution.iterations), elapsed)
