"""Hybrid control (seed §4.4): optimise a motion shorter by the shaper's delay, then apply ZV.

The ZV shaper of the first mode (`plans.shaping.zv`) lengthens a motion by its delay, n samples
on the grid. A hybrid plan of N intervals is therefore an inner motion of N − n intervals,
convolved with the shaper: a = S·a_inner, with S the shaper's (sparse, banded) convolution on the
grid. The convex programs optimise a_inner *through* S: every constraint (|a|, jerk, v, |η| over
motion and settle window) and the cost apply to the shaped motion the robot will run, so the
optimum is exact, not a bound, and the total duration meets the target by construction. The
recipe's motion is then made by applying the shaper (`plans.shaping.shape_signal`) to the
optimised inner motion.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from plans.ocp.problem import OCPProblem
from plans.shaping import Shaper, shape_signal, zv

FloatArray = NDArray[np.float64]


def first_mode_zv(problem: OCPProblem) -> Shaper:
    """The ZV shaper of the model's first mode (seed Eq. 13)."""
    return zv(float(problem.model.omega[0]), float(problem.model.zeta[0]))


def delay_samples(problem: OCPProblem) -> int:
    """The shaper's delay on the problem's grid (samples)."""
    offsets, _ = first_mode_zv(problem).on_grid(problem.dt)
    return offsets[-1]


def shaping_matrix(problem: OCPProblem, n_inner_samples: int) -> sp.csr_matrix:
    """S, (n_inner_samples + delay) × n_inner_samples: the shaped motion is S·a_inner.

    For an inner motion at rest at both ends this is exactly `shape_signal`.
    """
    offsets, amplitudes = first_mode_zv(problem).on_grid(problem.dt)
    shape = (n_inner_samples + offsets[-1], n_inner_samples)
    return sum((amp * sp.eye(*shape, k=-n, format="csr")
                for n, amp in zip(offsets, amplitudes, strict=True)),
               sp.csr_matrix(shape))


def shaped(problem: OCPProblem, inner: FloatArray) -> FloatArray:
    """The inner motion's accelerations (m/s²) after the ZV shaper."""
    return shape_signal(inner, problem.dt, first_mode_zv(problem))


def describe(problem: OCPProblem, n_intervals: int) -> dict[str, object]:
    """Recipe meta for a hybrid plan: the shaper and the inner motion's duration (s)."""
    return {"shaper": first_mode_zv(problem).describe(problem.dt),
            "base_duration": (n_intervals - delay_samples(problem)) * problem.dt}
