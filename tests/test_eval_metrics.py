"""Evaluation metrics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from depthlight_usd.eval import metrics


def test_rmse_by_hand():
    x = np.array([[[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]])
    y = np.zeros_like(x)
    assert metrics.rmse(x, y) == pytest.approx(np.sqrt(0.5))
    assert metrics.rmse(x, y, mask=np.array([[False, True]])) == 0.0
    assert np.isnan(metrics.rmse(x, y, mask=np.zeros((1, 2), bool)))


def test_si_rmse_scale_in_closed_form():
    rng = np.random.default_rng(0)
    truth = rng.uniform(0.1, 2.0, (8, 8, 3))
    # an estimate off by exposure only has si-RMSE 0 and the inverse scale
    assert metrics.si_rmse(0.25 * truth, truth) == pytest.approx(0.0, abs=1e-12)
    assert metrics.best_scale(0.25 * truth, truth) == pytest.approx(4.0)
    # x = (1, 2), y = (2, 2): a* = (2 + 4) / (1 + 4) = 1.2, residuals (-0.8, 0.4): rmse sqrt(0.4)
    x = np.array([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]])
    y = np.array([[2.0, 2.0, 2.0], [2.0, 2.0, 2.0]])
    assert metrics.best_scale(x, y) == pytest.approx(1.2)
    assert metrics.si_rmse(x, y) == pytest.approx(np.sqrt((0.8 ** 2 + 0.4 ** 2) / 2))
    assert metrics.si_rmse(x, y) <= metrics.rmse(x, y)


def test_angular_error_identical_orthogonal_and_intensity_blind():
    red = np.array([[1.0, 0.0, 0.0]])
    green = np.array([[0.0, 1.0, 0.0]])
    assert metrics.angular_error_deg(red, red) == 0.0
    assert metrics.angular_error_deg(red, green) == pytest.approx(90.0)
    assert metrics.angular_error_deg(5.0 * red, red) == pytest.approx(0.0, abs=1e-6)
    grey = np.array([[1.0, 1.0, 1.0]])
    assert metrics.angular_error_deg(red, grey) == pytest.approx(np.degrees(np.arccos(1 / np.sqrt(3))))


def test_shadow_direction_error():
    true = np.ones((21, 21))
    est = np.ones((21, 21))
    true[10, 15] = 0.0   # right of the contact point
    est[15, 10] = 0.0    # below it: a quarter turn off
    assert metrics.shadow_direction_error_deg(est, true, (10, 10)) == pytest.approx(90.0)
    assert metrics.shadow_direction_error_deg(true, true, (10, 10)) == 0.0
    assert np.isnan(metrics.shadow_direction_error_deg(np.ones((21, 21)), true, (10, 10)))
    # the true shadow 5 px from the contact: a direction at min_offset 4, none at 6
    assert metrics.shadow_direction_error_deg(est, true, (10, 10), min_offset_px=4.0) == pytest.approx(90.0)
    assert np.isnan(metrics.shadow_direction_error_deg(est, true, (10, 10), min_offset_px=6.0))
