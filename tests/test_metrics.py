"""Seed Table 1 metrics on cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from plans.metrics import compare, mae, max_error, p2p_ratio, rmse


def test_identical_series_have_zero_error() -> None:
    x = np.sin(np.linspace(0, 10, 200))
    assert compare(x, x) == {"mae": 0.0, "rmse": 0.0, "max_error": 0.0, "p2p_ratio": 0.0}


def test_known_errors() -> None:
    measured = np.array([0.0, 1.0, -2.0, 1.0])
    predicted = np.array([1.0, 1.0, -2.0, -1.0])  # errors 1, 0, 0, −2
    assert mae(measured, predicted) == pytest.approx(0.75)
    assert rmse(measured, predicted) == pytest.approx(np.sqrt(5 / 4))
    assert max_error(measured, predicted) == pytest.approx(2.0)


def test_p2p_ratio_is_the_percentage_difference_of_peaks() -> None:
    measured = np.array([0.0, 0.010, -0.020])
    assert p2p_ratio(measured, 1.1 * measured) == pytest.approx(10.0)
    assert p2p_ratio(measured, 0.5 * measured) == pytest.approx(-50.0)


def test_batches_keep_their_leading_axes() -> None:
    rng = np.random.default_rng(0)
    measured = rng.normal(size=(3, 50))
    predicted = measured + 0.1
    assert np.allclose(mae(measured, predicted), 0.1)
    assert rmse(measured, predicted).shape == (3,)


def test_bad_input_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="shape"):
        mae(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="measured"):
        rmse(np.array([np.nan]), np.zeros(1))
    with pytest.raises(ValueError, match="zero"):
        p2p_ratio(np.zeros(5), np.ones(5))
