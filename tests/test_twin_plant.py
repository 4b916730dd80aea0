"""The twin's whole plant offline (`drivers.twin.plant`): the emulated servo, then the liquid."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.kawasaki.emulator.config import EmulatorConfig
from drivers.twin.liquid import LiquidTruth, LiquidTruthConfig
from drivers.twin.plant import plant_eta, servo, servo_positions
from plans.models import EXAMPLE_TANK, MSDModel
from plans.ocp import OCPProblem, plan
from plans.recipe import integrate

EMULATOR = EmulatorConfig()
SLOSHIER = LiquidTruth(MSDModel(tank=EXAMPLE_TANK),
                       LiquidTruthConfig(gain_scale=1.2, frequency_scale=0.95))


def test_the_servo_lags_a_steady_ramp_by_its_lag() -> None:
    """A ramp at v is followed at v·(t − lag): 2ζ/ω (26.5 ms), less the half substep by which the
    emulator's hold leads (each substep steps towards the reference at its end)."""
    v = 0.3
    t = np.arange(500) * EMULATOR.cycle
    actual = servo_positions(v * t, EMULATOR)
    substep = EMULATOR.cycle / EMULATOR.substeps
    lag = (v * t - actual) / v
    assert servo(EMULATOR).lag == pytest.approx(0.0265258, abs=1e-7)
    np.testing.assert_allclose(lag[-100:], servo(EMULATOR).lag - substep / 2, atol=1e-8)


def test_the_servo_filtered_truth_sloshes_less_than_the_truth_fed_the_commanded_acceleration(
        ) -> None:
    recipe = plan(OCPProblem(goal="time", distance=0.6, eta_max=0.005))
    assert recipe.duration == pytest.approx(1.272)
    a = np.asarray(recipe.a)
    s, _ = integrate(a, recipe.dt)
    settle = round(1.0 / recipe.dt)
    held = np.concatenate([s, np.full(settle, s[-1])])
    commanded = np.max(np.abs(SLOSHIER.simulate(np.concatenate([a, np.zeros(settle)]),
                                                recipe.dt)))
    through_the_servo = np.max(np.abs(plant_eta(SLOSHIER, held, EMULATOR)))
    assert through_the_servo < commanded
    # The chain is the truth itself but for the servo: a servo far faster than the slosh gives
    # the commanded acceleration's peak back.
    stiff = EmulatorConfig(servo_bandwidth_hz=400.0)
    assert np.max(np.abs(plant_eta(SLOSHIER, held, stiff))) == pytest.approx(commanded, rel=1e-3)
