"""Multi-modal mass-spring-damper (MSD) sloshing model of a rectangular tank (seed §2).

Each antisymmetric sloshing mode n = 0, 1, 2, … is a damped oscillator driven by the container's
acceleration a(t) along the flask axis s (seed Eq. 8):

    ẍ_n + 2ζω_n ẋ_n + ω_n² x_n = −a(t)

and the wave height at the wall s = +L/2 is η = Σ_n η_n with η_n = (6h/L)(m_n/m_F) x_n (seed
Eq. 11). Everything is SI: metres, seconds, kilograms, rad/s.
"""

from __future__ import annotations

from functools import cached_property
from typing import Literal, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field

from plans.models.modal_filter import ModalFilter

FloatArray = NDArray[np.float64]

_Positive = Field(gt=0, allow_inf_nan=False)


class Tank(BaseModel):
    """Rectangular flask: `length` L along the motion, `width` ℓ across it, `fill_height` h (m)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    length: float = _Positive
    width: float = _Positive
    fill_height: float = _Positive


class Fluid(BaseModel):
    """Liquid properties: `density` ρ (kg/m³) and kinematic `viscosity` ν (m²/s)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    density: float = Field(default=1000.0, gt=0, allow_inf_nan=False)
    viscosity: float = Field(default=1e-6, gt=0, allow_inf_nan=False)


EXAMPLE_TANK = Tank(length=0.060, width=0.100, fill_height=0.0166)
"""The example flask of docs/architecture.md: f₁ = 3.02 Hz, ζ = 0.0317 with water."""


class MSDModel(BaseModel):
    """The seed's analytical MSD model, with `n_modes` antisymmetric modes (baseline 4).

    `c1` and `n1` are the damping law's constant and exponent (seed Eq. 6, tuned to 1 and 0.3);
    `g` is gravity (m/s²). The modal arrays are computed once and cached.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    tank: Tank
    fluid: Fluid = Fluid()
    n_modes: int = Field(default=4, ge=1, le=64)
    c1: float = Field(default=1.0, gt=0, allow_inf_nan=False)
    n1: float = Field(default=0.3, allow_inf_nan=False)
    g: float = Field(default=9.81, gt=0, allow_inf_nan=False)

    @cached_property
    def wavenumber(self) -> FloatArray:
        """k_n = (2n+1)π/L (1/m), seed Eq. 3."""
        return (2 * np.arange(self.n_modes) + 1) * np.pi / self.tank.length

    @cached_property
    def omega(self) -> FloatArray:
        """Undamped natural frequencies ω_n (rad/s), seed Eq. 2."""
        k = self.wavenumber
        return np.sqrt(self.g * k * np.tanh(k * self.tank.fill_height))

    @cached_property
    def frequency(self) -> FloatArray:
        """Natural frequencies f_n = ω_n/2π (Hz)."""
        return self.omega / (2 * np.pi)

    @cached_property
    def zeta(self) -> FloatArray:
        """Damping ratio ζ = C1·(ν/(ℓ^{3/2}√g))^{n1}, the same for every mode (seed Eq. 6)."""
        nu, width = self.fluid.viscosity, self.tank.width
        value = self.c1 * (nu / (width**1.5 * np.sqrt(self.g))) ** self.n1
        return np.full(self.n_modes, value)

    @cached_property
    def mass_ratio(self) -> FloatArray:
        """Modal mass fractions m_n/m_F (dimensionless), seed Eq. 4."""
        odd = 2 * np.arange(self.n_modes) + 1
        h_over_l = self.tank.fill_height / self.tank.length
        return 8 * np.tanh(self.wavenumber * self.tank.fill_height) / (np.pi**3 * odd**3 * h_over_l)

    @cached_property
    def eta_gain(self) -> FloatArray:
        """Wall wave height per unit modal displacement, η_n/x_n = (6h/L)(m_n/m_F), seed Eq. 11."""
        return 6 * self.tank.fill_height / self.tank.length * self.mass_ratio

    @property
    def m_fluid(self) -> float:
        """Liquid mass m_F = ρ·ℓ·L·h (kg), seed Eq. 1."""
        t = self.tank
        return self.fluid.density * t.width * t.length * t.fill_height

    @property
    def m_rigid(self) -> float:
        """Rigid (non-sloshing) mass m_0 = m_F − Σ m_n (kg) for the modes kept."""
        return self.m_fluid * (1.0 - float(self.mass_ratio.sum()))

    @property
    def stiffness(self) -> FloatArray:
        """Modal spring constants k_n = ω_n²·m_n (N/m), seed Eq. 5."""
        return self.omega**2 * self.mass_ratio * self.m_fluid

    def settle_time(self, cycles: float = 4.0) -> float:
        """Time (s) for the first mode's envelope to fall by e^{-cycles}: cycles/(ζω₁)."""
        return cycles / float(self.zeta[0] * self.omega[0])

    def modal_filter(self, dt: float) -> ModalFilter:
        """The exact first-order-hold discretisation of the modes at sample period `dt` (s).

        Filters are cached per `dt`, so repeated simulations pay the set-up once.
        """
        cache = self._filters
        if dt not in cache:
            cache[dt] = ModalFilter(self.omega, self.zeta, self.eta_gain, dt)
        return cache[dt]

    @cached_property
    def _filters(self) -> dict[float, ModalFilter]:
        return {}

    @overload
    def simulate(
        self,
        acc: ArrayLike,
        dt: float,
        *,
        per_mode: bool = False,
        initial_state: ArrayLike | None = None,
        return_state: Literal[False] = False,
    ) -> FloatArray: ...

    @overload
    def simulate(
        self,
        acc: ArrayLike,
        dt: float,
        *,
        per_mode: bool = False,
        initial_state: ArrayLike | None = None,
        return_state: Literal[True],
    ) -> tuple[FloatArray, FloatArray]: ...

    def simulate(
        self,
        acc: ArrayLike,
        dt: float,
        *,
        per_mode: bool = False,
        initial_state: ArrayLike | None = None,
        return_state: bool = False,
    ) -> FloatArray | tuple[FloatArray, FloatArray]:
        """Wave height η (m) at the wall for base accelerations `acc` (m/s²) sampled every `dt` s.

        The acceleration is linear between samples and the discretisation is exact for that input,
        so there is no integrator error. The last axis of `acc` is time; leading axes are a batch.

        `initial_state` is the modal state [x_n (m), ẋ_n (m/s)] at the first sample, shape
        (..., n_modes, 2), zero by default. With `per_mode=True` the result has shape
        (..., n_modes, T) (η_n per mode), else (..., T). With `return_state=True` the modal state
        at the last sample is returned too, in the shape `initial_state` takes, so trials chain.
        """
        return self.modal_filter(dt).run(
            acc, per_mode=per_mode, initial_state=initial_state, return_state=return_state
        )

